"""The trial protocol on the lab's devices (``--backend real``, and ``--backend emulated`` where
the same devices are emulated at the byte level with the twin as the plant).

The devices come from the lab config and its calibration files; an operator places the object,
applies the shown perturbation (or measures a free one afterwards) and confirms lift success.
The probes and grasps are the twin's code (``DeviceExecutor``); only the world around them differs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibration.files import file_name, load
from dagrd.grounding import PartNameGrounder
from dagrd.policies import make_policy
from dagrd.recovery import run_recovery
from drivers.contact import ContactDetector, ContactThresholds
from drivers.emulated.ur5_plant import HOME_Q, UR5Plant, inverse
from drivers.emulated.ur_controller import URController
from drivers.emulated.ur_servers import EmulatedController, unused_loopback
from drivers.fsr import ArduinoFSR
from drivers.ft300 import FT300, FT300Socket
from drivers.interfaces import DeviceError, Gripper, GripperState, NothingToOpen
from drivers.realsense import RealSenseCamera
from drivers.robotiq import GripperCalibration, RobotiqGripper, RobotiqSocketGripper
from drivers.ur5 import UR5Limits
from drivers.ur5_isolated import IsolatedUR5
from sim_twin.world import sample_perturbation

from trials.episodes.executor import DeviceExecutor, MotionLimits
from trials.results.recording import SensorRecorder
from trials.results.trace import BeliefTrace, episode_stem, trace_path
from trials.lab.config import LabConfig
from trials.results.evaluate import REGISTRATION_MAX_RESIDUAL, score_episode
from trials.results.log import EpisodeLog
from trials.episodes.protocol import Progress, TrialInterrupted, TrialSpec, capture_memory, episode_line, step_observer, tap_view, untap, \
    interrupted_record, lab_object, measure_perturbation, owlv2_grounder, parse_part_box, planner_config, validate


def motion_limits(lab: LabConfig) -> MotionLimits:
    """The executor's limits (its z bounds are above the table)."""
    lim, z = lab["limits"], lab["limits"]["table_z_m"]
    x0, x1, y0, y1, z0, z1 = lim["workspace_m"]
    return MotionLimits(workspace=(x0, x1, y0, y1, z0 - z, z1 - z), max_speed=lim["max_speed"],
                        max_accel=lim["max_accel"], transit_speed=lim["transit_speed"], probe_speed=lim["probe_speed"],
                        descend_speed=lim["descend_speed"], accel=min(0.5, lim["max_accel"]),
                        clear_height=lim["clear_height"], grasp_force=lim["grasp_force"], grasp_speed=lim["grasp_speed"])


def load_calibrations(lab: LabConfig, kinds=("fsr", "ft", "gripper", "camera")) -> dict:
    """Each device's calibration file, checked against the unit the lab config names."""
    section = {"fsr": "fsr", "ft": "ft300", "gripper": "gripper", "camera": "camera"}
    out = {}
    for kind in kinds:
        unit = lab[section[kind]]["unit"]
        out[kind] = load(lab.calibration_dir / file_name(kind, unit), kind, unit)
    return out


def contact_thresholds(cal: dict) -> ContactThresholds:
    f, t = cal["fsr"].values, cal["ft"].values
    return ContactThresholds(float(f["trigger_counts"]), float(f["release_counts"]), float(t["fz_trigger_n"]),
                             float(t["fz_release_n"]))


class DryRunGripper(NothingToOpen, Gripper):
    """--dry-run: prints each gripper command; the fingers are where they were told to go."""

    name = "gripper (dry run)"

    def __init__(self, echo, max_width_m: float):
        self.echo, self.max_width_m = echo, max_width_m
        self.width = max_width_m

    def activate(self) -> None:
        self.echo("[dry-run] gripper: activate")

    def move(self, width_m: float, speed: float = 0.1, force: float = 50.0) -> GripperState:
        if not 0 <= width_m <= self.max_width_m:
            raise DeviceError(f"{self.name}: width {width_m} m outside [0, {self.max_width_m}]")
        self.echo(f"[dry-run] gripper: to {width_m * 1000:.1f} mm at {speed:.3f} m/s, {force:.0f} N")
        self.width = width_m
        return self.state()

    def state(self) -> GripperState:
        return GripperState(self.width, False, None)


