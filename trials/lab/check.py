"""``dagrd lab check``: the lab's bring-up before any trial. Each device in turn, each check a
line with what was measured, pass or fail, and a one-line fix when it fails. Nothing moves more
than a few millimetres unless ``move`` is asked for.

The devices are the trial's own (``trials.lab.devices.build_devices`` from lab.toml and the calibration
files), so a check that passes here exercises the code a trial will run.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from calibration.files import CalibrationError
from drivers.clock import SYSTEM_CLOCK, Clock
from drivers.interfaces import DeviceError, SafetyState

from trials.lab.config import LabConfig
from trials.lab.devices import LabDevices, build_devices, load_calibrations

FSR_MIN_HZ = 200.0
FT_HZ = (95.0, 105.0)
SMALL_STEP_M = 0.002  # how far the arm and the fingers move without --move
MOVE_STEP_M = 0.02  # with --move


@dataclass
class Check:
    device: str
    what: str
    ok: bool | None  # None: skipped, as an earlier check of its device failed
    figure: str
    fix: str = ""


def expected_checks(move: bool) -> dict[str, tuple[str, ...]]:
    """Each device's checks in their order: those a failure leaves undone are shown as skipped."""
    step = f"{(MOVE_STEP_M if move else SMALL_STEP_M) * 1000:.0f} mm"
    return {"fsr": ("port opens, board talks", "USB low-latency mode", "sample rate", "rest noise vs calibration"),
            "ft300": ("port opens, stream starts", "USB low-latency mode", "frame rate", "rest noise vs calibration"),
            "gripper": ("port opens", "activation", f"{step} open/close"),
            "arm": ("controller answers", "control script running", "safety mode normal", "watchdog armed",
                    "TCP inside the workspace", f"{step} move up and back")}


class _Checks:
    """Collects the lines; a device whose connection failed has its other lines skipped, and says
    so. ``config`` is the lab.toml the fixes' commands name."""

    def __init__(self, echo, config=None):
        self.lines: list[Check] = []
        self.echo = echo
        self.config = f" --config {config}" if config is not None else ""

    def skip_rest(self, device: str, names: tuple[str, ...], why: str | None = None) -> None:
        """Lines for the checks of ``device`` that did not run: one before them failed, or
        ``why`` (the devices were not built)."""
        done = {c.what for c in self.lines if c.device == device}
        failed = next((c.what for c in self.lines if c.device == device and c.ok is False), None)
        for what in names:
            if what not in done and (failed is not None or why):
                c = Check(device, what, None, f"not run: {why or repr(failed) + ' failed'}")
                self.lines.append(c)
                if self.echo:
                    self.echo(format_line(c))

    def add(self, device: str, what: str, ok: bool, figure: str, fix: str = "") -> bool:
        c = Check(device, what, bool(ok), figure, "" if ok else fix.replace("{config}", self.config))
        self.lines.append(c)
        if self.echo:
            self.echo(format_line(c))
        return c.ok

    def run(self, device: str, what: str, fn: Callable[[], tuple[bool, str]], fix: str) -> bool:
        """``fn`` returns (ok, figure); a DeviceError is a failed line with its message as the figure."""
        try:
            ok, figure = fn()
        except DeviceError as e:
            return self.add(device, what, False, str(e), fix)
        return self.add(device, what, ok, figure, fix)


def format_line(c: Check) -> str:
    line = f"{c.device:<8} {c.what:<30} {'SKIP' if c.ok is None else 'PASS' if c.ok else 'FAIL'}  {c.figure}"
    return line + (f"\n{'':<8} {'':<30}       fix: {c.fix}" if c.fix else "")


def _rate(stream, seconds: float, into: list, *, windows: int = 4, clock: Clock = SYSTEM_CLOCK) -> float:
    """Fresh samples for ``seconds`` (appended to ``into``); returns their rate (Hz) as received,
    the median over ``windows`` equal stretches. A host that was not scheduled for a moment
    reads one stretch short and the next long (the device's bytes wait in the port's buffer);
    a stream that is slow is slow in every stretch. Counted over the whole time, one pause at
    its end read as a slow sensor (82 frames/s from a 100 Hz FT300 beside a busy core)."""
    stream.discard_pending()
    span = seconds / windows
    start, counts = clock.monotonic(), []
    for k in range(1, windows + 1):
        end, n = start + k * span, 0
        while (left := end - clock.monotonic()) > 0:
            sample = stream.read(min(0.05, left))
            if sample is not None:
                into.append(sample)
                n += 1
        counts.append(n)
    return float(np.median(counts)) / span


