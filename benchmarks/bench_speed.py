"""How long the paper's benchmark (10 objects x 100 episodes x 5 methods) takes, projected from a
fixed small set: every object, ``--episodes`` episodes each (seed 0), the five methods, on the
bench's own engine and ``--workers`` workers. Prints the median wall time per episode per method
and the projected full-bench time as one line a check can read; with ``--baseline REV`` the same
set also runs on that revision (a git worktree), in the same invocation, and the line adds the
ratio and how many episodes' outcomes differ.

    python benchmarks/bench_speed.py [--episodes 2] [--workers 2] [--repeats 1] [--baseline REV] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FULL = 10 * 100 * 5  # the paper's benchmark: objects x episodes x methods
METHODS = ("ag", "lgws", "lgws-a", "da-grd-pi", "da-grd-ps")
CHILD = """
import sys, time
from pathlib import Path
from sim_twin.objects import OBJECT_NAMES
from trials.bench import run_bench
out, episodes, workers = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
t0 = time.perf_counter()
run_bench(list(OBJECT_NAMES), {methods}, episodes, 0, workers, out, progress=False)
print(time.perf_counter() - t0)
"""


def run_set(tree: Path, episodes: int, workers: int) -> tuple[float, list[dict]]:
    """The set on the code in ``tree``: its wall time and records."""
    with tempfile.TemporaryDirectory(prefix="bench-speed-") as tmp:
        out = Path(tmp) / "run"
        code = CHILD.format(methods=list(METHODS))
        r = subprocess.run([sys.executable, "-c", code, str(out), str(episodes), str(workers)], cwd=tree,
                           capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"bench_speed: the set failed in {tree}:\n{r.stderr[-2000:]}")
        wall = float(r.stdout.strip().splitlines()[-1])
        recs = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    return wall, recs


def outcome_key(r: dict) -> tuple:
    """What an episode came to: its outcome and how many probes it took."""
    return r["outcome"], r.get("probes")


def grasp_moved(a: dict, b: dict, tol_m: float = 0.001, tol_rad: float = 0.01) -> bool:
    """Whether two records' executed grasps differ by more than a millimetre or 0.6 degrees
    (the twin's coasts leave the arm micrometres from where the steps would)."""
    ga, gb = a.get("executed_grasp"), b.get("executed_grasp")
    if ga is None or gb is None:
        return (ga is None) != (gb is None)
    d = [abs(ga[k] - gb[k]) for k in ("x", "y", "z", "width")]
    dyaw = abs((ga["yaw"] - gb["yaw"] + math.pi / 2) % math.pi - math.pi / 2)
    return max(d) > tol_m or dyaw > tol_rad


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=2, help="episodes per object and method (default: 2)")
    ap.add_argument("--workers", type=int, default=2, help="bench workers (default: 2)")
    ap.add_argument("--repeats", type=int, default=1, help="runs of the set; the median wall time counts (default: 1)")
    ap.add_argument("--baseline", metavar="REV", help="also run the set on this git revision, in the same invocation")
    ap.add_argument("--keep", type=Path, metavar="DIR", help="write both runs' records to DIR/NAME.jsonl (default: not kept)")
    args = ap.parse_args()
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
    trees = [("current", ROOT)]
    worktree = None
    if args.baseline:
        worktree = Path(tempfile.mkdtemp(prefix="bench-speed-base-"))
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(worktree), args.baseline],
                       check=True, capture_output=True)
        trees.insert(0, (args.baseline, worktree))
    n = 10 * args.episodes * len(METHODS)
    results = {}
    try:
        for _ in range(args.repeats):
            for name, tree in trees:  # interleaved, so load on the machine hits both alike
                t0 = time.perf_counter()
                wall, recs = run_set(tree, args.episodes, args.workers)
                results.setdefault(name, []).append((wall, recs))
                print(f"  {name}: {n} episodes in {wall:.1f} s ({time.perf_counter() - t0:.1f} s with start-up)",
                      file=sys.stderr)
    finally:
        if worktree is not None:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(worktree)], capture_output=True)
    parts = []
    for name, runs in results.items():
        wall = statistics.median(w for w, _ in runs)
        per = defaultdict(list)
        for r in runs[-1][1]:
            per[r["method"]].append(r["wall_s"])
        medians = " ".join(f"{m} {statistics.median(per[m]):.2f}" for m in METHODS if per[m])
        parts.append((name, wall, wall * FULL / n / 60, medians, runs[-1][1]))
    cur = parts[-1]
    line = (f"bench_speed: projected full bench {cur[2]:.1f} min on {args.workers} workers ({FULL} episodes, from "
            f"{n} in {cur[1]:.1f} s); median s per episode: {cur[3]}")
    if len(parts) == 2:
        base = parts[0]
        a = {(r["object"], r["method"], r["episode"]): r for r in base[4]}
        b = {(r["object"], r["method"], r["episode"]): r for r in cur[4]}
        differ = sorted(k for k in a if k not in b or outcome_key(a[k]) != outcome_key(b[k]))
        moved = sorted(k for k in a if k in b and grasp_moved(a[k], b[k]))
        line += (f"; baseline {base[0]} {base[2]:.1f} min, speed-up x{base[1] / cur[1]:.2f}; outcomes differ in "
                 f"{len(differ)}/{len(a)} episodes" + (f" (first: {':'.join(map(str, differ[0]))})" if differ else "")
                 + f"; executed grasps moved in {len(moved)}")
        if args.keep:
            for name, _, _, _, recs in parts:
                path = args.keep / f"{name}.jsonl"
                path.write_text("".join(json.dumps(r) + "\n" for r in recs))
    print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
