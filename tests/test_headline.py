"""``benchmarks/headline.py --write``: the results page's tables come from a run, between the
page's markers, and nothing else on the page changes."""

import subprocess
import sys
from pathlib import Path

import pytest

from trials.cli import main

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.subprocess, pytest.mark.timeout(300)]


def test_the_results_page_is_written_from_a_run_between_its_markers(tmp_path, capsys):
    run = tmp_path / "bench"
    assert main(["bench", "--objects", "cube", "--methods", "ag,da-grd-pi", "--episodes", "2", "--workers", "1",
                 "--out", str(run), "--quiet"]) == 0
    page = tmp_path / "results.md"
    page.write_text("# Results\n\nprose before\n\n<!-- headline:begin -->\nold tables\n<!-- headline:end -->\n\nafter\n")
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "headline.py"), str(run), "--write", str(page)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    text = page.read_text()
    assert text.startswith("# Results\n\nprose before\n\n<!-- headline:begin -->\n") and text.endswith("<!-- headline:end -->\n\nafter\n")
    assert "old tables" not in text and "| da-grd-pi | 2 |" in text and "| ag | 2 |" in text
    page.write_text("no markers\n")
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "headline.py"), str(run), "--write", str(page)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode != 0 and "needs one <!-- headline:begin --> line" in r.stderr
    assert page.read_text() == "no markers\n"  # untouched
    # the real page has its markers, so the next headline run can write it
    real = (ROOT / "docs" / "results.md").read_text()
    assert real.count("<!-- headline:begin -->") == 1 and real.count("<!-- headline:end -->") == 1
