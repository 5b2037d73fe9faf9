"""MkDocs hooks: the pages that describe code are generated from it at build time, so they
cannot drift. ``<!-- cli-reference -->`` becomes every command's ``--help`` (from the parsers
``dagrd`` runs), ``<!-- record-schema -->`` the episode record's fields (from
``trials/results/record.py``, its comments included), ``<!-- layering -->`` the import rules
``tests/test_layering.py`` enforces."""

from __future__ import annotations

import argparse
import ast
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _commands(parser: argparse.ArgumentParser, prefix: str):
    """(command line, parser) for ``parser`` and each subcommand under it, depth first."""
    yield prefix, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, f"{prefix} {name}")


def cli_reference() -> str:
    os.environ["COLUMNS"] = "80"  # argparse wraps help to the terminal; the page's code box shows about 82 columns
    from trials.cli import build_parser

    out = []
    for line, parser in _commands(build_parser(), "dagrd"):
        depth = line.count(" ")
        heading = "#" * min(2 + depth, 4)
        out += [f"{heading} `{line}`", "", "```text", parser.format_help().rstrip(), "```", ""]
    return "\n".join(out)


def record_schema() -> str:
    """A table of EpisodeRecord's fields in their order: name, type, default, the comment beside it."""
    path = ROOT / "trials" / "results" / "record.py"
    source = path.read_text()
    lines = source.splitlines()
    cls = next(n for n in ast.parse(source).body if isinstance(n, ast.ClassDef) and n.name == "EpisodeRecord")
    rows = ["| field | type | default | what it holds |", "|---|---|---|---|"]
    for node in cls.body:
        if not isinstance(node, ast.AnnAssign):
            continue
        text = lines[node.lineno - 1]
        comment = text.split("#", 1)[1].strip() if "#" in text else ""
        above = lines[node.lineno - 2].strip()
        if not comment and above.startswith("#"):
            comment = f"*{above.lstrip('# ')}*"
        default = "required" if node.value is None else ast.unparse(node.value).replace("field(default_factory=list)", "[]")
        rows.append(f"| `{node.target.id}` | `{ast.unparse(node.annotation)}` | `{default}` | {comment} |")
    return "\n".join(rows)


def layering() -> str:
    """What each package may import, from the rules ``tests/test_layering.py`` enforces."""
    tree = ast.parse((ROOT / "tests" / "test_layering.py").read_text())
    rules = {t.id: ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
             for t in n.targets if isinstance(t, ast.Name) and t.id in ("ALLOWED", "TRIALS")}
    out = ["| package | may import |", "|---|---|"]
    out += [f"| `{p}/` | {', '.join(f'`{d}`' for d in sorted(deps - {p})) or 'nothing of ours'} |"
            for p, deps in rules["ALLOWED"].items()]
    out += ["", "| inside `trials/` | may import of `trials` |", "|---|---|"]
    out += [f"| `trials/{p}` | {', '.join(f'`{d}`' for d in sorted(deps - {p})) or 'nothing of trials'} |"
            for p, deps in rules["TRIALS"].items()]
    return "\n".join(out)


GENERATED = {"<!-- cli-reference -->": cli_reference, "<!-- record-schema -->": record_schema,
             "<!-- layering -->": layering}


def on_page_markdown(markdown: str, page, config, files) -> str:
    for marker, make in GENERATED.items():
        if marker in markdown:
            markdown = markdown.replace(marker, make())
    return markdown
