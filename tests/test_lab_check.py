"""`dagrd lab check` against the emulated lab: every line passes as it is, and each injected fault
fails exactly the line that names it (the rest still run, or are skipped for that device)."""

import re

import pytest

from trials.cli import main
from trials.lab.virtual_backend import emulated_lab_check
from trials.lab.config import write_template
from trials.lab.check import run_lab_check


def _failed(lines):
    return [(c.device, c.what) for c in lines if c.ok is False]


# the checks a failure leaves undone, shown as skipped (missing-port used to hide them)
SKIPPED = {"missing-port": [("fsr", "USB low-latency mode"), ("fsr", "sample rate"), ("fsr", "rest noise vs calibration")],
           "silent-stream": [("ft300", "rest noise vs calibration")],
           "gripper-fault": [("gripper", "2 mm open/close")],
           "script-stopped": [("arm", "safety mode normal"), ("arm", "watchdog armed"), ("arm", "TCP inside the workspace"),
                              ("arm", "2 mm move up and back")]}


def test_the_emulated_lab_passes_every_check(tmp_path, capsys):
    assert main(["lab", "check", "--backend", "emulated", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "lab check: all" in out and "FAIL" not in out
    for line in ("fsr      sample rate", "ft300    frame rate", "gripper  activation", "arm      watchdog armed",
                 "arm      TCP inside the workspace", "camera0  frames and intrinsics"):
        assert line in out


@pytest.mark.parametrize("inject, want", [
    ("missing-port", [("fsr", "port opens, board talks")]),
    ("silent-stream", [("ft300", "frame rate")]),
    ("gripper-fault", [("gripper", "activation")]),
    ("script-stopped", [("arm", "control script running")]),
])
def test_each_injected_fault_fails_its_own_line(tmp_path, inject, want):
    lab, devices, hooks = emulated_lab_check(tmp_path, inject)
    lines = run_lab_check(lab, devices=devices, after_connect=hooks, echo=None)
    assert _failed(lines) == want, [(c.what, c.figure) for c in lines if not c.ok]
    assert [(c.device, c.what) for c in lines if c.ok is None] == SKIPPED[inject]
    bad = next(c for c in lines if c.ok is False)
    assert bad.fix  # a one-line fix beside it
    assert "activate(reset=True)" not in bad.fix + bad.figure  # no library call for a person at the CLI
    assert any(c.device == "camera0" for c in lines)  # the devices after it were still checked


def test_the_cli_exit_status_says_whether_all_passed(tmp_path, capsys):
    assert main(["lab", "check", "--backend", "emulated", "--inject", "gripper-fault", "--out", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "FAILED (first: gripper activation), 1 not run after them" in out
    assert re.search(r"gripper  2 mm open/close +SKIP  not run: 'activation' failed", out)
    assert re.search(r"then run `dagrd lab check --config \S+lab\S*\.toml` again", out)  # the command, with its config
    assert main(["lab", "check", "--inject", "gripper-fault", "--config", "x.toml"]) == 2  # faults: emulated only


def test_missing_calibration_files_fail_before_any_device_is_touched(tmp_path, capsys):
    cfg = write_template(tmp_path / "lab.toml")
    assert main(["lab", "check", "--config", str(cfg)]) == 1
    out = capsys.readouterr().out
    assert "files    fsr calibration                FAIL" in out and "dagrd calibrate fsr --backend real" in out
    assert "fsr      port opens, board talks        SKIP  not run: a calibration file is missing" in out  # none opened
    assert "arm      controller answers             SKIP" in out  # every undone check shown, none hidden
    assert "4 of 21 checks FAILED (first: files fsr calibration), 17 not run after them" in out


def test_the_fsr_rate_is_the_boards_not_how_fast_a_busy_host_reads_it():
    """A busy host reads the lines late and in bursts (150 a second here) while the board sends
    250 by its clock: the check passes; a board that really sends 150 fails it."""
    import time

    from trials.lab.check import fsr_rate

    class Stream:
        lines_bad = seq_gaps = 0

        def __init__(self, board_hz):
            self.t, self.period = 0.0, 1.0 / board_hz

        def discard_pending(self):
            pass

        def read(self, timeout):
            time.sleep(1.0 / 150)  # the host takes its lines at 150 a second
            self.t += self.period
            return type("Sample", (), {"t_device_s": self.t})()

    ok, text = fsr_rate(Stream(250.0), [], seconds=0.3)
    assert ok and text.startswith("250.0 samples/s by the board's clock"), text
    ok, text = fsr_rate(Stream(150.0), [], seconds=0.3)
    assert not ok and text.startswith("150.0 samples/s"), text


class _PausedHostStream:
    """A 100 Hz sensor's frames as a host reads them on fake time: those sent while the host
    was not scheduled (``paused``, a (from, to) span) wait in the port's buffer and are read
    together when it wakes."""

    def __init__(self, clock, hz=100.0, paused=None):
        self.clock, self.period, self.paused = clock, 1.0 / hz, paused
        self.sent = clock.monotonic()

    def discard_pending(self):
        self.sent = self.clock.monotonic()

    def read(self, timeout):
        due = self.sent + self.period
        if self.paused and self.paused[0] <= due < self.paused[1]:
            due = self.paused[1]  # read when the host wakes
        if due > self.clock.monotonic() + timeout:
            self.clock.sleep(timeout)
            return None
        self.clock.sleep(max(0.0, due - self.clock.monotonic()))
        self.sent += self.period
        return self.sent


def test_the_frame_rate_survives_a_host_pause_and_a_slow_stream_still_fails():
    """A host paused for the last 0.2 s of the 1 s count read a 100 Hz FT300 as 80 frames/s and
    failed the check; the median of the window's stretches reads 100. A 60 Hz stream reads 60."""
    from drivers.clock import FakeClock
    from trials.lab.check import FT_HZ, _rate

    clock = FakeClock()
    t0 = clock.monotonic()
    hz = _rate(_PausedHostStream(clock, paused=(t0 + 0.8, t0 + 1.05)), 1.0, [], clock=clock)
    assert FT_HZ[0] <= hz <= FT_HZ[1], hz
    assert _rate(_PausedHostStream(clock, hz=60.0), 1.0, [], clock=clock) == pytest.approx(60.0, abs=4.0)
    assert _rate(_PausedHostStream(clock), 1.0, [], clock=clock) == pytest.approx(100.0, abs=4.0)
