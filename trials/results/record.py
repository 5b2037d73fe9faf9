"""An episode's record, the one line of episodes.jsonl each episode leaves: its schema, written
down once. Every backend (the twin, the emulated lab, the robot) writes every key; what does not
apply to it is null (``sim_s`` on the robot, ``recording`` in the twin)."""

from __future__ import annotations

import dataclasses
import functools
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

OUTCOMES = ("task_success", "lift_only", "failure", "aborted", "error")
INTERRUPTED = "interrupted"  # the abort reason of an episode cut short by the operator: run again by --resume
ERROR = "error"  # the outcome of an episode the software could not run to its end (the bench's)


@functools.cache
def code_version() -> str:
    """The code that ran an episode: the installed dagrd's version, and the git commit of the
    checkout it runs from where there is one ("+dirty" with uncommitted changes)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("dagrd")
    except PackageNotFoundError:
        v = "unknown"
    root = Path(__file__).resolve().parents[2]
    if (root / ".git").exists():
        try:
            git = ["git", "-C", str(root)]
            commit = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                    timeout=5).stdout.strip()
            dirty = subprocess.run([*git, "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                                   text=True, timeout=5).stdout.strip()
            if commit:
                v += f" ({commit}{'+dirty' if dirty else ''})"
        except (OSError, subprocess.SubprocessError):
            pass  # no git here: the version alone
    return v


@dataclass
class EpisodeRecord:
    # which episode
    method: str
    object: str
    episode: int
    seed: int
    instruction: str | None = None
    backend: str = "sim"
    dry_run: bool = False  # lab: nothing moved (the motions were printed); its outcome measures nothing
    code: str = field(default_factory=code_version)  # the dagrd version (and git commit) that ran it
    # how it ended: task_success, lift_only, failure, aborted (a device or the capture), error (the software)
    outcome: str = "aborted"
    lift_success: bool = False
    task_success: bool = False
    probes: int | None = None
    abort_reason: str | None = None  # aborted: the device or the capture, or "interrupted"
    error: str | None = None  # error: the exception
    traceback: str | None = None
    safety: str | None = None  # aborted on a device: the arm's safety state after the stop
    # what the evaluator knew (the policy never sees it)
    perturbation: dict | None = None  # dx_m, dy_m, dyaw_rad and mode (random, none, free)
    perturbation_measured: dict | None = None  # the cameras' registration after it, or why it failed
    capture: dict | None = None
    capture_bias: dict | None = None  # twin, realism: where the capture placed the object off
    true_pose: list | None = None  # O's pose before the grasp
    true_task_grasp: dict | None = None
    judged_against: str | None = None  # lab: "cameras" or "operator"
    # the scores
    grasp_error: dict | None = None
    grasp_error_modulo_turn: dict | None = None
    task_success_symmetric: bool | None = None
    task_success_stated: bool | None = None  # lab, random: against the perturbation the operator was shown
    lift_rise_m: float | None = None  # twin: the centre of mass rise in the lift-and-hold window; virtual lab: the
    # object's highest rise in the episode, as its lift judge saw it
    upright: bool | None = None  # twin: the object's axis stayed within the upright tilt
    # what happened
    executed_grasp: dict | None = None
    steps: list = field(default_factory=list)
    final_belief: dict | None = None
    realism: dict | None = None  # twin: the realism draws
    calibration: dict | None = None  # twin: the lab calibration files its sensors took
    recording: dict | None = None  # lab: the episode's raw sensor recordings
    mujoco_warnings: dict | None = None  # twin
    sim_s: float | None = None  # twin: simulated seconds of the recovery
    wall_s: float | None = None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def update(self, **values) -> None:
        """Set fields by name; an unknown name is a bug in the caller, not a new key in the log."""
        for k, v in values.items():
            if k not in FIELDS:
                raise AttributeError(f"EpisodeRecord has no field {k!r}")
            setattr(self, k, v)

    @classmethod
    def aborted(cls, method: str, object: str, episode: int, seed: int, reason: str, **known) -> EpisodeRecord:
        """An episode with no outcome to score: a device stopped it, its capture failed, or the
        operator interrupted it (``reason`` INTERRUPTED: kept in the log, not counted, run again)."""
        rec = cls(method, object, episode, seed)
        rec.update(outcome="aborted", abort_reason=reason, **known)
        return rec

    @classmethod
    def failed(cls, method: str, object: str, episode: int, seed: int, error: str,
               traceback: str | None = None) -> EpisodeRecord:
        """An episode the software could not run to its end (not a failed grasp): the bench goes on."""
        return cls(method, object, episode, seed, outcome=ERROR, error=error, traceback=traceback)


FIELDS = tuple(f.name for f in dataclasses.fields(EpisodeRecord))
REQUIRED = ("method", "object", "episode", "outcome", "lift_success", "task_success", "probes")
