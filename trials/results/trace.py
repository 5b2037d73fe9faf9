"""Every step's belief of an episode (particles and weights, and when), kept beside its visual
memory so that a logged episode can be replayed (``dagrd view``) and studied after the fact.

``OUT/belief/OBJECT-METHOD-EPISODE.npz`` (beside ``OUT/memory/`` with the same names): the
particles of all steps concatenated, ``offsets`` marking where each step's start (a belief can
change size as it resamples)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from drivers.errors import InputError

TIMELINES = ("sim_time", "wall_time")  # the twin's simulated seconds; seconds since the epoch on the robot


def episode_stem(obj: str, method: str, episode: int) -> str:
    """The name every per-episode file shares (memory, belief, recordings)."""
    return f"{obj}-{method}-{episode:04d}"


def trace_path(run_dir: Path, obj: str, method: str, episode: int) -> Path:
    return run_dir / "belief" / f"{episode_stem(obj, method, episode)}.npz"


def logged_episode(run_dir: Path, obj: str, method: str, episode: int):
    """A logged episode's record and visual memory (for its figure and its replay)."""
    from dagrd.memory import VisualMemory

    from trials.results.log import read_log

    recs = [r for r in read_log(run_dir) if (r["object"], r["method"], r["episode"]) == (obj, method, episode)]
    if not recs:
        raise InputError(f"--episode: {run_dir} has no logged episode {obj}:{method}:{episode}")
    rec = recs[-1]
    mem_path = run_dir / "memory" / f"{episode_stem(obj, method, episode)}.npz"
    if not mem_path.exists():
        raise InputError(f"--episode: {obj}:{method}:{episode} has no visual memory ({mem_path}): it ended before "
                         f"its capture ({rec.get('abort_reason') or rec.get('error') or rec['outcome']})")
    return rec, VisualMemory.load(mem_path)[0]


@dataclass
class BeliefTrace:
    """Collects the belief after each step; ``on_step`` is the recovery loop's hook."""

    clock: object  # () -> the time on ``timeline``
    timeline: str = "sim_time"
    t: list[float] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    weights: list[np.ndarray] = field(default_factory=list)

    def __post_init__(self):
        if self.timeline not in TIMELINES:
            raise InputError(f"belief trace: timeline {self.timeline!r} is not one of {TIMELINES}")

    def on_step(self, step, policy) -> None:
        parts = policy.particles() if policy.memory is not None else None  # None: the nominal grasp held
        poses, w = (np.zeros((0, 3)), np.zeros(0)) if parts is None else parts
        self.t.append(float(self.clock()))
        self.steps.append(step.index)
        self.kinds.append(step.kind)
        self.poses.append(np.asarray(poses, np.float32).copy())
        self.weights.append(np.asarray(w, np.float32).copy())

    def __len__(self) -> int:
        return len(self.t)

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        sizes = [len(p) for p in self.poses]
        np.savez_compressed(
            path, t=np.asarray(self.t, float), steps=np.asarray(self.steps, np.int32),
            offsets=np.concatenate(([0], np.cumsum(sizes))).astype(np.int64),
            poses=np.concatenate(self.poses) if self.poses else np.zeros((0, 3), np.float32),
            weights=np.concatenate(self.weights) if self.weights else np.zeros(0, np.float32),
            meta=np.array(json.dumps({"timeline": self.timeline, "kinds": self.kinds})))

    @classmethod
    def load(cls, path: Path) -> "BeliefTrace":
        try:
            z = np.load(path)
            meta = json.loads(str(z["meta"]))
            off = z["offsets"]
            tr = cls(clock=None, timeline=meta["timeline"], t=z["t"].tolist(), steps=z["steps"].tolist(),
                     kinds=list(meta["kinds"]))
            tr.poses = [z["poses"][a:b] for a, b in zip(off[:-1], off[1:])]
            tr.weights = [z["weights"][a:b] for a, b in zip(off[:-1], off[1:])]
        except (OSError, KeyError, ValueError) as e:
            raise InputError(f"{path}: not a belief trace ({e})") from e
        if not (len(tr.t) == len(tr.steps) == len(tr.kinds) == len(tr.poses)):
            raise InputError(f"{path}: not a belief trace (its arrays differ in length)")
        return tr
