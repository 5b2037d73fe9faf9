"""What an emulated lab costs in CPU while nothing happens: a virtual lab started as
``--backend emulated`` starts it (its own process, the UR controller emulator in another), with
the devices connected (the drivers' reader, keep-alive and ur_rtde threads, the ur_rtde client's
process), measured over a quiet stretch. Every CPU-second here is one a test suite on two cores
or a lab PC beside its planner does not have. Prints CPU seconds per wall second, per process,
the median of several stretches.

Usage: ``python benchmarks/emulated_lab_cpu.py [--seconds 3] [--stretches 3]``
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import psutil

from trials.episodes.spec import TrialSpec
from trials.lab.virtual_backend import emulated_backend


def cpu_by_process() -> dict[str, float]:
    """user+system CPU seconds of this process and every descendant, by a short name."""
    me = psutil.Process()
    out = {}
    for p in [me, *me.children(recursive=True)]:
        try:
            t = p.cpu_times()
            cmd = " ".join(p.cmdline()[1:4]) if p is not me else "trial (drivers)"
        except psutil.NoSuchProcess:
            continue
        out[f"{p.pid} {cmd}"[:70]] = t.user + t.system
    return out


def stretch(seconds: float) -> dict[str, float]:
    a, t0 = cpu_by_process(), time.monotonic()
    time.sleep(seconds)
    b, dt = cpu_by_process(), time.monotonic() - t0
    return {k: (b[k] - a.get(k, 0.0)) / dt for k in b}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="length of one stretch (default: 3)")
    ap.add_argument("--stretches", type=int, default=3, help="stretches to take the median of (default: 3)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        _, devices, _, _ = emulated_backend(TrialSpec("hammer", "da-grd-pi", episodes=1), Path(tmp), echo=lambda *a: None)
        try:
            for label, connect in (("virtual lab idle, nothing connected", False), ("devices connected, idle", True)):
                if connect:
                    devices.connect()
                time.sleep(1.0)
                runs = [stretch(args.seconds) for _ in range(args.stretches)]
                print(f"{label}: CPU s per wall s (median of {args.stretches} x {args.seconds:g} s)")
                total = 0.0
                for k in runs[0]:
                    m = statistics.median(r.get(k, 0.0) for r in runs)
                    total += m
                    print(f"  {m:5.2f}  {k}")
                print(f"  {total:5.2f}  all")
        finally:
            devices.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
