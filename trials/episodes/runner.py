"""The one episode runner: capture, perturbation, measurement, recovery, scoring and the
record, the same code for the twin, the emulated lab and the robot. What differs between them
is the world (``trials.episodes.twin_world``, ``trials.episodes.lab_world``): how the object is
placed and moved, what the truth is, who judges the lift, what is recorded beside.

A world provides: ``backend``, ``timeline`` and ``now()`` (the trace's clock), ``view_time``,
``truth_in_view``, ``object`` (the trial object), ``grounder``, the devices (``arm``, ``gripper``,
``fsr``, ``wrench``, ``cameras``, ``detector``, ``limits``, ``table_z``), and the hooks
``begin(rec)``, ``capture_failed(error) -> bool``, ``perturb(d, memory, rec)``,
``measure(memory, rec)``, ``executor(inner)``, ``start(stem)``, ``judge(result, ex, memory, rec)``,
``stop_arm()``, ``stop(rec)`` and ``finish(rec)``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from dagrd.policies import make_policy
from dagrd.recovery import run_recovery
from drivers.errors import InputError
from drivers.interfaces import DeviceError
from sim_twin.world import sample_perturbation

from trials.episodes.capture import capture_memory
from trials.episodes.executor import DeviceExecutor
from trials.episodes.spec import WIDE_XY, WIDE_YAW, TrialSpec, planner_config
from trials.results.evaluate import score_episode
from trials.results.record import EpisodeRecord
from trials.results.trace import BeliefTrace, episode_stem, trace_path


def step_observer(trace: BeliefTrace, view=None):
    """The recovery loop's step hook: the belief trace, and the live view if one is open."""
    def on_step(step, policy) -> None:
        trace.on_step(step, policy)
        if view is not None:
            view.step(trace.t[-1], step.to_dict(), trace.poses[-1], trace.weights[-1])
    return on_step


def drawn_perturbation(spec: TrialSpec, episode: int) -> tuple[float, float, float]:
    """The episode's perturbation, the same for every method and backend of a (seed, object,
    episode)."""
    if spec.perturbation == "random":
        return sample_perturbation(np.random.default_rng([*spec.draw_key(episode), 3]))
    if spec.perturbation == "wide":
        return sample_perturbation(np.random.default_rng([*spec.draw_key(episode), 3]), WIDE_XY, WIDE_YAW)
    return (0.0, 0.0, 0.0)


def within_reach(d, cfg, memory) -> tuple[float, float, float]:
    """A wide perturbation's translation shortened (in twentieths) until the moved object, its
    remembered radius about O, lies inside the planner's workspace and within the arm's reach
    (``cfg.candidates``): a person moving an object keeps it on the table in front of the robot."""
    (x0, x1, y0, y1), reach = cfg.candidates.workspace, cfg.candidates.reach or math.inf
    o, r = np.asarray(memory.origin_xy, float), memory.geometry.radius
    for t in np.linspace(1.0, 0.0, 21):
        x, y = o + t * np.asarray(d[:2], float)
        if x0 + r <= x <= x1 - r and y0 + r <= y <= y1 - r and math.hypot(x, y) + r <= reach:
            return float(t * d[0]), float(t * d[1]), float(d[2])
    return 0.0, 0.0, float(d[2])


def run_episode(spec: TrialSpec, episode: int, world, *, memory_dir: Path | None = None, captures: dict | None = None,
                view=None) -> dict:
    """One episode in ``world``; returns its record (``EpisodeRecord`` as a dict). ``captures``:
    see ``capture_memory``; ``view``: a ``trials.view.sinks.ViewSinks`` it is streamed to."""
    stream = None if view is None else view.open(f"{world.object.name}:{spec.method}:{episode}")
    try:
        return _run(spec, episode, world, memory_dir, captures, stream).to_dict()
    finally:
        if stream is not None:
            view.close(stream)


def _capture(spec, episode, world, rec, memory_dir, captures):
    instruction = rec.instruction
    memory, summary, meta = capture_memory(spec, episode, world.cameras, world.grounder, instruction,
                                           world.limits.workspace[:4], world.table_z, captures)
    rec.capture = summary
    if memory_dir is not None:
        memory_dir.mkdir(parents=True, exist_ok=True)
        memory.save(memory_dir / f"{episode_stem(rec.object, spec.method, episode)}.npz", **meta)
    return memory


