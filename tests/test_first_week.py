"""The first-week page as a newcomer follows it: every command in its ``sh`` boxes, in order, in a
fresh directory, against the virtual lab the page starts; each must exit 0 (a command that is
meant to fail says so on its line), and what the page says they leave is there."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from trials.lab.config import load_lab_config
from trials.lab.virtual_client import VirtualLabClient

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "first-week.md"

pytestmark = [pytest.mark.slow, pytest.mark.subprocess, pytest.mark.pty, pytest.mark.realtime,
              pytest.mark.timeout(600)]


def page_commands() -> list[str]:
    blocks = re.findall(r"```sh\n(.*?)```", PAGE.read_text(), flags=re.S)
    return [line.strip() for block in blocks for line in block.splitlines() if line.strip()]


def test_the_page_starts_the_virtual_lab_once_and_runs_every_step():
    cmds = page_commands()
    assert cmds[0].endswith("&") and sum(c.endswith("&") for c in cmds) == 1
    for step in ("dagrd lab check", "dagrd calibrate gripper", "dagrd calibrate fsr", "dagrd calibrate ft",
                 "dagrd capture", "--dry-run", "--resume", "dagrd report"):
        assert any(step in c for c in cmds), step


def test_every_command_of_the_first_week_page_works_as_written(tmp_path):
    dagrd = shutil.which("dagrd", path=str(Path(sys.executable).parent))
    assert dagrd, "the dagrd command is not installed beside this Python (pip install '.[test]')"
    env = dict(os.environ, PATH=f"{Path(dagrd).parent}{os.pathsep}{os.environ.get('PATH', '')}",
               PYTHONUNBUFFERED="1")
    cmds = page_commands()
    lab = subprocess.Popen(["bash", "-c", f"exec {cmds[0].rstrip('&').strip()}"], cwd=tmp_path, env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    said = {}
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = lab.stdout.readline()
            if not line or line.startswith("virtual lab on "):
                break
        assert line.startswith("virtual lab on ") and (tmp_path / "vlab" / "lab.toml").exists(), line
        boxes = re.findall(r"--part-box handle:(\d):([\d,]+)", PAGE.read_text())
        cam = int(boxes[0][0])
        client = VirtualLabClient(load_lab_config(tmp_path / "vlab" / "lab.toml").virtual_lab.control)
        try:  # the page's box is where the virtual lab's hammer has its handle on that camera, as the
            # capture step sees it (to a pixel: the settled hammer's pose is the same each start)
            have = client.call("part_box", part="handle", camera=cam)["box"]
        finally:
            client.close()
        page = [int(v) for v in boxes[0][1].split(",")]
        assert max(abs(a - b) for a, b in zip(have, page)) <= 1, (have, page)
        for cmd in cmds[1:]:
            r = subprocess.run(["bash", "-c", cmd], cwd=tmp_path, env=env, capture_output=True, text=True,
                               timeout=300)
            assert r.returncode == 0, f"{cmd}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
            assert "Traceback" not in r.stderr, f"{cmd}\n{r.stderr}"
            said[cmd] = r.stdout + r.stderr
        # what the page says each step leaves
        check = next(out for c, out in said.items() if c.startswith("dagrd lab check --config"))
        assert re.search(r"lab check: all \d+ checks passed", check), check
        injected = next(out for c, out in said.items() if "--inject gripper-fault" in c)
        assert "the check failed, as it should: exit 1" in injected and "gripper  activation" in injected
        units = {p.name for p in (tmp_path / "vlab" / "calibration").glob("*.toml")}
        toml = (tmp_path / "vlab" / "lab.toml").read_text()
        for kind in ("gripper", "fsr", "ft"):
            unit = re.search(rf'\[{"ft300" if kind == "ft" else kind}\][^\[]*?unit = "([^"]+)"', toml).group(1)
            assert f"{kind}-{unit}.toml" in units, (kind, unit, units)  # named by lab.toml's unit ids
        capture = next(out for c, out in said.items() if c.startswith("dagrd capture"))
        assert f"--part-box handle:{cam}:" in capture  # the part, on the camera the page tells the reader to open
        assert (tmp_path / "captures" / "first" / f"camera{cam}-overlay.png").exists()
        assert "DRY RUN: 1 episode(s) moved nothing" in (tmp_path / "runs" / "dry" / "tables.md").read_text()
        day1 = [json.loads(x) for x in (tmp_path / "runs" / "day1" / "episodes.jsonl").read_text().splitlines()]
        assert [r["episode"] for r in day1] == [0, 1] and not any(r["dry_run"] for r in day1)
        assert all(r["outcome"] in ("task_success", "lift_only", "failure") for r in day1)
        assert all(r["capture"]["region"]["part"] == "handle" for r in day1)
        report = next(out for c, out in said.items() if c.startswith("dagrd report"))
        assert "da-grd-pi            hammer            2" in report
    finally:
        os.killpg(lab.pid, signal.SIGINT)
        try:
            lab.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(lab.pid, signal.SIGKILL)
            lab.wait(5)
