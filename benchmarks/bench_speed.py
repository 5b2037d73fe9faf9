"""How long the paper's benchmark (10 objects x 100 episodes x 5 methods) takes, projected from a
fixed small set: every object, ``--episodes`` episodes each (seed 0), the five methods, on
``--workers`` workers. Prints the median wall time per episode per method and the projected
full-bench time as one line a check can read. Each ``--baseline REV`` runs the same set on that
revision (a git worktree) in the same invocation, and the line adds the ratio and how many
episodes' outcomes differ; ``--engines local,ray`` runs the current code on each engine and adds
whether their records agree (timings aside).

The floor (skip it with ``--no-floor``): the same set once more on one worker in one process,
every ``mujoco.mj_*`` function and ``mujoco.Renderer``'s calls timed, for the current code and
each baseline. It prints the worker's time, the time inside MuJoCo's own calls, their ratio (the
Python around the physics; 1.0 would be none) and the median capture time per job (both
cameras, segmentation, grounding and proposals: the record's ``capture.seconds``). The timing
wrappers cost about 0.3 us a call, about 1 % of the worker's time, counted on the worker's side.
It also splits out two costs that are not Python around the physics: the method's own
computation (the records' ``plan_s``: the policies' begin, decide and observe, pure numpy, the
code that runs on the robot) and the cameras' Python (captures and the perturbation's
measurement, less the ray casts inside them), and prints the ratio that would remain if every
other line of Python cost nothing: (MuJoCo + method + cameras) / MuJoCo.

    python benchmarks/bench_speed.py [--episodes 2] [--workers 2] [--repeats 1] [--baseline REV ...]
                                     [--engines local,ray] [--keep DIR] [--no-floor]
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
sys.path.insert(0, str(ROOT))
from trials.episodes.bench import ENGINES  # noqa: E402
from trials.results.log import episode_key, without_timings  # noqa: E402
FULL = 10 * 100 * 5  # the paper's benchmark: objects x episodes x methods
METHODS = ("ag", "lgws", "lgws-a", "da-grd-pi", "da-grd-ps")
CHILD = """
import sys, time
from pathlib import Path
from sim_twin.objects import OBJECT_NAMES
from trials.episodes.bench import run_bench
out, episodes, workers, engine = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
t0 = time.perf_counter()
run_bench(list(OBJECT_NAMES), {methods}, episodes, 0, workers, out, progress=False,
          **({{"engine": engine}} if engine != "local" else {{}}))
print(time.perf_counter() - t0)
"""


FLOOR_CHILD = """
import json, sys, time
from pathlib import Path
import mujoco
inside = [0.0]
def timed(f):
    def call(*a, **k):
        t = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            inside[0] += time.perf_counter() - t
    return call
for name in dir(mujoco):
    if name.startswith("mj_") and callable(getattr(mujoco, name)):
        setattr(mujoco, name, timed(getattr(mujoco, name)))
for name in ("update_scene", "render"):
    setattr(mujoco.Renderer, name, timed(getattr(mujoco.Renderer, name)))
vision = [0.0, 0.0]  # seconds in the captures and the cameras' measurements, and MuJoCo's inside them
def seen(f):
    def call(*a, **k):
        t, m = time.perf_counter(), inside[0]
        try:
            return f(*a, **k)
        finally:
            vision[0] += time.perf_counter() - t
            vision[1] += inside[0] - m
    return call
try:  # a baseline older than the one runner has no breakdown
    import trials.episodes.runner as runner, trials.episodes.twin_world as twin_world
    runner.capture_memory = seen(runner.capture_memory)
    twin_world.measure_perturbation = seen(twin_world.measure_perturbation)
except (ImportError, AttributeError):
    vision = None
from sim_twin.objects import OBJECT_NAMES
from trials.episodes.bench import run_bench
out, episodes = Path(sys.argv[1]), int(sys.argv[2])
t0 = time.perf_counter()
run_bench(list(OBJECT_NAMES), {methods}, episodes, 0, 1, out, progress=False)
worker = time.perf_counter() - t0
recs = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
captures = {{(r["object"], r["episode"]): r["capture"]["seconds"] for r in recs if r.get("capture")}}
method = sum(s.get("plan_s", 0.0) for r in recs for s in r.get("steps", []))
print(json.dumps({{"worker_s": worker, "mujoco_s": inside[0], "captures_s": sorted(captures.values()),
                  **({{"method_s": method, "vision_s": vision[0] - vision[1]}} if vision else {{}})}}))
