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

from conftest import controller_said
from drivers.emulated.ur_controller import PLAYING, STOPL
from drivers.interfaces import ConnectionLost
from trials.lab.virtual_backend import emulated_backend
from trials.episodes.spec import TrialSpec
from trials.episodes.trial import TrialInterrupted
from trials.lab.trial import run_lab_trial


def _inject_after_perturbation(operator, inject):
    perturb = operator.perturb

    def perturb_then_fault(d, pivot):
        perturb(d, pivot)
        threading.Thread(target=inject, daemon=True).start()

    operator.perturb = perturb_then_fault


FAULTS = {
    "fsr-silent": (lambda lab, dev: lab.client.call("inject", fault="fsr-silent"), r"Arduino FSR on .*stalled"),
    "fsr-port-gone": (lambda lab, dev: lab.client.call("inject", fault="fsr-port-gone"),
                      r"Arduino FSR on .*(stream stopped|stalled)"),
    "ft300-silent": (lambda lab, dev: lab.client.call("inject", fault="ft300-silent"), r"FT300 on .*stalled"),
    "gripper-fault": (lambda lab, dev: lab.client.call("inject", fault="gripper-fault"), r"Robotiq gripper on .*0x0E"),
    "script-died": (lambda lab, dev: lab.controller.call("kill_script"), r"UR5 at .*control script"),
    "rtde-link-drop": (lambda lab, dev: lab.controller.call("drop", link="rtde"), r"UR5 at "),
    "arm-client-crash": (lambda lab, dev: os.kill(dev.arm.child_pid, signal.SIGSEGV),
                         r"UR5 at .*ur_rtde client process died .*SIGSEGV"),
}


def _mid_move(lab, inject) -> None:
    """Inject once the arm is moving (a drop between moves is survived: ur_rtde reconnects by
    itself and the driver arms the watchdog in the new script)."""
    lab.controller.wait_for(lambda st: st["moving"], 10.0, "a move")
    inject()


def arm_stopped(lab) -> bool:
    """The arm stands still, and either a stopL reached the controller or its program had ended
    (a dead script has halted the arm; ur_rtde sends nothing then)."""
    st, arrived = lab.controller.state(), lab.controller.call("arrivals")["arrivals"]
    return not st["moving"] and (any(cmd == STOPL for _, cmd in arrived) or st["runtime_state"] != PLAYING)


@pytest.mark.parametrize("fault", list(FAULTS))
def test_a_device_lost_or_faulted_mid_episode_aborts_it_safely(tmp_path, fault):
    inject, reason = FAULTS[fault]
    # seed 1's first episode needs probes: the fault comes once the arm moves after the perturbation
    spec = TrialSpec("hammer", "da-grd-pi", episodes=2, seed=1)
    lab, devices, operator, grounder = emulated_backend(spec, tmp_path)
    elab = devices.owned[-1]
    perturb = operator.perturb

    def perturb_then_fault(d, pivot):
        perturb(d, pivot)
        threading.Thread(target=_mid_move, args=(elab, lambda: inject(elab, devices)), daemon=True).start()

    operator.perturb = perturb_then_fault
    lines, at_abort = [], []

    def echo(line):  # the abort's line comes after the episode stopped the arm, before the devices close
        if line.startswith("stopped after episode"):
            at_abort.append(arm_stopped(elab) or elab.controller.state())
        lines.append(line)

    records = run_lab_trial(spec, lab, tmp_path, operator, backend="emulated", devices=devices, grounder=grounder,
                            progress=False, echo=echo).records
    assert [r["outcome"] for r in records] == ["aborted"], [r.get("abort_reason") for r in records]
    assert re.search(reason, records[-1]["abort_reason"]), (records[-1]["abort_reason"],
                                                            controller_said(tmp_path / "virtual-lab"))
    assert at_abort == [True]
    assert "--resume" in lines[-1]
    logged = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert logged[-1]["outcome"] == "aborted" and logged[-1]["episode"] == 0
    assert not devices.arm.connected  # the devices were closed


