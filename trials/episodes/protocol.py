"""The trial protocol on the twin: capture, hidden perturbation, recovery, scoring, and the
episode log (append-only, flushed per episode, resumable).

Every method sees the same perturbation and the same capture for the same (seed, episode).
"""

from __future__ import annotations

import functools
import math
import re
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dagrd.config import PlannerConfig
from dagrd.grounding import ImageBoxPart, PartNameGrounder, match_part
from dagrd.policies import POLICIES, make_policy
from dagrd.registration import register_se2
from dagrd.se2 import compose, inverse
from dagrd.recovery import run_recovery
from drivers.contact import ContactDetector
from drivers.interfaces import DeviceError
from sim_twin.objects import OBJECT_NAMES, get_object, object_from_mesh
from sim_twin.viewer import NO_DISPLAY, attach_viewer, display_available
from sim_twin.world import TwinWorld, sample_perturbation

from trials.episodes.capture import capture, on_known_table, twin_grounder
from trials.results.log import INTERRUPTED, EpisodeLog
from trials.results.evaluate import UPRIGHT_TILT, lift_success, lift_window_rise, registration_error, score_episode, scored_fold, tilt
from trials.episodes.executor import DeviceExecutor, MotionLimits, transit_height
from trials.results.trace import BeliefTrace, episode_stem, trace_path
from trials.episodes.twin_setup import calibrated, episode_world, profile

NOMINAL = (0.5, 0.0, 0.0)


@dataclass(frozen=True)
class TrialSpec:
    object: str | None
    method: str
    episodes: int = 10
    seed: int = 0
    perturbation: str = "random"
    contact_model: str = "xy"
    contact_position: str = "pad"
    instruction: str | None = None
    mesh: str | None = None
    mesh_mass: float | None = None  # None: the parts file's mass_kg, else 0.2 kg
    mesh_scale: float = 1.0
    part_boxes: tuple[str, ...] = ()  # "NAME:CAMERA:u0,v0,u1,v1" boxes drawn on the captured images
    grounder: str = "parts"  # parts: annotated parts or --part-box; owlv2: the open-vocabulary detector
    grounder_model: str | None = None  # owlv2: a save_pretrained directory (default: the local cache)
    realism: str = "nominal"  # the twin's realism profile: nominal, lab (built in)
    realism_file: str | None = None  # a lab's own profile (TOML), instead of a built-in one
    realism_factors: tuple[str, ...] = ()  # only these factors of the profile (default: all of it)
    calibration: str | None = None  # a lab's calibration files for the twin's FSR and FT units

    def run_key(self) -> dict:
        """What must match for a resumed run to be the same run."""
        return {k: v for k, v in asdict(self).items() if k != "episodes"}

    def capture_key(self, episode: int) -> tuple:
        """What an episode's capture depends on (not the method, nor what happens after it)."""
        skip = ("episodes", "method", "perturbation", "contact_model", "contact_position")
        return (*(v for k, v in asdict(self).items() if k not in skip), episode)


def parse_part_box(text: str) -> ImageBoxPart:
    """``NAME:CAMERA:u0,v0,u1,v1`` -> a part drawn on captured image CAMERA (0 or 1)."""
    try:
        name, cam, box = text.rsplit(":", 2)
        u0, v0, u1, v1 = (int(b) for b in box.split(","))
        cam_i = int(cam)
    except ValueError:
        raise ValueError(f"--part-box: {text!r} is not NAME:CAMERA:u0,v0,u1,v1") from None
    if not name or u1 < u0 or v1 < v0 or cam_i < 0:
        raise ValueError(f"--part-box: {text!r} needs a name, a camera index >= 0 and u0 <= u1, v0 <= v1")
    return ImageBoxPart(name, cam_i, (u0, v0, u1, v1))


def resolve_object(spec: TrialSpec):
    if spec.mesh:
        return object_from_mesh(spec.mesh, mass=spec.mesh_mass, scale=spec.mesh_scale, instruction=spec.instruction)
    return get_object(spec.object)