def fsr_rate(fsr, samples: list, seconds: float = 1.0) -> tuple[bool, str]:
    """The board's sample rate by its own clock (each line's microseconds): what the sketch
    sends, whatever this host's load; lines lost on the way show as sequence gaps. The rate
    the host received them at is shown beside it (a busy host reads them late, in bursts)."""
    host_hz = _rate(fsr, seconds, samples)
    t = [s.t_device_s for s in samples]
    board_hz = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0
    return board_hz >= FSR_MIN_HZ, (f"{board_hz:.1f} samples/s by the board's clock (>= {FSR_MIN_HZ:.0f}; "
                                    f"{host_hz:.1f}/s received); {fsr.lines_bad} bad lines, {fsr.seq_gaps} lost")


def _check_fsr(ck: _Checks, fsr, cal) -> None:
    port_fix = ("check the Arduino's USB cable and [fsr] port in lab.toml (ls /dev/ttyACM* /dev/ttyUSB*); "
                "flash drivers/firmware/fsr_stream; baud rate 115200")
    t0 = time.monotonic()
    if not ck.run("fsr", "port opens, board talks", lambda: (True, f"{fsr.name}: streaming "
                                                                   f"{_timed(fsr.connect, t0):.2f} s after opening "
                                                                   "(the board resets on open)"), port_fix):
        return
    ck.add("fsr", "USB low-latency mode", True, f"{fsr.low_latency}")
    samples = []
    if not ck.run("fsr", "sample rate", lambda: fsr_rate(fsr, samples),
                  "a slow or lossy stream: check the sketch's PERIOD_US and the cable; "
                                             "close other programs reading the port"):
        return
    counts = np.array([s.counts for s in samples], float)
    trig = float(cal.values["trigger_counts"])
    base = np.asarray(cal.values["baseline_counts"], float)
    noise = counts.std(axis=0)
    drift = np.abs(counts.mean(axis=0) - base)
    ok = bool(np.all(6 * noise < trig) and np.all(drift < trig / 2))
    ck.add("fsr", "rest noise vs calibration", ok,
           f"std {' / '.join(f'{v:.1f}' for v in noise)} counts (6 sigma below trigger {trig:.0f}); "
           f"baseline off by {' / '.join(f'{v:.0f}' for v in drift)} counts",
           "noisy or drifted pads: nothing may touch them; recalibrate with `dagrd calibrate fsr --backend real{config}`")


def _timed(fn, t0: float) -> float:
    fn()
    return time.monotonic() - t0


def _check_ft(ck: _Checks, wrench, cal) -> None:
    fix = ("check the FT300's power and USB adapter and [ft300] port (or the URCap's host); 19200 baud, slave 9")
    if not ck.run("ft300", "port opens, stream starts",
                  lambda: (wrench.connect(), wrench.start(), (True, f"{wrench.name}: streaming"))[-1], fix):
        return
    if hasattr(wrench, "low_latency"):
        ck.add("ft300", "USB low-latency mode", True, f"{wrench.low_latency}")
    samples = []

    def rate():
        hz = _rate(wrench, 1.0, samples)
        return FT_HZ[0] <= hz <= FT_HZ[1], f"{hz:.1f} frames/s (100 expected); {wrench.frames_bad} bad frames"

    if not ck.run("ft300", "frame rate", rate, "no or few frames: the sensor is not streaming; power-cycle it, "
                                              "check that nothing else opened the port"):
        return
    fz = np.array([w.force[2] for w in samples])
    trig = float(cal.values["fz_trigger_n"])
    ck.add("ft300", "rest noise vs calibration", bool(6 * fz.std() < trig),
           f"Fz std {fz.std():.3f} N (6 sigma below trigger {trig:.2f} N)",
           "a noisy wrist: check the sensor's cable and mounting; recalibrate with `dagrd calibrate ft --backend real{config}`")


