"""The lab's side of an episode (the robot, or the emulated lab): one set of devices for the
whole trial, an operator who places and moves the object and judges the lift, the cameras'
registration as the truth where it is good enough, and every raw sensor sample recorded."""

from __future__ import annotations

import math
import time
from pathlib import Path

from drivers.interfaces import DeviceError

from trials.episodes.measure import measure_perturbation
from trials.episodes.spec import DRAWN
from trials.results.evaluate import REGISTRATION_MAX_RESIDUAL, score_episode
from trials.results.recording import SensorRecorder


def true_pose(memory, d):
    """O after the perturbation ``d``: rotated by dyaw about O's nominal origin, then shifted."""
    return (memory.origin_xy[0] + d[0], memory.origin_xy[1] + d[1], d[2])


def stop_arm(devices) -> str:
    """Stop the arm whatever state it is in; returns its safety state for the record."""
    try:
        if devices.arm.connected:
            devices.arm.stop(devices.limits.stop_decel)
        return devices.arm.safety_state().value if devices.arm.connected else "not connected"
    except DeviceError as e:
        return f"unknown ({e})"


class LabEpisodeWorld:
    """``devices``: a ``trials.lab.devices.LabDevices``, connected; ``operator``: the person at the
    robot (``ConsoleOperator``) or the virtual lab answering for one; ``recordings_dir``: each
    episode's raw samples go to Parquet files there."""

    timeline = "wall_time"
    truth_in_view = False
    sample_clock = staticmethod(time.monotonic)  # the drivers stamp their samples on it

    def __init__(self, spec, obj, devices, operator, grounder, *, backend: str = "real",
                 recordings_dir: Path | None = None):
        self.spec, self.object, self.devices, self.operator, self.grounder = spec, obj, devices, operator, grounder
        self.backend, self.recordings_dir = backend, recordings_dir
        d = devices
        self.arm, self.gripper, self.fsr, self.wrench, self.cameras = d.arm, d.gripper, d.fsr, d.wrench, d.cameras
        self.detector, self.limits, self.table_z = d.detector, d.limits, d.table_z
        offset = time.time() - time.monotonic()
        self.view_time = lambda t: t + offset  # the devices' sample times are monotonic
        self._recorder = self._stem = None
        self._d = self._measured = None

    now = staticmethod(time.time)

    def begin(self, rec) -> None:
        self.operator.place_object(self.object.name)

    def capture_failed(self, error) -> bool:
        return False  # the operator's scene: the same next time, so the run stops and says why

    def perturb(self, d, memory, rec) -> None:
        mode = self.spec.perturbation
        if mode in DRAWN:
            self.operator.perturb(d, memory.origin_xy)
        elif mode == "free":
            self.operator.free_perturbation()
        self._d, self._measured = d, None
        rec.perturbation = {"dx_m": d[0], "dy_m": d[1], "dyaw_rad": d[2], "mode": mode}

    def measure(self, memory, rec) -> None:
        """The cameras' measurement, before anything moves."""
        try:
            self._measured = measure_perturbation(self.cameras, memory, self.limits.workspace[:4],
                                                  self.spec.episode_seed(rec.episode), about_yaw=self._d[2])
        except (ValueError, DeviceError) as e:
            self._measured = {"failed": str(e)}
        rec.perturbation_measured = self._measured

    def executor(self, inner):
        return inner

    def start(self, stem: str) -> None:
        if self.recordings_dir is not None:
            self._stem = stem
            self._recorder = SensorRecorder(self.devices, self.recordings_dir / stem)
            self._recorder.start()

    def judge(self, result, ex, memory, rec) -> dict:
        """Against the cameras where their registration is good, else against the operator's
        placement (a free perturbation: what the operator measured afterwards)."""
        m, d = self._measured, self._d
        by_camera = m is not None and m.get("residual_m", math.inf) <= REGISTRATION_MAX_RESIDUAL
        if self.spec.perturbation == "free" and not by_camera:
            d = self.operator.measure_perturbation()
            rec.perturbation = {**rec.perturbation, "dx_m": d[0], "dy_m": d[1], "dyaw_rad": d[2]}
        truth = (m["dx_m"], m["dy_m"], m["dyaw_rad"]) if by_camera else d
        lift = bool(result.lifted) and self.operator.judge_lift()
        o = memory.origin_xy
        extra = {"judged_against": "cameras" if by_camera else "operator"}
        if result.lifted:  # the operator was asked: a virtual lab says how far it saw the object rise
            extra["lift_rise_m"] = getattr(self.operator, "last_rise_m", None)
        if by_camera and self.spec.perturbation in DRAWN:  # the operator's placement, scored beside
            stated = memory.task_grasp.in_world(true_pose(memory, d), memory.table_z)
            extra["task_success_stated"] = score_episode(result.final_grasp, stated, lift=lift, axis_xy=o,
                                                         fold=1)["task_success"]
        pose = true_pose(memory, truth)
        return {"task_grasp": memory.task_grasp.in_world(pose, memory.table_z), "true_pose": pose, "lift": lift,
                "axis_xy": (o[0] + truth[0], o[1] + truth[1]), "fold": getattr(self.object, "yaw_symmetry", 1),
                "extra": extra}

    def stop_arm(self) -> str:
        return stop_arm(self.devices)

    def stop(self, rec) -> None:
        """The episode's recordings written, also after an abort; a recorder a lost device
        cannot stop is noted in the record instead (the episode's own reason says why)."""
        recorder, self._recorder = self._recorder, None
        if recorder is None:
            return
        where = str(Path(self.recordings_dir.name) / self._stem)
        try:
            recorder.stop()
            rec.recording = {"dir": where, **recorder.write()}
        except (DeviceError, OSError, ValueError) as e:
            rec.recording = {"dir": where, "failed": str(e)}

    def finish(self, rec) -> None:
        pass