@dataclass(frozen=True)
class LabelObject:
    """What the robot needs of an object it has no model of: a name for the log and an
    instruction (by default the first drawn part's); its parts are the --part-box boxes."""

    name: str
    instruction: str


def lab_object(spec: TrialSpec):
    """The object of a lab trial: a twin object or mesh when one is named (the emulated lab needs
    it as its plant), otherwise the label itself."""
    if spec.mesh or spec.object in OBJECT_NAMES:
        return resolve_object(spec)
    part = parse_part_box(spec.part_boxes[0]).name if spec.part_boxes else "body"
    return LabelObject(spec.object, spec.instruction or f"grasp the {spec.object} by the {part}")


def planner_config(spec: TrialSpec, limits: MotionLimits, memory=None) -> PlannerConfig:
    """The planner's limits from the motion limits: the workspace box and, given the visual
    memory, the arm's reach at the height its transits run at (taller objects, less reach)."""
    x0, x1, y0, y1 = limits.workspace[:4]
    margin = 0.03  # the TCP sits up to a finger and a clearance behind the probe's finger
    cand = {"workspace": (x0 + margin, x1 - margin, y0 + margin, y1 - margin)}
    if memory is not None:
        cand["reach"] = limits.reach_radius(transit_height(limits, memory.table_z, memory.height),
                                            memory.finger.flange_to_tip) - margin
    return PlannerConfig().with_overrides(belief={"contact_model": spec.contact_model}, candidates=cand)


class _ScoringExecutor:
    """Passes probes and grasps through, noting for the evaluator only (the policy never sees
    it) the object's true pose before each grasp and the sim times of its lift-and-hold window."""

    def __init__(self, inner: DeviceExecutor, world: TwinWorld):
        self.inner, self.world = inner, world
        self.pose_before_grasp = None
        self.window: tuple[float, float] | None = None  # the last grasp's lift-and-hold window
        self._marks: dict[str, float] = {}
        inner.on_phase = lambda name: self._marks.__setitem__(name, world.sim.t)

    def execute_probe(self, probe):
        return self.inner.execute_probe(probe)

    def execute_grasp(self, grasp):
        self.pose_before_grasp = self.world.evaluator.object_pose()
        self._marks = {}
        out = self.inner.execute_grasp(grasp)
        m = self._marks
        self.window = (m["lift"], m["held"]) if "lift" in m and "held" in m else None
        return out


def measure_perturbation(cameras, memory, workspace, seed: int) -> dict:
    """The displacement the static cameras see: the scene captured again after the perturbation,
    its object cloud registered to the remembered one in SE(2) about O. For the evaluator only."""
    from dagrd.perception import segment_object

    frames = [cam.capture() for cam in cameras]
    seg = on_known_table(segment_object(frames, workspace, np.random.default_rng([seed, 11])), memory.table_z)
    before = memory.capture_points + [memory.origin_xy[0], memory.origin_xy[1], memory.table_z]
    return register_se2(before, seg.points, memory.origin_xy)


def capture_memory(spec: TrialSpec, episode: int, cameras, grounder, instruction: str, limits: MotionLimits,
                   rec: dict, memory_dir: Path | None, captures: dict | None = None, table_z: float | None = None):
    """The episode's capture -> visual memory, noted in ``rec`` and saved under ``memory_dir``.
    ``captures``: earlier captures by ``TrialSpec.capture_key``; the methods of a benchmark
    episode see the same scene, so they share one (the memory holds only read-only caches)."""
    key = spec.capture_key(episode)
    shared = captures is not None and key in captures
    if shared:
        memory, summary, meta = captures[key]
    else:
        cap = capture(cameras, instruction, grounder, workspace=limits.workspace[:4], seed=spec.seed, table_z=table_z)
        memory, summary = cap.memory, {**cap.summary(), "part_boxes": list(spec.part_boxes)}
        if getattr(grounder, "last_boxes", None):  # a detector's boxes per camera, with their scores
            summary["grounder_boxes"] = list(grounder.last_boxes)
        meta = {"cameras": cap.cameras, "instruction": instruction, "part": cap.region.part}
        if captures is not None:
            captures[key] = (memory, summary, meta)
    rec["capture"] = {**summary, "shared": shared}  # shared: this method reused an earlier one's
    if memory_dir is not None:
        memory_dir.mkdir(parents=True, exist_ok=True)
        memory.save(memory_dir / f"{episode_stem(rec['object'], spec.method, episode)}.npz", **meta)
    return memory


