site_name: dagrd
site_description: Tactile grasp recovery (DA-GRD) for a UR5 lab, its MuJoCo digital twin and a virtual lab
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
hooks:
  - docs/hooks.py
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
exclude_docs: |
  hooks.py
  screenshots.py
nav:
  - Getting started: index.md
  - The first week on the robot: first-week.md
  - Guides:
      - The lab robot and the virtual lab: lab.md
      - Calibration: calibration.md
      - The front end: front-end.md
      - Watching an episode: viewing.md
  - The twin and its realism: twin.md
  - The method as built: method.md
  - Reference:
      - CLI reference: cli.md
      - What each command does: commands.md
      - The run directory: run-directory.md
      - Architecture: architecture.md
  - Results:
      - Results: results.md
      - "The benchmark: engines, Ray, speed": bench.md
      - What is not built yet: limits.md
      - Decisions and history: decisions.md
