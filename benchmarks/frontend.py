"""Front-end time per capture: both cameras -> segmentation -> grounding -> grasp proposal ->
visual memory, on twin captures of each object (median of several captures; target < 1 s).
Run:  python benchmarks/frontend.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

from sim_twin.objects import OBJECT_NAMES, get_object
from sim_twin.world import TwinWorld
from trials.episodes.capture import capture, twin_grounder

NOMINAL = (0.5, 0.0, 0.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    allt = []
    for name in OBJECT_NAMES:
        obj = get_object(name)
        w = TwinWorld(obj, NOMINAL)
        for cam in w.cameras:
            cam.connect()
        times = []
        for k in range(args.repeats):
            t0 = time.perf_counter()
            cap = capture(w.cameras, obj.instruction, twin_grounder(obj, NOMINAL, 0.0),
                          workspace=(0.3, 0.7, -0.25, 0.25), seed=k)
            times.append(time.perf_counter() - t0)
        allt += times
        print(f"{name:16s} {statistics.median(times) * 1000:7.1f} ms per capture "
              f"({len(cap.segmentation.points)} object points, part {cap.region.part!r})")
    print(f"front end: median {statistics.median(allt) * 1000:.1f} ms, worst {max(allt) * 1000:.1f} ms per capture "
          "(two 320x240 ray-cast cameras included; target < 1 s)")


if __name__ == "__main__":
    main()
