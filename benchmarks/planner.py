"""Planner speed: one belief update and one full decision, for N = 256, 1024, 4096 particles.

A decision is what DA-GRD does before each probe: grasp coverage with local refinement,
candidate generation, and scoring (miss mass, novelty, counterfactual coverage gain).
Run:  python benchmarks/planner.py [--repeats 15] [--shape hammer-t]
"""

from __future__ import annotations

import os

# One BLAS thread: the planner's products are small, and thread hand-offs only add jitter.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--shape", default="hammer-t")
    ap.add_argument("--sizes", default="256,1024,4096")
    args = ap.parse_args(argv)
    shape = get_shape(args.shape)
    memory = memory_from_shape(shape)
    sizes = [int(s) for s in args.sizes.split(",")]
    cases = []
    for n in sizes:
        policy, oracle = prepared_policy(shape, memory, n, 0)
        probe = policy.decide().probe
        outcome = oracle.execute_probe(probe)
        b = policy.belief
        state = (b.poses.copy(), b.weights.copy(), b.loglik.copy(), list(b.free), list(b.contacts), list(b.occupied))

        def restore(b=b, state=state):
            b.poses, b.weights, b.loglik = state[0].copy(), state[1].copy(), state[2].copy()
            b.free, b.contacts, b.occupied = list(state[3]), list(state[4]), list(state[5])

        def update(b=b, restore=restore, probe=probe, outcome=outcome):
            restore()
            b.update(probe, outcome)

        cases.append((n, policy, restore, update))
    times = {n: ([], []) for n in sizes}
    for _ in range(args.repeats):  # round-robin, so machine drift hits every size alike
        for n, policy, restore, update in cases:
            t0 = time.perf_counter()
            update()
            t1 = time.perf_counter()
            restore()
            t2 = time.perf_counter()
            policy.decide()
            t3 = time.perf_counter()
            times[n][0].append((t1 - t0) * 1000)
            times[n][1].append((t3 - t2) * 1000)
    rows = [(n, statistics.median(times[n][0]), statistics.median(times[n][1])) for n in sizes]
    base_n, base_u, base_d = rows[0]
    print(f"planner benchmark: shape={args.shape}, median of {args.repeats} runs, 1 BLAS thread")
    print(f"{'N':>6} {'update ms':>10} {'decision ms':>12} {'update/linear':>14} {'decision/linear':>16}")
    for n, u, d in rows:
        k = n / base_n
        print(f"{n:>6} {u:>10.2f} {d:>12.2f} {u / (base_u * k):>14.2f} {d / (base_d * k):>16.2f}")
    print("targets: decision at N=256 < 20 ms; the /linear columns (time over N-scaled N=256 time)"
          " <= 1.0 mean growth no worse than linear in N")


if __name__ == "__main__":
    main()
