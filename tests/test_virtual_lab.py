"""`dagrd lab emulate`, the virtual lab in its own process, and the real backend against its
lab.toml unchanged: a three-episode trial, the lab check, and a fault injected while it runs."""

import json

import pytest

from trials.cli import main
from trials.lab.virtual_client import VirtualLabClient, VirtualLabProcess

pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def vlab(tmp_path_factory):
    lab = VirtualLabProcess("hammer", tmp_path_factory.mktemp("vlab"))
    yield lab
    lab.close()


def test_a_real_backend_trial_runs_against_the_virtual_lab(vlab, tmp_path, capsys):
    client = VirtualLabClient(vlab.state["address"] + ":30201")
    box = client.call("part_box", part="handle", camera=0)["box"]
    out = tmp_path / "run"
    rc = main(["trial", "--backend", "real", "--config", str(vlab.lab_toml), "--object", "hammer", "--part-box",
               f"handle:0:{','.join(map(str, box))}", "--episodes", "3", "--out", str(out), "--yes", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    records = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert [r["episode"] for r in records] == [0, 1, 2] and all(r["backend"] == "real" for r in records)
    assert all(r["outcome"] in ("task_success", "lift_only", "failure") for r in records)
    assert all(r["capture"]["region"]["part"] == "handle" for r in records)
    assert len(list((vlab.directory / "captures").glob("*.db3"))) >= 6  # each capture a RealSense recording


def test_the_urcap_gripper_socket_answers_on_the_controllers_address(vlab):
    import socket

    with socket.create_connection((vlab.state["address"], 63352), timeout=5) as s:
        f = s.makefile("rw")
        f.write("GET STA\n")
        f.flush()
        assert f.readline().split()[0] == "STA"  # as the URCap on a robot answers


@pytest.mark.parametrize("kind", ["gripper", "fsr", "ft"])
def test_the_calibrations_rehearse_on_it_with_its_hand_pressing(vlab, tmp_path, kind, capsys, monkeypatch):
    import io

    monkeypatch.setattr("sys.stdin", io.StringIO("\n" * 10))  # the gripper's "press Enter"
    assert main(["calibrate", kind, "--backend", "real", "--config", str(vlab.lab_toml), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"wrote {tmp_path}" in out
    if kind != "gripper":
        assert "presses detected" in out and "virtual lab: pressing" in out


def test_the_lab_check_passes_against_it_and_an_injected_fault_fails_its_line(vlab, capsys):
    assert main(["lab", "check", "--config", str(vlab.lab_toml)]) == 0
    assert "lab check: all" in capsys.readouterr().out
    VirtualLabClient(vlab.state["address"] + ":30201").call("inject", fault="ft300-silent")
    assert main(["lab", "check", "--config", str(vlab.lab_toml)]) == 1
    assert "FAILED (first: ft300 frame rate)" in capsys.readouterr().out