def step_observer(trace: BeliefTrace, view=None):
    """The recovery loop's step hook: the belief trace, and the live view if one is open."""
    def on_step(step, policy) -> None:
        trace.on_step(step, policy)
        if view is not None:
            view.step(trace.t[-1], step.to_dict(), trace.poses[-1], trace.weights[-1])
    return on_step


def tap_view(view, fsr, wrench, gripper) -> list:
    """Every sample of the devices to the live view; returns what ``untap`` takes back."""
    taps = [(fsr, view.fsr), (wrench, view.wrench), (gripper, view.gripper)]
    for dev, fn in taps:
        dev.add_tap(fn)
    return taps


def untap(taps: list) -> None:
    for dev, fn in taps:
        dev.remove_tap(fn)


def run_episode(spec: TrialSpec, episode: int, memory_dir: Path | None = None, viewer: bool = False,
                captures: dict | None = None, view=None) -> dict:
    """One episode in the twin; returns its log record. ``captures``: see ``capture_memory``;
    ``view``: a ``trials.view.episode.ViewSinks`` the episode is streamed to."""
    stream = None if view is None else view.open(f"{resolve_object(spec).name}:{spec.method}:{episode}")
    try:
        return _run_episode(spec, episode, memory_dir, viewer, captures, stream)
    finally:
        if stream is not None:
            view.close(stream)