"""


def run_floor(tree: Path, episodes: int) -> dict:
    """The set on one worker in one process with MuJoCo's calls timed (see the module's doc)."""
    with tempfile.TemporaryDirectory(prefix="bench-floor-") as tmp:
        code = FLOOR_CHILD.format(methods=list(METHODS))
        r = subprocess.run([sys.executable, "-c", code, str(Path(tmp) / "run"), str(episodes)], cwd=tree,
                           capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"bench_speed: the floor run failed in {tree}:\n{r.stderr[-2000:]}")
        return json.loads(r.stdout.strip().splitlines()[-1])


def floor_text(f: dict) -> str:
    text = (f"worker {f['worker_s']:.1f} s / inside MuJoCo {f['mujoco_s']:.1f} s = overhead ratio "
            f"{f['worker_s'] / f['mujoco_s']:.2f}, capture {statistics.median(f['captures_s']):.3f} s per job (median)")
    if "method_s" not in f:  # a baseline older than the one runner
        return text
    bound = (f["mujoco_s"] + f["method_s"] + f["vision_s"]) / f["mujoco_s"]
    return (text + f"; of the worker's time the method's own computation {f['method_s']:.1f} s and the "
            f"cameras' Python {f['vision_s']:.1f} s: with no Python around the physics the ratio would be {bound:.2f}")


def run_set(tree: Path, episodes: int, workers: int, engine: str = "local") -> tuple[float, list[dict]]:
    """The set on the code in ``tree`` and ``engine``: its wall time and records."""
    with tempfile.TemporaryDirectory(prefix="bench-speed-") as tmp:
        out = Path(tmp) / "run"
        code = CHILD.format(methods=list(METHODS))
        r = subprocess.run([sys.executable, "-c", code, str(out), str(episodes), str(workers), engine], cwd=tree,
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
    ap.add_argument("--baseline", metavar="REV", action="append", default=[],
                    help="also run the set on this git revision, in the same invocation (repeatable)")
    ap.add_argument("--engines", default="local",
                    help="engines to run the current code on, the first the reference (default: local)")
    ap.add_argument("--keep", type=Path, metavar="DIR", help="write every run's records to DIR/NAME.jsonl (default: not kept)")
    ap.add_argument("--no-floor", action="store_true", help="skip the one-worker run with MuJoCo's calls timed")
    args = ap.parse_args()
    engines = [e.strip() for e in args.engines.split(",") if e.strip()]
    if not engines or any(e not in ENGINES for e in engines):
        ap.error(f"--engines: choose from {', '.join(ENGINES)}")
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
    runs = []  # (name, tree, engine)
    worktrees = []
    try:
        for rev in args.baseline:
            tree = Path(tempfile.mkdtemp(prefix="bench-speed-base-"))
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), rev],
                           check=True, capture_output=True)
            worktrees.append(tree)
            runs.append((rev, tree, "local"))
        runs += [("current" if e == engines[0] else f"current-{e}", ROOT, e) for e in engines]
        n = 10 * args.episodes * len(METHODS)
        results: dict[str, list] = {}
        for _ in range(args.repeats):
            for name, tree, engine in runs:  # interleaved, so load on the machine hits all alike
                t0 = time.perf_counter()
                wall, recs = run_set(tree, args.episodes, args.workers, engine)
                results.setdefault(name, []).append((wall, recs))
                print(f"  {name}: {n} episodes in {wall:.1f} s ({time.perf_counter() - t0:.1f} s with start-up)",
                      file=sys.stderr)
        floors = {}
        if not args.no_floor:
            for name, tree, engine in runs:
                if engine == "local":
                    floors[name] = run_floor(tree, args.episodes)
                    print(f"  {name} floor: {floor_text(floors[name])}", file=sys.stderr)
    finally:
        for tree in worktrees:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True)
    summary = {}
    for name, got in results.items():
        wall = statistics.median(w for w, _ in got)
        per = defaultdict(list)
        for r in got[-1][1]:
            per[r["method"]].append(r["wall_s"])
        medians = " ".join(f"{m} {statistics.median(per[m]):.2f}" for m in METHODS if per[m])
        summary[name] = (wall, wall * FULL / n / 60, medians, {episode_key(r): r for r in got[-1][1]})
        if args.keep:
            (args.keep / f"{name}.jsonl").write_text("".join(json.dumps(r) + "\n" for r in got[-1][1]))
    wall, minutes, medians, cur = summary["current"]
    line = (f"bench_speed: projected full bench {minutes:.1f} min on {args.workers} workers ({FULL} episodes, from "
            f"{n} in {wall:.1f} s); median s per episode: {medians}")
    if "current" in floors:
        line += f"; floor: {floor_text(floors['current'])}"
    for rev in args.baseline:
        b_wall, b_min, _, base = summary[rev]
        differ = sorted(k for k in base if k not in cur or outcome_key(base[k]) != outcome_key(cur[k]))
        moved = sorted(k for k in base if k in cur and grasp_moved(base[k], cur[k]))
        line += (f"; baseline {rev} {b_min:.1f} min, speed-up x{b_wall / wall:.2f}, outcomes differ in "
                 f"{len(differ)}/{len(base)} episodes" + (f" (first: {':'.join(map(str, differ[0]))})" if differ else "")
                 + f", executed grasps moved in {len(moved)}")
        if rev in floors:
            line += f" (its floor: {floor_text(floors[rev])})"
    for e in engines[1:]:
        e_wall, e_min, _, other = summary[f"current-{e}"]
        same = sum(1 for k in cur if k in other and without_timings(cur[k]) == without_timings(other[k]))
        line += f"; engine {e} {e_min:.1f} min, records equal to {engines[0]}'s in {same}/{len(cur)} episodes"
    print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
