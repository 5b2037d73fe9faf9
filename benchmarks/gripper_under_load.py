"""The emulated gripper's Modbus answers beside busy loops: status round trips through the real
driver (RobotiqGripper, 0.3 s per try, four tries) to (1) the Modbus server alone in a process,
(2) the same beside an idle virtual lab (`dagrd lab emulate`: the twin and every other device,
about fifteen threads that wake thousands of times a second), (3) the virtual lab's own gripper,
and with ``--rt`` (4) the server alone and this client under SCHED_RR priority 1 (needs
CAP_SYS_NICE), beside the virtual lab. All beside the same busy loops, in the same run.

Stress runs of the suite lost a gripper status read after all four tries (an episode aborted)
several times; this reproduces it in two minutes and shows where it comes from. Usage: ``python
benchmarks/gripper_under_load.py [--busy 4] [--seconds 30] [--rt]``. Exit status 1 if a read of
the virtual lab's gripper was lost after all its tries.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drivers.emulated.ur_process import PeerProcess  # noqa: E402
from drivers.interfaces import DeviceError  # noqa: E402
from drivers.robotiq import RobotiqGripper  # noqa: E402
from trials.lab.config import load_lab_config  # noqa: E402
from trials.lab.virtual_client import VirtualLabProcess  # noqa: E402

BUSY = "while True:\n    pass\n"
ALONE = (f"import json, sys\nsys.path.insert(0, {str(ROOT)!r})\nfrom drivers.emulated.robotiq import ModbusGripperServer\n"
         "s = ModbusGripperServer()\nprint(json.dumps({'port': s.port}), flush=True)\n"
         "sys.stdin.read()\ns.close()\n")


def round_trips(port: str, seconds: float) -> dict:
    g = RobotiqGripper(port)
    g.connect()
    g.activate()
    lat, lost = [], []
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        t = time.monotonic()
        try:
            g.status()
            lat.append(time.monotonic() - t)
        except DeviceError:
            lost.append(round(t - t0, 1))
    g.close()
    ms = np.asarray(lat) * 1000
    return {"reads": len(ms), "median_ms": np.median(ms), "p999_ms": np.percentile(ms, 99.9), "max_ms": ms.max(),
            "failed_tries": g.failed_requests, "lost": lost}


def line(what: str, r: dict) -> str:
    return (f"{what:<38} {r['reads']:6d} reads: median {r['median_ms']:5.1f} ms, p99.9 {r['p999_ms']:7.1f} ms, "
            f"max {r['max_ms']:7.1f} ms; failed tries {r['failed_tries']}; reads lost after all tries "
            f"{len(r['lost'])}" + (f" (at {', '.join(f'{t} s' for t in r['lost'][:6])})" if r["lost"] else ""))


def alone(seconds: float, rt: bool = False) -> dict:
    """Round trips to the Modbus server in a process of its own (both under SCHED_RR if ``rt``)."""
    prefix = ["chrt", "-r", "1"] if rt else []
    peer = PeerProcess([*prefix, sys.executable, "-c", ALONE], "the gripper server alone", tempfile.TemporaryFile("w+"),
                       30.0)
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        if rt:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(1))
        return round_trips(peer.ready["port"], seconds)
    finally:
        os.sched_setscheduler(0, before[0], before[1])
        peer.stop()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--busy", type=int, default=4, help="busy loops beside the measurement (default: 4)")
    ap.add_argument("--seconds", type=float, default=30.0, help="seconds of round trips per peer (default: 30)")
    ap.add_argument("--rt", action="store_true", help="also the server alone and the client under SCHED_RR "
                                                       "priority 1 (needs CAP_SYS_NICE)")
    args = ap.parse_args(argv)
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(args.busy)]
    rows = []
    try:
        rows.append(("the Modbus server alone", alone(args.seconds)))
        with tempfile.TemporaryDirectory() as d:
            vlab = VirtualLabProcess("hammer", Path(d) / "vlab")
            try:
                rows.append(("alone, beside a virtual lab", alone(args.seconds)))
                lab = round_trips(load_lab_config(vlab.lab_toml).gripper.port, args.seconds)
                rows.append(("the virtual lab's gripper", lab))
                if args.rt:
                    rows.append(("alone, SCHED_RR, beside a virtual lab", alone(args.seconds, rt=True)))
            finally:
                vlab.close()
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    print(f"gripper status round trips beside {args.busy} busy loop(s), {args.seconds:.0f} s each:")
    for what, r in rows:
        print(line(what, r))
    base = rows[0][1]
    print(f"virtual lab's gripper / alone: max {lab['max_ms'] / base['max_ms']:.1f}x, "
          f"p99.9 {lab['p999_ms'] / base['p999_ms']:.1f}x")
    return 1 if lab["lost"] else 0


if __name__ == "__main__":
    sys.exit(main())