def _run_episode(spec: TrialSpec, episode: int, memory_dir: Path | None, viewer: bool, captures: dict | None,
                 stream) -> dict:
    t0 = time.perf_counter()
    obj = resolve_object(spec)
    instruction = spec.instruction or obj.instruction
    cfg, realism, thresholds, calibration = episode_world(spec, episode)
    world = TwinWorld(obj, NOMINAL, cfg, seed=1000 * spec.seed + episode, realism=realism)
    window = attach_viewer(world.sim) if viewer else None
    for dev in world.devices():
        dev.connect()
    world.gripper.activate()
    limits = MotionLimits()
    rec = {"method": spec.method, "object": obj.name, "episode": episode, "seed": spec.seed,
           "instruction": instruction, "realism": realism.to_dict()}
    if calibration is not None:
        rec["calibration"] = calibration
    if spec.grounder == "owlv2":
        grounder = owlv2_grounder(spec.grounder_model)
    elif spec.part_boxes:
        grounder = PartNameGrounder([parse_part_box(b) for b in spec.part_boxes])
    else:
        grounder = twin_grounder(obj, NOMINAL, world.sim.cfg.table_z)
    try:
        memory = capture_memory(spec, episode, world.cameras, grounder, instruction, limits, rec, memory_dir, captures,
                                table_z=world.sim.cfg.table_z)
    except ValueError as e:
        if spec.part_boxes:  # the operator's boxes: the same for every episode, so the run is refused
            raise
        # the twin's capture of this episode (noise, an occlusion): logged, and the next episode captures again
        rec.update(outcome="aborted", lift_success=False, task_success=False, probes=None, executed_grasp=None,
                   steps=[], abort_reason=f"capture: {e}", perturbation=None, mujoco_warnings=world.sim.warnings(),
                   sim_s=round(world.sim.t, 3), wall_s=round(time.perf_counter() - t0, 3))
        if window is not None:
            window.close()
        return rec
    if spec.perturbation == "random":
        d = sample_perturbation(np.random.default_rng([spec.seed, episode, 3]))
    else:
        d = (0.0, 0.0, 0.0)
    body0 = world.evaluator.object_pose()
    placed = tuple(memory.nominal_pose)
    if realism.cameras is not None or realism.shape is not None:
        # The capture placed O a few mm off (registration, scan error); touch finds the object where
        # it is, so the task grasp is scored on the object as remembered, placed where it really was.
        # The same for every method of a benchmark episode (the same scene, seeds and memory): measured once.
        key = ("capture_bias", spec.capture_key(episode))
        if captures is not None and key in captures:
            bias = dict(captures[key])
        else:
            bias = measure_perturbation(world.truthful_cameras(), memory, limits.workspace[:4], 1000 * spec.seed + episode)
            if scored_fold(obj.yaw_symmetry) == 0:  # every turn looks the same: a turn of it is not measurable
                bias["dyaw_rad"] = 0.0
            if captures is not None:
                captures[key] = dict(bias)
        rec["capture_bias"] = bias
        placed = (placed[0] + bias["dx_m"], placed[1] + bias["dy_m"], placed[2] + bias["dyaw_rad"])
    world.perturb(*d, pivot_xy=memory.origin_xy)
    rec["perturbation"] = {"dx_m": d[0], "dy_m": d[1], "dyaw_rad": d[2]}
    # O in the body frame, fixed at capture: the true O pose is the body's pose composed with it.
    o_in_body = compose(inverse(body0), placed)
    if spec.perturbation != "none":  # the lab's measurement, run beside the truth to know its error
        # The same scene for every method of a benchmark episode: measured once, like the capture.
        key = ("measured", spec.capture_key(episode), spec.perturbation)
        if captures is not None and key in captures:
            rec["perturbation_measured"] = dict(captures[key])
        else:
            try:
                measured = measure_perturbation(world.cameras, memory, limits.workspace[:4], 1000 * spec.seed + episode)
            except ValueError as e:
                rec["perturbation_measured"] = {"failed": str(e)}
            else:
                err = registration_error(measured, rec["perturbation"], scored_fold(obj.yaw_symmetry))
                rec["perturbation_measured"] = {**measured, "error": err}
            if captures is not None:
                captures[key] = dict(rec["perturbation_measured"])
    ev = None
    if stream is not None:
        from trials.view.episode import EpisodeView

        ev = EpisodeView(stream, memory, "sim_time", truth=True)
        ev.at(world.sim.t)
        ev.scene(limits.workspace)
    taps = tap_view(ev, world.fsr, world.wrench, world.gripper) if ev is not None else []
    trace = BeliefTrace(lambda: world.sim.t, "sim_time")
    heights = [(world.sim.t, world.evaluator.object_height())]
    world.sim.every(0.05, lambda: heights.append((world.sim.t, world.evaluator.object_height())))
    inner = DeviceExecutor(world.arm, world.gripper, world.fsr, world.wrench, ContactDetector(thresholds), finger=memory.finger,
                           table_z=world.sim.cfg.table_z, limits=limits, contact_position=spec.contact_position,
                           object_height=memory.height)
    ex = _ScoringExecutor(inner, world)
    policy = make_policy(spec.method, planner_config(spec, limits, memory), np.random.default_rng([spec.seed, episode, 5]))
    sim0 = world.sim.t
    try:
        result = run_recovery(policy, ex, memory, on_step=step_observer(trace, ev))
    except DeviceError as e:
        rec.update(outcome="aborted", lift_success=False, task_success=False, probes=None,
                   executed_grasp=None, steps=[], abort_reason=str(e), safety=world.arm.safety_state().value)
    else:
        rise = lift_window_rise(heights, ex.window, world.rest_height)
        true_o = compose(ex.pose_before_grasp, o_in_body)
        tg = memory.task_grasp.in_world(true_o, memory.table_z)
        scores = score_episode(result.final_grasp, tg, lift=lift_success(result.lifted, rise),
                               axis_xy=ex.pose_before_grasp[:2], fold=obj.yaw_symmetry)
        d_res = result.to_dict()
        parts = policy.particles() if policy.recovers and len(result.steps) > 1 else None
        if parts is not None and len(parts[0]):
            rec["final_belief"] = {"poses": np.round(parts[0], 5).tolist(), "weights": np.round(parts[1], 6).tolist()}
        lift, task = scores["lift_success"], scores["task_success"]
        rec.update(outcome="task_success" if task else "lift_only" if lift else "failure", **scores,
                   probes=result.probes, executed_grasp=d_res["executed_grasp"], true_task_grasp=tg.to_dict(),
                   lift_rise_m=rise, true_pose=list(true_o), upright=tilt(world.evaluator.up_z()) <= UPRIGHT_TILT,
                   steps=d_res["steps"])
    untap(taps)
    if memory_dir is not None:
        trace.save(trace_path(memory_dir.parent, obj.name, spec.method, episode))
    if ev is not None:
        ev.at(world.sim.t)
        ev.outcome(rec)
    rec["mujoco_warnings"] = world.sim.warnings()
    rec["sim_s"] = round(world.sim.t - sim0, 3)
    rec["wall_s"] = round(time.perf_counter() - t0, 3)
    if window is not None:
        window.close()
    return rec