class _EchoingPlant(UR5Plant):
    """--dry-run's arm: ur_rtde's calls land on a controller emulator on this machine, which
    prints each motion and completes it at once, starting from the lab's home pose."""

    def __init__(self, pose, echo):
        super().__init__()
        self.echo = echo
        self._jump(pose)

    def _jump(self, pose) -> None:
        q = inverse(pose, self.q(), self.tcp_offset, iters=200)
        if q is None:
            q = inverse(pose, HOME_Q, self.tcp_offset, iters=200)
        if q is None:
            raise DeviceError(f"[dry-run] arm: no joint solution for the pose {list(pose)}")
        self._q = q

    def move_linear(self, pose, speed: float, accel: float) -> None:
        self.echo("[dry-run] moveL [" + ", ".join(f"{v:.4f}" for v in pose) + f"] {speed:.3f} m/s {accel:.2f} m/s^2")
        self._jump(pose)


@dataclass
class LabDevices:
    arm: object
    gripper: object
    fsr: object
    wrench: object
    cameras: list
    detector: ContactDetector
    limits: MotionLimits
    table_z: float
    calibrations: dict = field(default_factory=dict)
    _owned: list = field(default_factory=list)  # things to close after the devices

    def connect(self) -> None:
        for dev in (self.arm, self.gripper, self.fsr, self.wrench, *self.cameras):
            dev.connect()
        self.gripper.activate()
        if hasattr(self.wrench, "start"):
            self.wrench.start()

    def close(self) -> None:
        for dev in (*self.cameras, self.wrench, self.fsr, self.gripper, self.arm):
            try:
                dev.close()
            except DeviceError:
                pass  # closing the rest matters more
        for thing in self._owned:
            thing.close()


def build_devices(lab: LabConfig, *, dry_run: bool = False, echo=print, cameras=None) -> LabDevices:
    """The arm, gripper, sensors and camera the lab config names, with their calibrations.
    ``cameras`` lets the emulated backend substitute its own. The arm's ur_rtde runs in a child
    process (``IsolatedUR5``): a crash or a GIL-holding call there cannot take the trial down."""
    owned = []
    if cameras is None and "virtual_lab" in lab.sections:  # its cameras are rendered there, as recordings
        from trials.lab.virtual_client import VirtualLabClient

        client = VirtualLabClient(lab["virtual_lab"]["control"])
        owned.append(client)
        cameras = client.cameras()
    kinds = ("fsr", "ft", "gripper") + (() if cameras is not None else ("camera",))
    cal = load_calibrations(lab, kinds)
    r, lim = lab["robot"], lab["limits"]
    if dry_run:
        ctl = EmulatedController(unused_loopback(), URController(_EchoingPlant(r["home_tcp_pose"], echo)))
        owned.append(ctl)
        host = ctl.address
    else:
        host = r["host"]
    arm = IsolatedUR5(host, limits=UR5Limits(tuple(lim["workspace_m"]), lim["max_speed"], lim["max_accel"]),
                      frequency=r["frequency_hz"], connect_retries=r["connect_retries"], watchdog_hz=r["watchdog_hz"])
    g, gc = lab["gripper"], cal["gripper"].values
    gcal = GripperCalibration(gc["open_counts"], gc["closed_counts"], float(gc["max_width_m"]))
    if dry_run:
        gripper = DryRunGripper(echo, gcal.max_width_m)
    elif g["connection"] == "modbus":
        gripper = RobotiqGripper(g["port"], slave_id=g["slave_id"], baudrate=g["baudrate"], calibration=gcal)
    else:
        gripper = RobotiqSocketGripper(g.get("host", r["host"]), calibration=gcal)
    f, fs = lab["ft300"], lab["fsr"]
    wrench = FT300(f["port"], stall_s=f["stall_s"]) if f["connection"] == "serial" else \
        FT300Socket(f.get("host", r["host"]), stall_s=f["stall_s"])
    fsr = ArduinoFSR(fs["port"], baudrate=fs["baudrate"], channels=fs["channels"], stall_s=fs["stall_s"])
    if cameras is None:
        c, cc = lab["camera"], cal["camera"].values
        cameras = [RealSenseCamera(c["serial"] or None, width=c["width"], height=c["height"], fps=c["fps"],
                                   T_world_camera=np.asarray(cc["T_world_camera"], float))]
    return LabDevices(arm, gripper, fsr, wrench, cameras, ContactDetector(contact_thresholds(cal)), motion_limits(lab),
                      float(lim["table_z_m"]), cal, owned)


