"""Planner speed: one belief update and one full decision, for N = 256, 1024, 4096 particles.

A decision is what DA-GRD does before each probe: grasp coverage with local refinement,
candidate generation, and scoring (miss mass, novelty, counterfactual coverage gain).
Run:  python benchmarks/planner.py [--repeats 15] [--shape hammer-t]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from dagrd.config import PlannerConfig
from dagrd.oracle import GeometricOracle, memory_from_shape
from dagrd.policies import DAGRD
from dagrd.shapes import get_shape


def prepared_policy(shape, memory, n: int, seed: int):
    """A PI policy after the nominal miss and one probe, as in a typical second decision."""
    cfg = PlannerConfig().with_overrides(belief={"n_particles": n})
    true = memory.nominal_pose + np.array([0.03, -0.02, math.radians(20)])
    oracle = GeometricOracle(shape, true)
    policy = DAGRD(cfg, np.random.default_rng(seed))
    policy.begin(memory, oracle.execute_grasp(memory.stale_grasp))
    probe = policy.decide().probe
    policy.observe(probe, oracle.execute_probe(probe))
    return policy, oracle


def median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--shape", default="hammer-t")
    ap.add_argument("--sizes", default="256,1024,4096")
    args = ap.parse_args(argv)
    shape = get_shape(args.shape)
    memory = memory_from_shape(shape)
    sizes = [int(s) for s in args.sizes.split(",")]
    rows = []
    for n in sizes:
        policy, oracle = prepared_policy(shape, memory, n, 0)
        probe = policy.decide().probe or policy.history[-1]
        outcome = oracle.execute_probe(probe)
        poses, weights = policy.belief.poses.copy(), policy.belief.weights.copy()
        free, contacts = list(policy.belief.free), list(policy.belief.contacts)

        def update():
            b = policy.belief
            b.poses, b.weights, b.free, b.contacts = poses.copy(), weights.copy(), list(free), list(contacts)
            b.update(probe, outcome)

        upd = median_ms(update, args.repeats)
        policy.belief.poses, policy.belief.weights = poses, weights
        policy.belief.free, policy.belief.contacts = free, contacts
        dec = median_ms(policy.decide, args.repeats)
        rows.append((n, upd, dec))
    base_n, base_u, base_d = rows[0]
    print(f"planner benchmark: shape={args.shape}, median of {args.repeats} runs")
    print(f"{'N':>6} {'update ms':>10} {'decision ms':>12} {'decision / N-scaled base':>26}")
    for n, u, d in rows:
        print(f"{n:>6} {u:>10.2f} {d:>12.2f} {d / (base_d * n / base_n):>26.2f}")
    print("targets: decision at N=256 < 20 ms; last column <= 1.0 means no worse than linear in N")


if __name__ == "__main__":
    main()