def _check_gripper(ck: _Checks, gripper, move: bool) -> None:
    fix = "check the gripper's power, the RS-485 adapter and [gripper] port (or the URCap's host and port)"
    if not ck.run("gripper", "port opens", lambda: (gripper.connect(), (True, gripper.name))[-1], fix):
        return

    def activate():
        t0 = time.monotonic()
        gripper.activate()
        return True, f"active after {time.monotonic() - t0:.2f} s"

    if not ck.run("gripper", "activation", activate,
                  "the activation already reactivates a gripper with a major fault, so the fault came back: clear what "
                  "blocks or jams the fingers (0x0E: overcurrent), check the gripper's power, then run "
                  "`dagrd lab check{config}` again"):
        return
    step = MOVE_STEP_M if move else SMALL_STEP_M

    def open_close():
        w0 = gripper.state().width_m
        target = w0 - step if w0 - step >= 0 else w0 + step
        a = gripper.move(target, 0.03, 20.0).width_m
        b = gripper.move(w0, 0.03, 20.0).width_m
        ok = abs(a - target) < 1.5e-3 and abs(b - w0) < 1.5e-3
        return ok, (f"to {target * 1000:.1f} mm read {a * 1000:.1f} mm, back to {w0 * 1000:.1f} mm read "
                    f"{b * 1000:.1f} mm")

    ck.run("gripper", f"{step * 1000:.0f} mm open/close", open_close,
           "the width read back is off: rerun `dagrd calibrate gripper --backend real{config}`, or something is in the way")


def _check_arm(ck: _Checks, arm, limits, move: bool) -> None:
    if not ck.run("arm", "controller answers", lambda: (arm.connect(), (True, f"{arm.name}: RTDE and dashboard "
                                                                             "connected"))[-1],
                  "check [robot] host, the network cable, and that the controller is on (ping it)"):
        return
    if not ck.run("arm", "control script running", lambda: (arm.program_running(), "RTDE control script " +
                                                            ("running" if arm.program_running() else "not running")),
                  "the pendant stopped it or it never started: put the robot in remote control, press play or "
                  "reconnect (dagrd uploads it on connect)"):
        return
    state = None

    def safety():
        nonlocal state
        state = arm.safety_state()
        return state is SafetyState.NORMAL, f"safety mode {state.value}"

    if not ck.run("arm", "safety mode normal", safety,
                  "clear the stop on the pendant (protective stop: unlock it; safeguard: close the guard; "
                  "emergency: release the button)"):
        return
    ck.add("arm", "watchdog armed", arm.watchdog_arms > 0 and arm.kick_error is None,
           f"{arm.watchdog_hz} Hz, set {arm.watchdog_arms} time(s)"
           + (f"; kicker failed: {arm.kick_error}" if arm.kick_error else ""),
           "the controller refused the RTDE watchdog: update ur_rtde and the controller's software")
    pose = arm.tcp_pose()
    ck.add("arm", "TCP inside the workspace", arm.limits.contains(pose),
           f"TCP ({pose[0]:.3f}, {pose[1]:.3f}, {pose[2]:.3f}) m; box {list(arm.limits.workspace)}",
           "jog the arm into [limits] workspace_m on the pendant (every motion is refused outside it)")
    step = MOVE_STEP_M if move else SMALL_STEP_M

    def small_move():
        up = [*pose[:2], pose[2] + step, *pose[3:]]
        arm.move_linear(up, 0.02, 0.5)
        z = arm.tcp_pose()[2]
        arm.move_linear(pose, 0.02, 0.5)
        back = math.dist(arm.tcp_pose()[:3], pose[:3])
        return abs(z - up[2]) < 1e-3 and back < 1e-3, f"up {(z - pose[2]) * 1000:.1f} mm and back to " \
                                                      f"{back * 1000:.1f} mm of the start"

    ck.run("arm", f"{step * 1000:.0f} mm move up and back", small_move,
           "the arm did not move as commanded: read the message above and the pendant's log")