class ConsoleOperator:
    """The person at the robot, asked on the terminal."""

    def __init__(self, ask=input, echo=print, assume_yes: bool = False):
        self._input, self.echo, self.assume_yes = ask, echo, assume_yes
        self.declined = "not started"  # the line run_lab_trial prints when the plan is not confirmed

    def ask(self, question: str) -> str:
        """A closed standard input mid-trial (a pipe that ran out, a terminal gone) is the operator
        leaving: the trial stops as on Ctrl-C, the arm stopped and the episode logged."""
        try:
            return self._input(question)
        except EOFError:
            raise KeyboardInterrupt from None

    def confirm(self, text: str) -> bool:
        self.echo(text)
        if self.assume_yes:
            return True
        try:
            answer = self._input("Start the trial with this plan? [y/N] ")
        except EOFError:  # nobody to answer: no
            self.declined = "not started: standard input is closed, so nobody confirmed the plan (--yes starts without asking)"
            return False
        return answer.strip().lower() in ("y", "yes")

    def place_object(self, name: str) -> None:
        self.ask(f"Place the {name} at its marked nominal pose, step back, press Enter ")

    def perturb(self, d, pivot_xy) -> None:
        self.ask(f"Vision is off. Move the object: rotate {math.degrees(d[2]):+.1f} deg about "
                 f"({pivot_xy[0]:.3f}, {pivot_xy[1]:.3f}) m, then shift dx {d[0] * 1000:+.1f} mm, "
                 f"dy {d[1] * 1000:+.1f} mm; press Enter ")

    def free_perturbation(self) -> None:
        self.ask("Vision is off. Move the object by hand (keep it in the workspace), press Enter ")

    def measure_perturbation(self) -> tuple[float, float, float]:
        while True:
            text = self.ask("Measured displacement of the object before the grasp: dx_mm dy_mm dyaw_deg ")
            try:
                dx, dy, dyaw = (float(v) for v in text.split())
                return dx / 1000, dy / 1000, math.radians(dyaw)
            except ValueError:
                self.echo("  three numbers, e.g. 12 -8 15")

    def judge_lift(self) -> bool:
        while True:
            a = self.ask("Did the gripper lift the object 5 cm and hold it? [y/n] ").strip().lower()
            if a in ("y", "yes", "n", "no"):
                return a.startswith("y")


def plan_text(spec: TrialSpec, lab: LabConfig, devices: LabDevices, dry_run: bool) -> str:
    lim = lab["limits"]
    return "\n".join([
        f"Trial: {spec.method} on {spec.object or spec.mesh}, {spec.episodes} episodes, seed {spec.seed}, "
        f"perturbation {spec.perturbation}" + (" (DRY RUN: nothing moves)" if dry_run else ""),
        f"  arm      {devices.arm.name}; workspace {lim['workspace_m']} m; max {lim['max_speed']} m/s, "
        f"{lim['max_accel']} m/s^2; probes at {lim['probe_speed']} m/s",
        f"  gripper  {devices.gripper.name}; fsr {devices.fsr.name}; wrist {devices.wrench.name}",
        f"  contact  FSR trigger {devices.detector.thresholds.fsr_trigger_counts:.0f} counts, "
        f"Fz trigger {devices.detector.thresholds.fz_trigger_n:.2f} N (calibration dir {lab.calibration_dir})",
    ])


def _true_pose(memory, d):
    """O after the perturbation: rotated by dyaw about O's nominal origin, then shifted."""
    return (memory.origin_xy[0] + d[0], memory.origin_xy[1] + d[1], d[2])