def _open_view(stream, world, memory):
    if stream is None:
        return None, []
    from trials.view.episode import EpisodeView

    ev = EpisodeView(stream, memory, world.timeline, truth=world.truth_in_view, to_time=world.view_time)
    ev.at(world.now())
    ev.scene(world.limits.workspace)
    taps = [(world.fsr, ev.fsr), (world.wrench, ev.wrench), (world.gripper, ev.gripper)]
    for dev, fn in taps:
        dev.add_tap(fn)
    return ev, taps


def _run(spec, episode, world, memory_dir, captures, stream) -> EpisodeRecord:
    t0 = time.perf_counter()
    obj = world.object
    rec = EpisodeRecord(spec.method, obj.name, episode, spec.seed, spec.instruction or obj.instruction,
                        backend=world.backend)
    world.begin(rec)
    try:
        memory = _capture(spec, episode, world, rec, memory_dir, captures)
    except ValueError as e:
        if spec.part_boxes or not world.capture_failed(e):  # the same for every episode: the run is refused
            raise InputError(f"capture: {e}") from e
        rec.update(outcome="aborted", abort_reason=f"capture: {e}")
        world.finish(rec)
        rec.wall_s = round(time.perf_counter() - t0, 3)
        return rec
    cfg = planner_config(spec, world.limits, memory)
    d = drawn_perturbation(spec, episode)
    if spec.perturbation == "wide":
        d = within_reach(d, cfg, memory)
    world.perturb(d, memory, rec)
    if spec.perturbation != "none":  # the cameras' measurement, beside the truth; the planner never sees it
        world.measure(memory, rec)
    inner = DeviceExecutor(world.arm, world.gripper, world.fsr, world.wrench, world.detector, finger=memory.finger,
                           table_z=world.table_z, limits=world.limits, contact_position=spec.contact_position,
                           object_height=memory.height, sample_clock=getattr(world, "sample_clock", None))
    ex = world.executor(inner)
    policy = make_policy(spec.method, cfg, np.random.default_rng([*spec.draw_key(episode), 5]))
    ev, taps = _open_view(stream, world, memory)
    trace = BeliefTrace(world.now, world.timeline)
    try:
        world.start(episode_stem(rec.object, spec.method, episode))  # a device lost here aborts it too
        result = run_recovery(policy, ex, memory, on_step=step_observer(trace, ev))
    except DeviceError as e:  # the message names the device (stream, gripper, arm)
        rec.update(outcome="aborted", abort_reason=str(e), safety=world.stop_arm())
    else:
        _score(rec, result, world.judge(result, ex, memory, rec), policy)
    finally:  # also when interrupted: what was recorded is kept
        for dev, fn in taps:
            dev.remove_tap(fn)
        world.stop(rec)
        if memory_dir is not None:
            trace.save(trace_path(memory_dir.parent, rec.object, spec.method, episode))
    if ev is not None:
        ev.at(world.now())
        ev.outcome(rec.to_dict())
    world.finish(rec)
    rec.wall_s = round(time.perf_counter() - t0, 3)
    return rec


def _score(rec: EpisodeRecord, result, judged: dict, policy) -> None:
    """The evaluator's fields from the world's judgement: the task grasp where the object truly
    was (``task_grasp``), whether it lifted (``lift``), its symmetry axis and fold."""
    scores = score_episode(result.final_grasp, judged["task_grasp"], lift=judged["lift"], axis_xy=judged["axis_xy"],
                           fold=judged["fold"])
    d = result.to_dict()
    parts = policy.particles() if policy.recovers and len(result.steps) > 1 else None
    if parts is not None and len(parts[0]):
        rec.final_belief = {"poses": np.round(parts[0], 5).tolist(), "weights": np.round(parts[1], 6).tolist()}
    outcome = "task_success" if scores["task_success"] else "lift_only" if scores["lift_success"] else "failure"
    rec.update(outcome=outcome, **scores, probes=result.probes, executed_grasp=d["executed_grasp"],
               true_task_grasp=judged["task_grasp"].to_dict(), true_pose=list(judged["true_pose"]), steps=d["steps"],
               **judged.get("extra", {}))
