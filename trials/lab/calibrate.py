"""``dagrd calibrate fsr|ft|gripper|camera --backend sim|real``: the calibration procedures of
``calibration/`` on the twin's calibration rig or on the lab's devices, writing one TOML file.

In the twin the robot makes the presses against a static block, the gripper is the emulated
2F-140 on a pty behind pymodbus (its counts are what a unit reports), and the board lies at
known poses. On the robot the operator presses the pads and the wrist when prompted, and
places the board and touches three of its corners with the TCP in freedrive.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from calibration.camera import BoardSpec, board_pose_from_touches, register_camera
from calibration.contact import calibrate_fsr, calibrate_ft
from calibration.files import file_name
from calibration.gripper import calibrate_gripper
from drivers.interfaces import Arm

from trials.episodes.executor import tcp_pose_for

KINDS = ("fsr", "ft", "gripper", "camera")
SIM_UNITS = {"fsr": "twin-fsr", "ft": "twin-ft300", "gripper": "emulated-2f140", "camera": "twin-front-left"}
# Board placements on the table (x, y, yaw) for the twin; the last two are held out.
SIM_BOARD_POSES = ((0.55, -0.1, 0.0), (0.5, 0.0, 0.4), (0.6, 0.05, -0.3), (0.45, -0.05, 0.8),
                   (0.55, 0.1, -0.6), (0.5, -0.15, 0.2))


class PadPresser:
    """The robot presses a pad's outer face against the block: closed gripper, closing axis along
    world x; finger a's pad (channel 0) against the block's -x face moving +x, finger b's against
    its +x face moving -x (no wrist turn between presses). ``overtravel`` past first touch at
    ``speed``, back, and up."""

    def __init__(self, arm: Arm, gripper, block_x: float, block_half_x: float, block_y: float, z: float,
                 finger_reach: float, overtravel: float = 0.003, speed: float = 0.01):
        self.arm, self.gripper = arm, gripper
        self.bx, self.hx, self.y, self.z = block_x, block_half_x, block_y, z
        self.reach, self.over, self.speed = finger_reach, overtravel, speed
        self._phase = 0

    def _pose(self, x: float, z: float | None = None):
        return tcp_pose_for(x, self.y, self.z if z is None else z, 0.0)

    def start(self, channel: int) -> None:
        sign = 1.0 if channel == 0 else -1.0  # the direction of travel into the block
        touch = self.bx - sign * (self.hx + self.reach)
        self._away = touch - sign * 0.03
        self.gripper.move(0.0, 0.1, 20.0)
        self.arm.move_linear(self._pose(self._away, self.z + 0.1), 0.2, 0.5)
        self.arm.move_linear(self._pose(self._away), 0.1, 0.5)
        self.arm.move_linear(self._pose(touch + sign * self.over), self.speed, 0.5, wait=False)
        self._phase = 1

    def done(self) -> bool:
        if self.arm.is_moving():
            return False
        if self._phase < 3:
            self._phase += 1
            z = self.z if self._phase == 2 else self.z + 0.1
            self.arm.move_linear(self._pose(self._away, z), 0.05 if self._phase == 2 else 0.1, 0.5, wait=False)
            return False
        return True


class DownPresser:
    """The robot presses the closed fingertips down onto the block's top, then lifts."""

    def __init__(self, arm: Arm, gripper, x: float, y: float, top_z: float, overtravel: float = 0.002,
                 speed: float = 0.01):
        self.arm, self.gripper, self.x, self.y, self.top = arm, gripper, x, y, top_z
        self.over, self.speed = overtravel, speed
        self._phase = 0

    def start(self, channel: int) -> None:
        self.gripper.move(0.0, 0.1, 20.0)
        self.arm.move_linear(tcp_pose_for(self.x, self.y, self.top + 0.03, 0.0), 0.1, 0.5)
        self.arm.move_linear(tcp_pose_for(self.x, self.y, self.top - self.over, 0.0), self.speed, 0.5, wait=False)
        self._phase = 1

    def done(self) -> bool:
        if self.arm.is_moving():
            return False
        if self._phase == 1:
            self.arm.move_linear(tcp_pose_for(self.x, self.y, self.top + 0.03, 0.0), 0.05, 0.5, wait=False)
            self._phase = 2
            return False
        return True


class VirtualLabPresser:
    """The virtual lab's hand: each press asked for is made there, on the sensor's signal."""

    def __init__(self, client, sensor: str, echo=print, seconds: float = 1.5):
        self.client, self.sensor, self.echo, self.seconds = client, sensor, echo, seconds
        self._t0 = 0.0

    def start(self, channel: int) -> None:
        self.echo(f"virtual lab: pressing {'pad ' + str(channel) if self.sensor == 'fsr' else 'the tool'}")
        self.client.call("press", sensor=self.sensor, channel=channel, seconds=self.seconds)
        self._t0 = time.monotonic()

    def done(self) -> bool:
        return time.monotonic() - self._t0 > self.seconds + 0.3


class OperatorPresser:
    """The operator presses when prompted; each press is a fixed recording window (wall time)."""

    def __init__(self, prompt: str, seconds: float = 3.0, echo=print):
        self.prompt, self.seconds, self.echo = prompt, seconds, echo
        self._end = 0.0

    def start(self, channel: int) -> None:
        self.echo(self.prompt.format(channel=channel, finger="ab"[channel % 2]))
        self._end = time.monotonic() + self.seconds

    def done(self) -> bool:
        return time.monotonic() >= self._end


def _out_path(out, kind: str, unit: str) -> Path:
    out = Path(out)
    return out / file_name(kind, unit) if out.is_dir() or not out.suffix else out