def run_lab_episode(spec: TrialSpec, episode: int, devices: LabDevices, operator, grounder, *,
                    memory_dir: Path | None = None, recordings_dir: Path | None = None, view=None) -> dict:
    """One episode on the lab's devices. ``recordings_dir``: every raw sample of the episode goes
    to Parquet files there; ``view``: a ``trials.view.episode.ViewSinks`` it is streamed to."""
    stream = None if view is None else view.open(f"{lab_object(spec).name}:{spec.method}:{episode}")
    try:
        return _run_lab_episode(spec, episode, devices, operator, grounder, memory_dir, recordings_dir, stream)
    finally:
        if stream is not None:
            view.close(stream)


def _run_lab_episode(spec, episode, devices, operator, grounder, memory_dir, recordings_dir, stream) -> dict:
    t0 = time.perf_counter()
    obj = lab_object(spec)
    instruction = spec.instruction or obj.instruction
    rec = {"method": spec.method, "object": obj.name, "episode": episode, "seed": spec.seed,
           "instruction": instruction}
    operator.place_object(obj.name)
    lim = devices.limits
    memory = capture_memory(spec, episode, devices.cameras, grounder, instruction, lim, rec, memory_dir,
                            table_z=devices.table_z)
    d = (0.0, 0.0, 0.0)
    if spec.perturbation == "random":
        d = sample_perturbation(np.random.default_rng([spec.seed, episode, 3]))
        operator.perturb(d, memory.origin_xy)
    elif spec.perturbation == "free":
        operator.free_perturbation()
    measured = None
    if spec.perturbation != "none":  # the cameras' measurement, before anything moves; the planner never sees it
        try:
            measured = measure_perturbation(devices.cameras, memory, lim.workspace[:4], 1000 * spec.seed + episode)
        except (ValueError, DeviceError) as e:
            measured = {"failed": str(e)}
        rec["perturbation_measured"] = measured
    ex = DeviceExecutor(devices.arm, devices.gripper, devices.fsr, devices.wrench, devices.detector,
                        finger=memory.finger, table_z=devices.table_z, limits=lim, object_height=memory.height)
    policy = make_policy(spec.method, planner_config(spec, lim, memory), np.random.default_rng([spec.seed, episode, 5]))
    stem = episode_stem(rec["object"], spec.method, episode)
    recorder = SensorRecorder(devices, recordings_dir / stem) if recordings_dir is not None else None
    ev = None
    if stream is not None:
        from trials.view.episode import EpisodeView

        offset = time.time() - time.monotonic()
        ev = EpisodeView(stream, memory, "wall_time", to_time=lambda t: t + offset)
        ev.at(time.time())
        ev.scene(lim.workspace)
    taps = tap_view(ev, devices.fsr, devices.wrench, devices.gripper) if ev is not None else []
    trace = BeliefTrace(time.time, "wall_time")
    if recorder is not None:
        recorder.start()
    try:
        result = run_recovery(policy, ex, memory, on_step=step_observer(trace, ev))
    except DeviceError as e:  # the message names the device (stream, gripper, arm)
        rec.update(outcome="aborted", lift_success=False, task_success=False, probes=None, executed_grasp=None,
                   steps=[], abort_reason=str(e), safety=_stop_arm(devices))
    else:
        by_camera = measured is not None and measured.get("residual_m", math.inf) <= REGISTRATION_MAX_RESIDUAL
        if spec.perturbation == "free" and not by_camera:
            d = operator.measure_perturbation()
        truth = (measured["dx_m"], measured["dy_m"], measured["dyaw_rad"]) if by_camera else d
        lift = bool(result.lifted) and operator.judge_lift()
        o = memory.origin_xy
        tg = memory.task_grasp.in_world(_true_pose(memory, truth), memory.table_z)
        scores = score_episode(result.final_grasp, tg, lift=lift, axis_xy=(o[0] + truth[0], o[1] + truth[1]),
                               fold=getattr(obj, "yaw_symmetry", 1))
        if by_camera and spec.perturbation == "random":  # the operator's placement, scored beside
            stated = memory.task_grasp.in_world(_true_pose(memory, d), memory.table_z)
            scores["task_success_stated"] = score_episode(result.final_grasp, stated, lift=lift, axis_xy=o,
                                                          fold=1)["task_success"]
        r = result.to_dict()
        lift, task = scores["lift_success"], scores["task_success"]
        rec.update(outcome="task_success" if task else "lift_only" if lift else "failure", **scores,
                   judged_against="cameras" if by_camera else "operator", probes=result.probes,
                   executed_grasp=r["executed_grasp"], true_pose=list(_true_pose(memory, truth)), steps=r["steps"],
                   true_task_grasp=tg.to_dict())
    finally:  # also when interrupted: what was recorded is kept
        untap(taps)
        if recorder is not None:
            recorder.stop()
            rec["recording"] = {"dir": str(Path(recordings_dir.name) / stem), **recorder.write()}
        if memory_dir is not None:
            trace.save(trace_path(memory_dir.parent, rec["object"], spec.method, episode))
    if ev is not None:
        ev.at(time.time())
        ev.outcome(rec)
    rec["perturbation"] = {"dx_m": d[0], "dy_m": d[1], "dyaw_rad": d[2], "mode": spec.perturbation}
    rec["wall_s"] = round(time.perf_counter() - t0, 3)
    rec["sim_s"] = None
    return rec


