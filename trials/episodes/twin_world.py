"""The twin's side of an episode: a fresh MuJoCo world per episode with the object at its
nominal pose, the hidden perturbation applied to it, and the evaluator's truth (the object's
pose before the grasp, its rise while lifted and held) read from the simulation."""

from __future__ import annotations

from dagrd.se2 import compose, inverse
from drivers.contact import ContactDetector
from sim_twin.viewer import attach_viewer
from sim_twin.world import TwinWorld

from trials.episodes.capture import twin_grounder
from trials.episodes.measure import measure_perturbation
from trials.episodes.runner import run_episode
from trials.episodes.spec import NOMINAL, TrialSpec, spec_grounder, twin_object
from trials.episodes.twin_setup import episode_world
from trials.limits import MotionLimits
from trials.results.evaluate import UPRIGHT_TILT, lift_success, lift_window_rise, registration_error, scored_fold, tilt


class ScoringExecutor:
    """Passes probes and grasps through, noting for the evaluator only (the policy never sees
    it) the object's true pose before each grasp and the sim times of its lift-and-hold window."""

    def __init__(self, inner, world: TwinWorld):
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


class TwinEpisodeWorld:
    """One episode's twin. ``captures``: what the methods of a benchmark episode share (the
    capture, its bias under realism, the cameras' measurement), measured once."""

    backend = "sim"
    timeline = "sim_time"
    truth_in_view = True
    view_time = None

    def __init__(self, spec: TrialSpec, episode: int, *, viewer: bool = False, captures: dict | None = None):
        self.spec, self.episode, self.captures = spec, episode, captures
        self.object = twin_object(spec)
        cfg, self.realism, thresholds, self.calibration = episode_world(spec, episode)
        self.twin = TwinWorld(self.object, NOMINAL, cfg, seed=spec.episode_seed(episode), realism=self.realism)
        self.window = attach_viewer(self.twin.sim) if viewer else None
        for dev in self.twin.devices():
            dev.connect()
        self.twin.gripper.activate()
        w = self.twin
        self.arm, self.gripper, self.fsr, self.wrench, self.cameras = w.arm, w.gripper, w.fsr, w.wrench, w.cameras
        self.detector = ContactDetector(thresholds)
        self.limits, self.table_z = MotionLimits(), w.sim.cfg.table_z
        self.grounder = spec_grounder(spec) or twin_grounder(self.object, NOMINAL, self.table_z)
        self._sim0 = 0.0
        self._o_in_body = self._heights = None

    def now(self) -> float:
        return self.twin.sim.t

    def _shared(self, key, measure):
        if self.captures is not None and key in self.captures:
            return dict(self.captures[key])
        value = measure()
        if self.captures is not None:
            self.captures[key] = dict(value)
        return value

    def begin(self, rec) -> None:
        rec.realism = self.realism.to_dict()
        rec.calibration = self.calibration

    def capture_failed(self, error) -> bool:
        """The twin's capture of this episode (noise, an occlusion): logged, the next episode captures again."""
        return True

    def perturb(self, d, memory, rec) -> None:
        """The hidden perturbation, after noting where the capture placed O (off by a few mm under
        realism: registration, scan error); touch finds the object where it is, so the task grasp
        is scored on the object as remembered, placed where it really was."""
        spec, key = self.spec, self.spec.capture_key(self.episode)
        body0 = self.twin.evaluator.object_pose()
        placed = tuple(memory.nominal_pose)
        if self.realism.cameras is not None or self.realism.shape is not None:
            def bias():
                b = measure_perturbation(self.twin.truthful_cameras(), memory, self.limits.workspace[:4],
                                         spec.episode_seed(self.episode))
                if scored_fold(self.object.yaw_symmetry) == 0:  # every turn looks the same: not measurable
                    b["dyaw_rad"] = 0.0
                return b
            rec.capture_bias = self._shared(("capture_bias", key), bias)
            b = rec.capture_bias
            placed = (placed[0] + b["dx_m"], placed[1] + b["dy_m"], placed[2] + b["dyaw_rad"])
        self.twin.perturb(*d, pivot_xy=memory.origin_xy)
        rec.perturbation = {"dx_m": d[0], "dy_m": d[1], "dyaw_rad": d[2], "mode": spec.perturbation}
        self._o_in_body = compose(inverse(body0), placed)  # O in the body frame, fixed at capture

    def measure(self, memory, rec) -> None:
        """The lab's measurement, run beside the truth to know its error."""
        def measured():
            try:
                m = measure_perturbation(self.cameras, memory, self.limits.workspace[:4], self.spec.episode_seed(self.episode),
                                         about_yaw=rec.perturbation["dyaw_rad"])
            except ValueError as e:
                return {"failed": str(e)}
            p = rec.perturbation
            return {**m, "error": registration_error(m, p, scored_fold(self.object.yaw_symmetry))}
        rec.perturbation_measured = self._shared(("measured", self.spec.capture_key(self.episode), self.spec.perturbation),
                                                 measured)

    def executor(self, inner) -> ScoringExecutor:
        return ScoringExecutor(inner, self.twin)

    def start(self, stem: str) -> None:
        sim, ev = self.twin.sim, self.twin.evaluator
        self._heights = [(sim.t, ev.object_height())]
        sim.every(0.05, lambda: self._heights.append((sim.t, ev.object_height())))
        self._sim0 = sim.t

    def judge(self, result, ex: ScoringExecutor, memory, rec) -> dict:
        rise = lift_window_rise(self._heights, ex.window, self.twin.rest_height)
        true_o = compose(ex.pose_before_grasp, self._o_in_body)
        return {"task_grasp": memory.task_grasp.in_world(true_o, memory.table_z), "true_pose": true_o,
                "lift": lift_success(result.lifted, rise), "axis_xy": ex.pose_before_grasp[:2],
                "fold": self.object.yaw_symmetry,
                "extra": {"lift_rise_m": rise, "upright": tilt(self.twin.evaluator.up_z()) <= UPRIGHT_TILT}}

    def stop_arm(self) -> str:
        return self.arm.safety_state().value

    def stop(self, rec) -> None:
        pass

    def finish(self, rec) -> None:
        rec.mujoco_warnings = self.twin.sim.warnings()
        rec.sim_s = round(self.twin.sim.t - self._sim0, 3)
        if self.window is not None:
            self.window.close()


def run_twin_episode(spec: TrialSpec, episode: int, memory_dir=None, *, viewer: bool = False,
                     captures: dict | None = None, view=None) -> dict:
    """One episode of ``spec`` in a fresh twin through the one runner; returns its record."""
    world = TwinEpisodeWorld(spec, episode, viewer=viewer, captures=captures)
    return run_episode(spec, episode, world, memory_dir=memory_dir, captures=captures, view=view)
