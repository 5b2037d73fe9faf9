import subprocess
import sys

import pytest

from trials.cli import main


def test_help_lists_the_subcommands(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert "demo" in capsys.readouterr().out


def test_demo_prints_episodes_and_a_summary(capsys):
    assert main(["demo", "--shape", "box", "--episodes", "2", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert out.count("  ep ") == 2 and "summary: lift" in out


def test_demo_json_lines_carry_the_steps(capsys):
    import json

    assert main(["demo", "--shape", "box", "--episodes", "1", "--json"]) == 0
    line = [l for l in capsys.readouterr().out.splitlines() if l.startswith("{")][0]
    rec = json.loads(line)
    assert {"perturbation", "steps", "lift_success", "task_success", "probes"} <= set(rec)


def test_bad_arguments_fail_with_the_option_named():
    r = subprocess.run([sys.executable, "-m", "trials.cli", "demo", "--shape", "teapot"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--shape" in r.stderr and "teapot" in r.stderr
    r = subprocess.run([sys.executable, "-m", "trials.cli", "demo", "--episodes", "0"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--episodes" in r.stderr