def run_lab_trial(spec: TrialSpec, lab: LabConfig, out: Path, operator, *, backend: str = "real",
                  resume: bool = False, dry_run: bool = False, echo=print, progress: bool = True,
                  devices: LabDevices | None = None, grounder=None, view=None) -> list[dict]:
    """Run (or resume) a trial on the lab's devices; the lab config and calibrations are saved
    beside the log. Returns the log's records, or [] if the operator declined the plan."""
    validate(spec, any_label=backend == "real")
    if grounder is None:
        if spec.grounder == "owlv2":
            grounder = owlv2_grounder(spec.grounder_model)
        elif not spec.part_boxes:
            raise ValueError("--part-box: the real backend needs the part drawn on the camera image "
                             "(NAME:CAMERA:u0,v0,u1,v1), or --grounder owlv2")
        else:
            grounder = PartNameGrounder([parse_part_box(b) for b in spec.part_boxes])
    devices = devices or build_devices(lab, dry_run=dry_run, echo=echo)  # config errors before any file is written
    def save_lab_files(d: Path) -> None:
        (d / "lab.toml").write_text(lab.path.read_text())
        for c in devices.calibrations.values():
            c.save(d / "calibration" / file_name(c.kind, c.unit))

    try:
        log = EpisodeLog(out, {"kind": "trial", "backend": backend, "dry_run": dry_run, **spec.run_key()}, resume,
                         on_create=save_lab_files)
    except BaseException:
        devices.close()
        raise
    name = lab_object(spec).name
    todo = [k for k in range(spec.episodes) if (name, spec.method, k) not in log.done()]
    if resume:
        echo(log.resume_line([(name, spec.method, k) for k in todo]))
    if not todo:
        return log.records
    if not operator.confirm(plan_text(spec, lab, devices, dry_run)):
        echo(getattr(operator, "declined", "not started"))
        devices.close()
        return []
    mem_dir = out / "memory"
    bar = Progress(spec.episodes, spec.episodes - len(todo)) if progress else None
    k = todo[0]
    try:
        devices.connect()
        for k in todo:
            try:
                rec = run_lab_episode(spec, k, devices, operator, grounder, memory_dir=mem_dir,
                                      recordings_dir=out / "recordings", view=view)
            except KeyboardInterrupt:
                rec = interrupted_record(spec, k, name, _stop_arm(devices))
                rec["backend"] = backend
                log.append(rec)
                raise TrialInterrupted(out, k) from None
            rec["backend"] = backend
            log.append(rec)
            if bar:
                bar.clear()
            echo(episode_line(rec))
            if bar:
                bar.update(rec)
            if rec["outcome"] == "aborted":
                echo(f"stopped after episode {k}: {rec['abort_reason']}; fix the cause, then rerun with --resume")
                break
    except KeyboardInterrupt:  # while connecting: no episode was running
        _stop_arm(devices)
        raise TrialInterrupted(out, k) from None
    finally:
        if bar:
            bar.close()
        devices.close()
    return log.records


def _stop_arm(devices: LabDevices) -> str:
    """Stop the arm whatever state it is in; returns its safety state for the record."""
    try:
        if devices.arm.connected:
            devices.arm.stop(devices.limits.stop_decel)
        return devices.arm.safety_state().value if devices.arm.connected else "not connected"
    except DeviceError as e:
        return f"unknown ({e})"