def _check_cameras(ck: _Checks, cameras, cal) -> None:
    for i, cam in enumerate(cameras):
        name = f"camera{i}"
        if not ck.run(name, "connects", lambda: (cam.connect(), (True, cam.name))[-1],
                      "check the RealSense's USB 3 cable and [camera] serial; `rs-enumerate-devices` lists it"):
            continue

        def frame():
            f = cam.capture()
            h, w = f.depth_m.shape
            valid = float(np.mean(f.depth_m > 0))
            fx, fy = f.K[0, 0], f.K[1, 1]
            ok = fx > 0 and fy > 0 and valid > 0.5 and f.color.shape[:2] == (h, w)
            want = cal.values if cal is not None else None
            if want is not None:
                ok = ok and (w, h) == (want["width"], want["height"])
            return ok, f"{w}x{h}, fx {fx:.1f} fy {fy:.1f} px, depth valid on {100 * valid:.0f} % of pixels"

        ck.run(name, "frames and intrinsics", frame,
               "no depth or the wrong resolution: check [camera] width/height against the camera calibration; "
               "clean the lens, keep the table in view")


def run_lab_check(lab: LabConfig, *, move: bool = False, echo=print, devices: LabDevices | None = None,
                  after_connect: dict | None = None) -> list[Check]:
    """Every check, device by device; returns the lines (``all(c.ok for c in ...)`` is the verdict).
    ``after_connect`` (device -> callable) lets the emulated lab inject a fault once a device is up."""
    ck = _Checks(echo, lab.path)
    hooks = after_connect or {}
    cal = {}
    # A virtual lab's cameras carry their registration in each recording (no calibration file).
    own_cameras = devices is not None or lab.virtual_lab is not None
    kinds = ("fsr", "ft", "gripper") + (() if own_cameras else ("camera",))
    for kind in kinds:
        try:
            cal.update(load_calibrations(lab, (kind,)))
            ck.add("files", f"{kind} calibration", True, f"{cal[kind].unit}, {cal[kind].date}")
        except CalibrationError as e:
            ck.add("files", f"{kind} calibration", False, str(e),
                   f"run `dagrd calibrate {kind} --backend real --config {lab.path}`")
    expected = expected_checks(move)
    if len(cal) < len(kinds):  # the trial's devices are built with their calibrations
        for key, names in expected.items():
            ck.skip_rest(key, names, "a calibration file is missing")
        return ck.lines
    devices = devices or build_devices(lab)
    try:
        for key, fn in (("fsr", lambda: _check_fsr(ck, devices.fsr, cal["fsr"])),
                        ("ft300", lambda: _check_ft(ck, devices.wrench, cal["ft"])),
                        ("gripper", lambda: _check_gripper(ck, devices.gripper, move)),
                        ("arm", lambda: _check_arm(ck, devices.arm, devices.limits, move)),
                        ("camera", lambda: _check_cameras(ck, devices.cameras, cal.get("camera")))):
            if key in hooks:
                _with_hook(devices, key, hooks[key])
            fn()
            ck.skip_rest(key, expected.get(key, ()))
    finally:
        devices.close()
    return ck.lines


def _with_hook(devices: LabDevices, key: str, hook) -> None:
    """Run ``hook`` right after the device's connect() (fault injection in the emulated lab)."""
    dev = {"fsr": devices.fsr, "ft300": devices.wrench, "gripper": devices.gripper, "arm": devices.arm}.get(key)
    if dev is None:
        hook()
        return
    connect = dev.connect

    def connect_then_hook():
        connect()
        hook()

    dev.connect = connect_then_hook


def summary_line(lines: list[Check]) -> str:
    failed = [c for c in lines if c.ok is False]
    skipped = sum(c.ok is None for c in lines)
    if not failed and not skipped:
        return f"lab check: all {len(lines)} checks passed"
    first = f" (first: {failed[0].device} {failed[0].what})" if failed else ""
    return (f"lab check: {len(failed)} of {len(lines)} checks FAILED{first}"
            + (f", {skipped} not run after them" if skipped else ""))
