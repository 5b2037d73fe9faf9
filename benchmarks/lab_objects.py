"""The lab-like object set's table: stale-grasp lift with nothing moved, and DA-GRD-PI's lift,
strict TCS (and modulo the mesh's symmetry) and probes after a hidden perturbation, per
object, each rate with its Wilson 95 % interval.

    dagrd bench --object-set lab --methods ag --perturbation none --episodes 20 --seed 3 --out runs/lab-unmoved
    dagrd bench --object-set lab --methods da-grd-pi --episodes 20 --seed 3 --out runs/lab-perturbed
    python benchmarks/lab_objects.py runs/lab-unmoved runs/lab-perturbed
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np
from sim_twin.lab_objects import LAB_OBJECTS
from trials.results.log import read_log
from trials.results.evaluate import wilson


def records(run: Path) -> dict[str, list[dict]]:
    out = defaultdict(list)
    for r in read_log(run):
        out[r["object"]].append(r)
    return out


def rate(flags) -> str:
    k, n = int(sum(flags)), len(flags)
    if n == 0:
        return "–"
    lo, hi = wilson(k, n)
    return f"{100 * k / n:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def table(unmoved: Path, perturbed: Path) -> str:
    a, b = records(unmoved), records(perturbed)
    rows = ["| object | kind | stale lift, unmoved | PI lift | PI TCS strict | PI TCS mod symmetry | PI probes |",
            "|---|---|---|---|---|---|---:|"]
    for o in LAB_OBJECTS:
        ra, rb = a.get(o.name, []), b.get(o.name, [])
        lifted = [r for r in rb if r["lift_success"]]
        probes = np.mean([r["probes"] for r in lifted]) if lifted else float("nan")
        sym = rate([r["task_success_symmetric"] for r in rb]) if any("task_success_symmetric" in r for r in rb) else "–"
        rows.append(f"| {o.name} | {o.kind} | {rate([r['lift_success'] for r in ra])} (n={len(ra)}) "
                    f"| {rate([r['lift_success'] for r in rb])} | {rate([r['task_success'] for r in rb])} "
                    f"| {sym} | {probes:.2f} |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("unmoved", type=Path, help="the AG run with --perturbation none")
    ap.add_argument("perturbed", type=Path, help="the DA-GRD-PI run with random perturbations")
    args = ap.parse_args()
    print(table(args.unmoved, args.perturbed))


if __name__ == "__main__":
    main()
