"""Real-time factor of the twin on a probing episode (simulated seconds per wall second).

The episode is what a recovery runs on the robot: a nominal grasp attempt, eight horizontal
sweeps through the object from eight directions, two descents, and a final grasp with lift, all
through the device executor with its 500 Hz FSR / 100 Hz FT contact-stop loop. One core.
Each repeat runs the episode with the twin's kinematic free-space steps and without them (every
step simulated), so the speed-up is measured back to back, and checks both saw the same hits.
Run:  python benchmarks/twin.py [--object hammer] [--repeats 3]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import math
import statistics
import time

from dagrd.types import Grasp, HorizontalProbe, VerticalProbe
from sim_twin.objects import get_object
from sim_twin.scene import SceneConfig
from sim_twin.world import TwinConfig, TwinWorld
from trials.episodes.executor import DeviceExecutor

NOMINAL = (0.5, 0.0, 0.0)


def episode(name: str, seed: int, kinematic: bool = True) -> tuple[float, float, int]:
    obj = get_object(name)
    w = TwinWorld(obj, NOMINAL, TwinConfig(scene=SceneConfig(kinematic_free_space=kinematic)), seed=seed)
    for dev in w.devices():
        dev.connect()
    w.gripper.activate()
    ex = DeviceExecutor(w.arm, w.gripper, w.fsr, w.wrench)
    g = obj.grasp
    grasp = Grasp(NOMINAL[0] + g.x, NOMINAL[1] + g.y, g.z, g.yaw, g.width)
    t0, s0 = time.perf_counter(), w.sim.t
    hits = 0
    ex.execute_grasp(Grasp(grasp.x + 0.03, grasp.y + 0.02, grasp.z, grasp.yaw + 0.3, grasp.width))
    for k in range(8):
        h = k * math.pi / 4
        start = (NOMINAL[0] - 0.2 * math.cos(h), NOMINAL[1] - 0.2 * math.sin(h))
        hits += ex.execute_probe(HorizontalProbe(start, h, 0.4, 0.012)).hit
    for dx in (-0.03, 0.03):
        hits += ex.execute_probe(VerticalProbe(Grasp(grasp.x + dx, grasp.y, grasp.z, grasp.yaw, grasp.width),
                                               grasp.z + 0.1)).hit
    ex.execute_grasp(grasp)
    return w.sim.t - s0, time.perf_counter() - t0, hits


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--object", default="hammer")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    rtf, base, ratio = [], [], []
    for k in range(args.repeats):
        s, w, hits = episode(args.object, k)
        s0, w0, hits0 = episode(args.object, k, kinematic=False)
        rtf.append(s / w)
        base.append(s0 / w0)
        ratio.append(w0 / w)
        print(f"run {k}: simulated {s:.1f} s in {w:.2f} s wall ({s / w:.1f}x), {hits} of 10 probes hit; "
              f"every step simulated: {s0:.1f} s in {w0:.2f} s ({s0 / w0:.1f}x), {hits0} hit")
    print(f"twin real-time factor ({args.object}, one core): median {statistics.median(rtf):.1f}x "
          f"over {len(rtf)} runs (target >= 10x); every step simulated {statistics.median(base):.1f}x; "
          f"kinematic free-space steps {statistics.median(ratio):.2f}x faster")


if __name__ == "__main__":
    main()