def test_ctrl_c_mid_episode_stops_the_arm_logs_it_and_resumes(tmp_path):
    spec = TrialSpec("hammer", "da-grd-pi", episodes=1, seed=1)  # probes: the arm moves long after the perturbation
    lab, devices, operator, grounder = emulated_backend(spec, tmp_path)
    elab = devices.owned[-1]
    stops = []
    close = elab.close
    elab.close = lambda: (stops.extend(e["kind"] for e in elab.controller.events("stop")), close())
    _inject_after_perturbation(operator, lambda: _mid_move(elab, lambda: os.kill(os.getpid(), signal.SIGINT)))
    # Ctrl-C as on the operator's terminal (a test process started from a background shell, or
    # an xdist worker, may have SIGINT ignored; the CLI installs this handler itself).
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(TrialInterrupted, match="interrupted during episode 0.*--resume"):
            run_lab_trial(spec, lab, tmp_path, operator, backend="emulated", devices=devices, grounder=grounder,
                          progress=False, echo=lambda *a: None)
    finally:
        signal.signal(signal.SIGINT, before)
    assert stops.count("stopl") >= 2  # the interrupted episode's stop, then the close's
    assert not devices.arm.connected
    rec = json.loads((tmp_path / "episodes.jsonl").read_text().splitlines()[-1])
    assert (rec["episode"], rec["outcome"], rec["abort_reason"]) == (0, "aborted", "interrupted")
    # --resume runs the interrupted episode again; the interrupted record stays in the file, uncounted
    lab, devices, operator, grounder = emulated_backend(spec, tmp_path)
    records = run_lab_trial(spec, lab, tmp_path, operator, backend="emulated", devices=devices, grounder=grounder,
                            progress=False, echo=lambda *a: None, resume=True).records
    assert [r["episode"] for r in records] == [0] and records[0]["outcome"] != "aborted", \
        (records[-1]["abort_reason"], controller_said(tmp_path / "virtual-lab"))
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 2


def _run_then_signal(args, sig, after_line, tmp_path):
    """The CLI started as a background job is (SIGINT ignored, as bash leaves it for one), then
    signalled once ``after_line`` is printed."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen([sys.executable, "-m", "trials.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env, cwd=os.path.dirname(os.path.dirname(__file__)),
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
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
        ["trial", "--backend", backend, "--object", "hammer", "--episodes", "20", "--out", str(out), "--quiet"],
        sig, "ep   0:", tmp_path)  # more episodes than can end before the signal, however late this process sees ep 0
    assert rc == 130, stderr
    assert "Traceback" not in stderr and stderr.strip().count("\n") == 0, stderr
    assert "--resume" in stderr
    logged = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    last = logged[-1]
    assert last["outcome"] == "aborted" and last["abort_reason"] == "interrupted" and last["episode"] >= 1
    assert [r["episode"] for r in logged] == list(range(last["episode"] + 1))  # none after the interrupted one


def test_a_crash_of_the_arm_client_mid_move_is_logged_and_the_trial_resumes(tmp_path):
    """ur_rtde dying with SIGSEGV in the middle of a probe (what its own reconnect does after a
    link drop): the trial's process lives on, the episode is logged aborted naming the arm, the
    arm stands still, and --resume goes on with the next episode (a device's abort is a logged
    outcome; only an interrupted episode runs again)."""
    spec = TrialSpec("hammer", "da-grd-pi", episodes=2, seed=0)
    lab, devices, operator, grounder = emulated_backend(spec, tmp_path)
    handles = devices.owned[-1]
    perturb = operator.perturb

    def perturb_then_crash(d, pivot):
        perturb(d, pivot)
        threading.Thread(target=_mid_move, args=(handles, lambda: os.kill(devices.arm.child_pid, signal.SIGSEGV)),
                         daemon=True).start()

    operator.perturb = perturb_then_crash
    at_abort = []
    records = run_lab_trial(spec, lab, tmp_path, operator, backend="emulated", devices=devices, grounder=grounder,
                            progress=False, echo=lambda line: at_abort.append(handles.controller.state())
                            if line.startswith("stopped after episode") else None).records
    assert records[-1]["outcome"] == "aborted" and records[-1]["episode"] == 0
    assert re.search(r"UR5 at .*died during .*SIGSEGV.*stopped through the dashboard", records[-1]["abort_reason"])
    assert not at_abort[0]["moving"] and at_abort[0]["runtime_state"] != PLAYING
    lab, devices, operator, grounder = emulated_backend(spec, tmp_path)
    records = run_lab_trial(spec, lab, tmp_path, operator, backend="emulated", devices=devices, grounder=grounder,
                            progress=False, echo=lambda *a: None, resume=True).records
    assert [(r["episode"], r["outcome"] == "aborted") for r in records] == [(0, True), (1, False)], \
        ([(r["episode"], r["outcome"], r["abort_reason"]) for r in records], controller_said(tmp_path / "virtual-lab"))


def test_a_device_lost_as_the_recording_starts_aborts_the_episode_not_the_trial_code(tmp_path):
    """The arm's client can die between the perturbation and the first probe (as its recording
    starts): the episode is aborted and logged like any device loss, the recorder's failure noted."""
    spec = TrialSpec("hammer", "da-grd-pi", episodes=1, seed=0)
    lab, devices, operator, grounder = emulated_backend(spec, tmp_path)

    def dies(*a, **k):
        raise ConnectionLost(f"{devices.arm.name}: the ur_rtde client process died during start_recording")

    devices.arm.start_recording = dies
    records = run_lab_trial(spec, lab, tmp_path, operator, backend="emulated", devices=devices, grounder=grounder,
                            progress=False, echo=lambda *a: None).records
    rec = records[0]
    assert rec["outcome"] == "aborted" and "died during start_recording" in rec["abort_reason"]
    assert rec["recording"]["dir"] and "failed" in rec["recording"]
    assert not devices.arm.connected