class TrialInterrupted(Exception):
    """Ctrl-C or SIGTERM during a trial: the arm was stopped, the running episode logged as
    aborted with reason "interrupted" (``--resume`` runs it again) and the devices closed."""

    def __init__(self, out: Path, episode: int):
        self.out, self.episode = out, episode
        super().__init__(f"interrupted during episode {episode}: the arm was stopped and the episode logged as "
                         f"aborted; to go on, run the same command again with --resume (episode {episode} runs again)")


def interrupted_record(spec: TrialSpec, episode: int, name: str, safety: str | None = None) -> dict:
    """What is logged for an episode cut short by the operator: no outcome to score, kept in the
    log (nothing is lost) but not counted, and run again by --resume."""
    return {"method": spec.method, "object": name, "episode": episode, "seed": spec.seed, "outcome": "aborted",
            "lift_success": False, "task_success": False, "probes": None, "executed_grasp": None, "steps": [],
            "abort_reason": INTERRUPTED, "safety": safety, "perturbation": None}


class Progress:
    """One tqdm bar on stderr (a terminal only): episodes done, rate, time left, and the running
    lift and task rates of the episodes run now. ``clear()`` before printing a line above it."""

    def __init__(self, total: int, already: int = 0, stream=sys.stderr, desc: str = "episodes"):
        from tqdm import tqdm

        self.lift = self.task = self.n = 0
        live = bool(getattr(stream, "isatty", lambda: False)())
        self.bar = tqdm(total=total, initial=already, desc=desc, unit="ep", file=stream, disable=not live,
                        dynamic_ncols=True, smoothing=0.1)

    def update(self, rec: dict) -> None:
        self.n += 1
        self.lift += bool(rec["lift_success"])
        self.task += bool(rec["task_success"])
        self.bar.set_postfix_str(f"lift {100 * self.lift / self.n:.0f}% task {100 * self.task / self.n:.0f}%",
                                 refresh=False)
        self.bar.update(1)

    def clear(self) -> None:
        self.bar.clear()

    def close(self) -> None:
        self.bar.close()


@functools.lru_cache(maxsize=2)
def owlv2_grounder(model: str | None):
    """One detector per process and model: loading the weights takes seconds."""
    from trials.grounders.owlv2 import OwlV2Grounder

    return OwlV2Grounder(model)


