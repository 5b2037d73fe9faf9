"""The docs site builds with every page in the navigation and every link and anchor resolving
(``mkdocs build --strict``), the pages generated from code are generated, and the README stays a
front door: short, with the two quick-start commands, its links to the docs resolving."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.subprocess, pytest.mark.timeout(120)]


def test_the_docs_build_strict_with_the_generated_pages(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(tmp_path / "site")],
                       cwd=ROOT, capture_output=True, text=True, env={"NO_MKDOCS_2_WARNING": "1", "PATH": ""})
    assert r.returncode == 0, r.stderr
    cli = (tmp_path / "site" / "cli" / "index.html").read_text()
    for command in ("dagrd trial", "dagrd lab check", "dagrd lab emulate", "dagrd calibrate", "dagrd capture", "dagrd config init"):
        assert f"<code>{command}</code>" in cli, command
    assert "--resume" in cli and "<!-- cli-reference -->" not in cli
    schema = (tmp_path / "site" / "run-directory" / "index.html").read_text()
    from trials.results.record import FIELDS

    assert all(f"<td><code>{name}</code></td>" in schema for name in FIELDS)
    layering = (tmp_path / "site" / "architecture" / "index.html").read_text()
    assert "<td><code>dagrd/</code></td>" in layering


def test_the_readme_is_a_short_front_door_whose_links_resolve():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 160
    quick = text.split("## Quick start", 1)[1].split("```")[1].strip().splitlines()
    assert len(quick) == 2 and quick[0].endswith("--resume") and quick[1].endswith("pytest -q")
    assert (ROOT / ".ci" / "run").read_text().count(quick[1]) == 1  # CI runs the README's test command
    links = re.findall(r"\]\(((?:docs/)[^)#]+)", text)
    assert links and all((ROOT / link).is_file() for link in links), [l for l in links if not (ROOT / l).is_file()]
