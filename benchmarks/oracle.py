"""All methods on the synthetic shapes against the geometric oracle (no physics).

Prints lift rate, task-conditioned success (TCS) and mean probes over lift-success episodes
per shape and method; every method sees the same perturbations.
Run:  python benchmarks/oracle.py [--episodes 50] [--contact-model xy|xyz] [--contact-report exact|pad]
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from dagrd.config import CONTACT_MODELS, PlannerConfig
from dagrd.oracle import CONTACT_REPORTS
from dagrd.policies import POLICIES
from dagrd.shapes import SHAPES
from trials.episodes.demo import run_demo


def _run(job):
    shape, method, episodes, seed, model, report = job
    cfg = PlannerConfig().with_overrides(belief={"contact_model": model})
    rows = [(e.result.lifted, e.evaluation["task_success"], e.result.probes)
            for e in run_demo(shape, method, episodes, seed, contact_report=report, cfg=cfg)]
    return shape, method, np.array(rows, float)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--shapes", default=",".join(SHAPES))
    ap.add_argument("--methods", default=",".join(POLICIES))
    ap.add_argument("--contact-model", default="xy", choices=CONTACT_MODELS)
    ap.add_argument("--contact-report", default="exact", choices=CONTACT_REPORTS)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    shapes, methods = args.shapes.split(","), args.methods.split(",")
    jobs = [(s, m, args.episodes, args.seed, args.contact_model, args.contact_report) for s in shapes for m in methods]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        res = {(s, m): a for s, m, a in pool.map(_run, jobs)}
    print(f"geometric oracle: {args.episodes} episodes per shape and method, seed {args.seed}, "
          f"contact model {args.contact_model}, contact report {args.contact_report} "
          f"({time.perf_counter() - t0:.0f} s)")
    print("lift % / TCS % / mean probes over lifts")
    print(f"| {'shape':9s} | " + " | ".join(f"{m:>17s}" for m in methods) + " |")
    print("|" + "---|" * (len(methods) + 1))
    overall = {m: [] for m in methods}
    for s in shapes:
        cells = []
        for m in methods:
            a = res[(s, m)]
            lift, task = a[:, 0].mean(), a[:, 1].mean()
            probes = a[a[:, 0] > 0, 2].mean() if a[:, 0].any() else float("nan")
            overall[m].append((lift, task, probes))
            cells.append(f"{100 * lift:5.1f} / {100 * task:4.1f} / {probes:4.2f}")
        print(f"| {s:9s} | " + " | ".join(f"{c:>17s}" for c in cells) + " |")
    cells = []
    for m in methods:
        o = np.array(overall[m])
        cells.append(f"{100 * o[:, 0].mean():5.1f} / {100 * o[:, 1].mean():4.1f} / {np.nanmean(o[:, 2]):4.2f}")
    print(f"| {'overall':9s} | " + " | ".join(f"{c:>17s}" for c in cells) + " |")


if __name__ == "__main__":
    main()
