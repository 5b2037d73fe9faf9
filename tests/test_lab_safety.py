"""Safety in the real code path, run against the emulated lab: a device lost or faulted in the
middle of an episode, and an operator's Ctrl-C or SIGTERM, each stop the arm, log the episode as
aborted with a reason naming what happened, close the devices and leave the trial resumable."""

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from drivers.emulated.ur_controller import PLAYING, STOPL
from trials.emulated import emulated_backend
from trials.protocol import TrialInterrupted, TrialSpec
from trials.real import run_lab_trial


def _inject_after_perturbation(operator, delay_s, inject):
    perturb = operator.perturb

    def perturb_then_fault(d, pivot):
        perturb(d, pivot)
        threading.Timer(delay_s, inject).start()

    operator.perturb = perturb_then_fault


FAULTS = {
    "fsr-silent": (lambda lab, dev: setattr(lab.fsr, "silent", True), r"Arduino FSR on .*stalled"),
    "fsr-port-gone": (lambda lab, dev: lab.fsr.close(), r"Arduino FSR on .*(stream stopped|stalled)"),
    "ft300-silent": (lambda lab, dev: setattr(lab.ft300, "silent", True), r"FT300 on .*stalled"),
    "gripper-fault": (lambda lab, dev: setattr(lab.gripper.plant, "fault", 0x0E), r"Robotiq gripper on .*0x0E"),
    "script-died": (lambda lab, dev: lab.robot.control({"op": "kill_script"}), r"UR5 at .*control script"),
    "rtde-link-drop": (lambda lab, dev: _mid_move(lab, lambda: lab.robot.control({"op": "drop", "link": "rtde"})),
                       r"UR5 at "),
    "arm-client-crash": (lambda lab, dev: os.kill(dev.arm.child_pid, signal.SIGSEGV),
                         r"UR5 at .*ur_rtde client process died .*SIGSEGV"),
}


def _mid_move(elab, inject) -> None:
    """Inject once the twin's arm is moving (a drop between moves is survived: ur_rtde
    reconnects by itself and the driver arms the watchdog in the new script)."""
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        with elab.lock:
            if elab.world.arm.is_moving():
                break
        time.sleep(0.002)
    inject()


def arm_stopped(elab) -> bool:
    """The twin's arm stands still, and either a stopL reached the controller or its program
    had ended (a dead script has halted the arm; ur_rtde sends nothing then)."""
    ctl = elab.robot.controller
    with elab.lock:
        still = not elab.world.arm.is_moving()
    return still and (any(cmd == STOPL for _, cmd in ctl.arrivals) or ctl.runtime_state != PLAYING)


@pytest.mark.parametrize("fault", list(FAULTS))
def test_a_device_lost_or_faulted_mid_episode_aborts_it_safely(tmp_path, fault):
    inject, reason = FAULTS[fault]
    spec = TrialSpec("hammer", "da-grd-pi", episodes=3, seed=0)
    lab, devices, operator, grounder = emulated_backend(spec, tmp_path)
    elab = devices._owned[-1]
    # the second episode needs probes (the first's nominal grasp holds): inject while it probes
    episodes_seen = []
    perturb = operator.perturb

    def perturb_then_fault(d, pivot):
        perturb(d, pivot)
        episodes_seen.append(d)
        if len(episodes_seen) == 2:
            threading.Timer(1.0, inject, [elab, devices]).start()

    operator.perturb = perturb_then_fault
    lines = []
    records = run_lab_trial(spec, lab, tmp_path, operator, backend="emulated", devices=devices, grounder=grounder,
                            progress=False, echo=lines.append)
    assert [r["outcome"] for r in records][-1] == "aborted" and len(records) == 2, [r["outcome"] for r in records]
    assert re.search(reason, records[-1]["abort_reason"]), records[-1]["abort_reason"]
    assert arm_stopped(elab)
    assert "--resume" in lines[-1]
    logged = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert logged[-1]["outcome"] == "aborted" and logged[-1]["episode"] == 1
    assert not devices.arm.connected  # the devices were closed


def test_ctrl_c_mid_episode_stops_the_arm_logs_it_and_resumes(tmp_path):
    spec = TrialSpec("hammer", "da-grd-pi", episodes=2, seed=0)
    lab, devices, operator, grounder = emulated_backend(spec, tmp_path)
    elab = devices._owned[-1]
    _inject_after_perturbation(operator, 0.8, lambda: os.kill(os.getpid(), signal.SIGINT))
    with pytest.raises(TrialInterrupted, match="interrupted during episode 0.*--resume"):
        run_lab_trial(spec, lab, tmp_path, operator, backend="emulated", devices=devices, grounder=grounder,
                      progress=False, echo=lambda *a: None)
    kinds = [e.detail["kind"] for e in elab.robot.controller.events if e.what == "stop"]
    assert "stopl" in kinds  # the running script stopped the arm
    assert not devices.arm.connected
    rec = json.loads((tmp_path / "episodes.jsonl").read_text().splitlines()[-1])
    assert (rec["episode"], rec["outcome"], rec["abort_reason"]) == (0, "aborted", "interrupted")
    # --resume runs the interrupted episode again; the interrupted record stays in the file, uncounted
    lab, devices, operator, grounder = emulated_backend(spec, tmp_path)
    records = run_lab_trial(spec, lab, tmp_path, operator, backend="emulated", devices=devices, grounder=grounder,
                            progress=False, echo=lambda *a: None, resume=True)
    assert [r["episode"] for r in records] == [0, 1] and all(r["outcome"] != "aborted" for r in records)
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 3


def _run_then_signal(args, sig, after_line, tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen([sys.executable, "-m", "trials.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env, cwd=os.path.dirname(os.path.dirname(__file__)))
    out = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = p.stdout.readline()
        out.append(line)
        if after_line in line:
            break
    time.sleep(0.5)
    p.send_signal(sig)
    stdout, stderr = p.communicate(timeout=60)
    return p.returncode, "".join(out) + stdout, stderr


@pytest.mark.parametrize("backend, sig", [("sim", signal.SIGINT), ("emulated", signal.SIGTERM)])
def test_the_cli_ends_an_interrupted_trial_with_130_and_one_line(tmp_path, backend, sig):
    out = tmp_path / "run"
    rc, stdout, stderr = _run_then_signal(
        ["trial", "--backend", backend, "--object", "hammer", "--episodes", "3", "--out", str(out), "--quiet"],
        sig, "ep   0:", tmp_path)
    assert rc == 130, stderr
    assert "Traceback" not in stderr and stderr.strip().count("\n") == 0, stderr
    assert "--resume" in stderr
    last = json.loads((out / "episodes.jsonl").read_text().splitlines()[-1])
    assert last["outcome"] == "aborted" and last["abort_reason"] == "interrupted" and last["episode"] == 1
