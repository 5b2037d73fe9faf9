"""Contact-stop latency and FT300 stream endurance, on the real drivers against emulated peers.

Latency: the emulated Arduino streams at 500 samples/s on a pty; the UR5 driver drives the
controller emulator (its own process) through the installed ur_rtde, in a child process
(``IsolatedUR5``, as trials run it) or with ``--client in-process`` in this one; the executor's
own contact-stop loop (asynchronous moveL, FSR samples polled, stopL) runs a sweep, and at a
random moment the pad is pressed. Measured: from the moment the first over-threshold line has
been written to the pty (the emulator's clock) to the moment the stopL command arrives at the
controller emulator over RTDE (its clock; both are the machine's monotonic clock). Targets:
median <= 10 ms, p99 <= 20 ms, no press missed.

Reader gaps: the FSR reader thread's longest pause between two reads of its port during each
kind of ur_rtde call (constructors, moves, stops, script uploads, disconnects), against the
stall limit; the median of ``--gap-runs`` connect-to-close runs is judged. A call that holds
this process's GIL (ur_rtde's constructors in process: 125 ms; its disconnect: 500 ms) freezes
the reader in every run; a machine too busy to schedule the reader for a moment does so in one.

Endurance: the emulated FT300 streams 100 Hz frames for ``--minutes``; the reader must deliver
every frame sent (zero lost, zero bad, zero overruns).

Exit status 1 if a press was missed or a frame lost; with ``--check-speed`` also if a latency
target is missed. Usage: ``python benchmarks/contact_stop.py [--trials 200] [--minutes 10]``.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import threading
import time

import numpy as np

from drivers.contact import ContactDetector
from drivers.emulated.sensors import ArduinoEmulator, FT300Emulator
from drivers.emulated.ur_controller import STOPL
from drivers.emulated.ur_process import ControllerProcess
from drivers.fsr import ArduinoFSR
from drivers.ft300 import FT300
from drivers.interfaces import StreamStalled
from drivers.stream import DEFAULT_STALL_S
from drivers.ur5 import UR5
from drivers.ur5_isolated import IsolatedUR5
from trials.episodes.executor import DeviceExecutor, tcp_pose_for

ADDRESS = "127.0.3.1"

REST, PRESS = (40, 40), (400, 40)


class Press:
    """The FSR signal: at rest until ``press()``; notes when the first pressed line was written.
    Only lines written after this trial's press count: the emulator's thread may still be writing
    a line of the previous trial's press while the next trial resets."""

    def __init__(self):
        self.pressed = False
        self.pressed_at = math.inf
        self.first_written: float | None = None

    def reset(self) -> None:
        self.pressed, self.pressed_at, self.first_written = False, math.inf, None

    def press(self) -> None:
        self.pressed_at = time.monotonic()
        self.pressed = True

    def counts(self):
        return PRESS if self.pressed else REST

    def on_write(self, seq, counts, t):
        if counts == PRESS and self.first_written is None and t >= self.pressed_at:
            self.first_written = t


def _arm(client: str, host: str):
    return IsolatedUR5(host) if client == "child" else UR5(host)


def _stopl_arrivals(emu, since: float) -> list[float]:
    return [t for t, cmd in emu.call("arrivals", since=since)["arrivals"] if cmd == STOPL]


def latency(trials: int, rate_hz: float, seed: int, client: str = "child") -> tuple[list[float], list[str]]:
    """Each caught press's latency (s), and for each missed one what went missing."""
    rng = random.Random(seed)
    press = Press()
    emu = ArduinoEmulator(press.counts, rate_hz=rate_hz, on_write=press.on_write)
    robot = ControllerProcess(ADDRESS, tcp_offset_m=0.2)
    arm = _arm(client, ADDRESS)
    fsr = ArduinoFSR(emu.port)
    out, missed = [], []
    try:
        arm.connect()
        fsr.connect()
        ex = DeviceExecutor(arm, None, fsr, None, ContactDetector())
        for k in range(trials):
            y0, y1 = (-0.2, 0.2) if k % 2 == 0 else (0.2, -0.2)
            arm.move_linear(tcp_pose_for(0.5, y0, 0.1, 0.0), 0.25, 1.0)
            press.reset()
            time.sleep(0.05)  # let the last pressed lines of the previous trial pass (the tare reads one sample)
            t_sweep = time.monotonic()
            timer = threading.Timer(rng.uniform(0.2, 0.6), press.press)
            timer.start()
            event, _, _ = ex._monitored(tcp_pose_for(0.5, y1, 0.1, 0.0), 0.05, vertical=False)
            timer.join()
            stops = _stopl_arrivals(robot, t_sweep)
            why = [w for w, bad in (("no pressed line written after the press", press.first_written is None),
                                   ("the executor saw no contact", event is None),
                                   ("no stopL reached the controller", not stops)) if bad]
            if why:
                missed.append(f"press {k + 1}, {press.pressed_at - t_sweep:.2f} s into its sweep: {', '.join(why)}")
                continue
            out.append(stops[0] - press.first_written)
    finally:
        fsr.close()
        arm.close()
        robot.close()
        emu.close()
    return out, missed