def validate(spec: TrialSpec, *, any_label: bool = False) -> None:
    """``any_label``: the real robot, which needs no model of the object (any --object label)."""
    if spec.method not in POLICIES:
        raise ValueError(f"--method: unknown method {spec.method!r}; choose one of {', '.join(POLICIES)}")
    if spec.grounder not in ("parts", "owlv2"):
        raise ValueError(f"--grounder: {spec.grounder!r} is not parts or owlv2")
    if spec.grounder == "owlv2":
        if spec.part_boxes:
            raise ValueError("--grounder owlv2: drawn --part-box boxes would not be used; give one or the other")
        owlv2_grounder(spec.grounder_model)  # the extra and the weights, before anything is written
    if any_label and spec.mesh is None:
        if not spec.object or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9 _.-]*", spec.object):
            raise ValueError(f"--object: {spec.object!r} is not a label (letters, digits, space, _ . -)")
        if spec.object not in OBJECT_NAMES:
            if spec.grounder != "owlv2":  # the detector takes any part phrase
                names = [parse_part_box(b).name for b in spec.part_boxes]
                match_part(lab_object(spec).instruction, names or ["body"])
            return
    if spec.mesh is None and spec.object not in OBJECT_NAMES:
        raise ValueError(f"--object: unknown object {spec.object!r}; choose one of {', '.join(OBJECT_NAMES)} "
                         "(any label on --backend real), or give --object-mesh")
    if spec.perturbation not in ("random", "none", "free"):
        raise ValueError(f"--perturbation: {spec.perturbation!r} is not random, none or free")
    if spec.episodes < 1:
        raise ValueError("--episodes: must be at least 1")
    obj = resolve_object(spec)
    profile(spec.realism, spec.realism_file, tuple(spec.realism_factors))  # a bad profile fails here, by name
    if spec.calibration is not None:
        calibrated(spec.calibration)
    if spec.grounder == "owlv2":
        return
    names = [parse_part_box(b).name for b in spec.part_boxes] if spec.part_boxes else obj.part_names
    match_part(spec.instruction or obj.instruction, names)


@dataclass
class RunResult:
    records: list[dict] = field(default_factory=list)
    ran: int = 0


def run_trial(spec: TrialSpec, out: Path, *, resume: bool = False, progress: bool = True,
              echo=print, viewer: bool = False, view=None) -> RunResult:
    """Run (or resume) a trial of ``spec.episodes`` episodes, appending each to the log."""
    validate(spec)
    if spec.perturbation == "free":
        raise ValueError("--perturbation: free needs an operator (--backend real or emulated)")
    log = EpisodeLog(out, {"kind": "trial", **spec.run_key()}, resume)
    mem_dir = out / "memory"
    name = resolve_object(spec).name
    todo = [k for k in range(spec.episodes) if (name, spec.method, k) not in log.done()]
    if resume:
        echo(log.resume_line([(name, spec.method, k) for k in todo]))
    if viewer and not display_available():
        print(NO_DISPLAY, file=sys.stderr)
    bar = Progress(spec.episodes, spec.episodes - len(todo)) if progress else None
    res = RunResult(log.records)
    for k in todo:
        try:
            rec = run_episode(spec, k, mem_dir, viewer=viewer and display_available(), view=view)
        except KeyboardInterrupt:  # the twin stops with this process: nothing moves on its own
            log.append(interrupted_record(spec, k, name))
            if bar:
                bar.close()
            raise TrialInterrupted(out, k) from None
        log.append(rec)
        res.ran += 1
        if bar:
            bar.clear()
        echo(episode_line(rec))
        if bar:
            bar.update(rec)
    if bar:
        bar.close()
    return res


def episode_line(rec: dict) -> str:
    p = rec["perturbation"] or {"dx_m": 0.0, "dy_m": 0.0, "dyaw_rad": 0.0}
    probes = "-" if rec["probes"] is None else rec["probes"]
    err, sym = rec.get("grasp_error"), rec.get("grasp_error_modulo_turn")
    err_s = f" grasp error {err['pos_m'] * 1000:5.1f} mm {math.degrees(err['yaw_rad']):4.1f} deg" if err else ""
    if sym:
        err_s += f" ({'task' if rec.get('task_success_symmetric') else 'no'} modulo its symmetry)"
    return (f"  {rec['object']} {rec['method']} ep {rec['episode']:3d}: dx {p['dx_m'] * 1000:+6.1f} mm "
            f"dy {p['dy_m'] * 1000:+6.1f} mm dyaw {math.degrees(p['dyaw_rad']):+6.1f} deg | probes {probes:>2} | "
            f"{rec['outcome']}{err_s}" + (f" ({rec['abort_reason']})" if rec["outcome"] == "aborted" else ""))