def calibrate_sim(kind: str, out, *, unit: str | None = None, seed: int = 0, echo=print, procedure=None):
    """One procedure in the twin; returns (the written path, the report). ``procedure``: the
    contact calibrations' lengths (rest_s, presses, validate_rest_s, validate_presses)."""
    procedure = procedure or {}
    unit = unit or SIM_UNITS[kind]
    if kind == "gripper":
        from drivers.emulated.robotiq import KinematicGripper, ModbusGripperServer
        from drivers.robotiq import GripperCalibration, RobotiqGripper

        with ModbusGripperServer(KinematicGripper(GripperCalibration(3, 228), speed_scale=4.0)) as srv:
            with RobotiqGripper(srv.port) as g:
                cal, report = calibrate_gripper(g, unit=unit)
    else:
        from sim_twin.rig import BLOCK, BLOCK_XY, CalibrationRig

        spec = BoardSpec()
        ppm = 4000.0
        rig = CalibrationRig(spec.size_m, spec.image(ppm), ppm, seed=seed)
        f = rig.sim.cfg
        if kind == "fsr":
            presser = PadPresser(rig.arm, rig.gripper, BLOCK_XY[0], BLOCK.half[0], BLOCK_XY[1], f.table_z + 0.02,
                                 f.finger_thickness)
            cal, report = calibrate_fsr(rig.fsr, presser, unit=unit, rate_hz=rig.fsr.period ** -1, **procedure)
        elif kind == "ft":
            cal, report = calibrate_ft(rig.wrench, DownPresser(rig.arm, rig.gripper, *BLOCK_XY, rig.block_top), unit=unit,
                                       rate_hz=rig.wrench.period ** -1, **procedure)
        else:
            placements = []
            for pose in SIM_BOARD_POSES:
                t_wb = rig.place_board(*pose)
                placements.append((t_wb, rig.camera.capture().color))
            cal, report = register_camera(spec, placements, unit=unit, K=rig.camera.K,
                                          size=(rig.camera.spec.width, rig.camera.spec.height))
            err_mm, err_deg = pose_error(report.T_world_camera, rig.T_world_camera)
            cal.figures["twin_truth_error_mm"], cal.figures["twin_truth_error_deg"] = round(err_mm, 3), round(err_deg, 4)
            report.lines.append(f"against the twin's camera: {err_mm:.2f} mm, {err_deg:.3f} deg (tolerance 2 mm, 0.5 deg)")
    path = cal.save(_out_path(out, kind, unit))
    return path, report


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    from scipy.spatial.transform import Rotation

    return (float(np.linalg.norm(a[:3, 3] - b[:3, 3]) * 1000),
            math.degrees(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).magnitude()))


def _virtual_presser(lab, sensor: str, echo):
    """On a virtual lab (``dagrd lab emulate``) its hand presses; on the robot, None."""
    if lab.virtual_lab is None:
        return None
    from trials.lab.virtual_client import VirtualLabClient

    return VirtualLabPresser(VirtualLabClient(lab.virtual_lab.control), sensor, echo)


def calibrate_real(kind: str, lab, out, *, ask=input, echo=print, placements: int = 4, procedure=None):
    """One procedure on the lab's devices (from lab.toml; no calibration files needed)."""
    procedure = procedure or {}
    from trials.lab.devices import CALIBRATION_SECTION, make_arm, make_camera, make_fsr, make_gripper, make_wrench

    unit = getattr(lab, CALIBRATION_SECTION[kind]).unit
    if kind == "fsr":
        with make_fsr(lab) as fsr:
            echo("Recording the untouched pads: keep clear of the fingers.")
            presser = (_virtual_presser(lab, "fsr", echo) or
                       OperatorPresser("Press pad {channel} (finger {finger}'s outer face) firmly now, then release.",
                                       echo=echo))
            cal, report = calibrate_fsr(fsr, presser, unit=unit, channels=lab.fsr.channels, **procedure)
    elif kind == "ft":
        with make_wrench(lab) as dev:
            dev.start()
            echo("Recording the wrist at rest: keep clear of the gripper.")
            presser = (_virtual_presser(lab, "ft", echo) or
                       OperatorPresser("Push down on the closed fingertips now, then release.", echo=echo))
            cal, report = calibrate_ft(dev, presser, unit=unit, **procedure)
    elif kind == "gripper":
        with make_gripper(lab) as dev:
            ask("The gripper will open and close fully: clear the fingers, press Enter ")
            cal, report = calibrate_gripper(dev, unit=unit)
    else:
        cal, report = _calibrate_camera(lab, make_arm(lab), make_camera(lab, np.eye(4)), unit, ask, placements)
    path = cal.save(_out_path(out, kind, unit))
    return path, report


def _calibrate_camera(lab, arm, cam, unit: str, ask, placements: int):
    """The board laid in ``placements`` poses, its corners touched with the TCP in freedrive."""
    spec = BoardSpec()
    shots = []
    with arm, cam:
        for k in range(placements):
            ask(f"Board placement {k + 1}/{placements}: lay the {spec.squares_x}x{spec.squares_y} ChArUco board "
                "flat where the camera sees it, press Enter ")
            image = cam.capture().color
            arm.freedrive(True)
            try:
                pts = []
                for name in ("its origin corner (top-left of the printed image)", "a point on its top edge",
                             "a point on its left edge"):
                    ask(f"  Guide the TCP onto {name}, press Enter ")
                    pts.append(arm.tcp_pose()[:3])
            finally:
                arm.freedrive(False)
            shots.append((board_pose_from_touches(*pts), image))
        return register_camera(spec, shots, unit=unit, K=cam.K, size=(lab.camera.width, lab.camera.height),
                               held_out=1 if placements < 4 else 2)