def reader_gaps(client: str, runs: int = 3) -> dict[str, list[float]]:
    """The FSR reader's longest gap (s) during each kind of ur_rtde call, one per run."""
    gaps: dict[str, list[float]] = {}
    for _ in range(runs):
        for name, g in _reader_gaps(client).items():
            gaps.setdefault(name, []).append(g)
    return gaps


def _reader_gaps(client: str) -> dict[str, float]:
    emu = ArduinoEmulator(lambda: REST, rate_hz=500.0)
    robot = ControllerProcess(ADDRESS, tcp_offset_m=0.2)
    fsr = ArduinoFSR(emu.port)
    arm = _arm(client, ADDRESS)
    gaps = {}
    try:
        fsr.connect()
        reader = fsr._reader

        def timed(name, fn):
            reader.take_longest_gap()
            fn()
            gaps[name] = max(gaps.get(name, 0.0), reader.take_longest_gap())

        timed("connect (the constructors)", arm.connect)
        timed("moveL, waited", lambda: arm.move_linear(tcp_pose_for(0.5, 0.0, 0.2, 0.0), 0.25, 1.0))
        timed("moveL, async, and its polls", lambda: (arm.move_linear(tcp_pose_for(0.5, 0.1, 0.2, 0.0), 0.25, 1.0,
                                                                      wait=False), time.sleep(0.2)))
        timed("stopL", lambda: arm.stop(2.0))
        timed("reading the pose", lambda: [arm.tcp_pose() for _ in range(50)])
        timed("close (stop script, disconnect)", arm.close)
    finally:
        fsr.close()
        robot.close()
        emu.close()
    return gaps


def endurance(minutes: float) -> dict:
    emu = FT300Emulator(lambda: ((0.5, -0.25, 9.81), (0.01, 0.0, -0.002)))
    ft = FT300(emu.port)
    got = 0
    try:
        ft.connect()
        ft.start()
        end = time.monotonic() + minutes * 60
        while time.monotonic() < end:
            if ft.read(0.5) is not None:
                got += 1
        emu.streaming.clear()  # the sensor goes quiet; what is in flight must still arrive
        try:
            while True:
                if ft.read(0.3) is not None:
                    got += 1
        except StreamStalled:  # silent for the stall limit: everything sent has been read
            pass
        return {"sent": emu.frames_sent, "received": got, "frames_ok": ft.frames_ok, "frames_bad": ft.frames_bad,
                "overruns": ft.overruns, "seconds": minutes * 60}
    finally:
        ft.close()
        emu.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=100, help="presses to time")
    ap.add_argument("--rate", type=float, default=500.0, help="FSR samples per second")
    ap.add_argument("--minutes", type=float, default=10.0, help="FT300 endurance run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--client", choices=("child", "in-process"), default="child",
                    help="ur_rtde in a child process, as trials run it, or in this one")
    ap.add_argument("--gap-runs", type=int, default=3, help="connect-to-close runs for the reader gaps (median)")
    ap.add_argument("--check-speed", action="store_true", help="exit 1 if a latency target is missed")
    args = ap.parse_args(argv)
    ok = True
    lat, missed = latency(args.trials, args.rate, args.seed, args.client)
    ms = np.array(lat) * 1000
    print(f"contact stop through ur_rtde ({args.client} client), {args.trials} presses at {args.rate:.0f} "
          f"samples/s: missed {len(missed)}")
    for line in missed:
        print(f"  missed {line}")
    if len(ms):
        med, p99 = float(np.median(ms)), float(np.percentile(ms, 99))
        print(f"  first over-threshold line written -> stopL: median {med:.2f} ms, p99 {p99:.2f} ms, "
              f"max {ms.max():.2f} ms, min {ms.min():.2f} ms  (targets: median <= 10, p99 <= 20)")
        speed_ok = med <= 10 and p99 <= 20
        print(f"  latency targets {'met' if speed_ok else 'MISSED'}")
        ok &= speed_ok or not args.check_speed
    ok &= not missed
    gaps = reader_gaps(args.client, args.gap_runs)
    print(f"FSR reader's longest gap during each ur_rtde call ({args.client} client; stall limit "
          f"{DEFAULT_STALL_S * 1000:.0f} ms; median and max of {args.gap_runs} runs):")
    medians = {name: float(np.median(g)) for name, g in gaps.items()}
    for name, g in gaps.items():
        over = "  OVER THE STALL LIMIT" if medians[name] > DEFAULT_STALL_S else ""
        print(f"  {name:34s} {medians[name] * 1000:7.1f} ms (max {max(g) * 1000:.1f}){over}")
    ok &= args.client != "child" or max(medians.values()) <= DEFAULT_STALL_S
    e = endurance(args.minutes)
    lost = e["sent"] - e["received"]
    print(f"FT300 stream, {e['seconds']:.0f} s at 100 Hz: sent {e['sent']}, received {e['received']}, lost {lost}, "
          f"bad {e['frames_bad']}, overruns {e['overruns']}, {e['received'] / max(e['seconds'], 1e-9):.1f} frames/s")
    ok &= lost == 0 and e["frames_bad"] == 0 and e["overruns"] == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
