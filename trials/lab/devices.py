"""The lab's devices as lab.toml names them, with their calibrations: one factory per device
kind (``GRIPPERS``, ``WRENCHES``), so a new connection is one entry, not another branch."""

from __future__ import annotations

import threading

from dataclasses import dataclass, field

import numpy as np

from calibration.files import file_name, load
from drivers.contact import ContactDetector, ContactThresholds
from drivers.emulated.ur5_plant import HOME_Q, UR5Plant, inverse
from drivers.emulated.ur_controller import URController
from drivers.emulated.ur_servers import EmulatedController, unused_loopback
from drivers.fsr import ArduinoFSR
from drivers.ft300 import FT300, FT300Socket
from drivers.interfaces import DeviceError, Gripper, GripperState, NothingToOpen
from drivers.realsense import RealSenseCamera
from drivers.robotiq import GripperCalibration, RobotiqGripper, RobotiqSocketGripper
from drivers.ur5_isolated import IsolatedUR5

from trials.lab.config import LabConfig
from trials.limits import MotionLimits

# lab.toml [gripper] connection -> the driver, given the lab config and the unit's calibration (or None)
GRIPPERS = {
    "modbus": lambda lab, cal: RobotiqGripper(lab.gripper.port, slave_id=lab.gripper.slave_id,
                                              baudrate=lab.gripper.baudrate, calibration=cal),
    "urcap": lambda lab, cal: RobotiqSocketGripper(lab.host_of(lab.gripper), calibration=cal),
}
# lab.toml [ft300] connection -> the driver
WRENCHES = {
    "serial": lambda lab: FT300(lab.ft300.port, stall_s=lab.ft300.stall_s),
    "urcap": lambda lab: FT300Socket(lab.host_of(lab.ft300), stall_s=lab.ft300.stall_s),
}
CALIBRATION_SECTION = {"fsr": "fsr", "ft": "ft300", "gripper": "gripper", "camera": "camera"}


def load_calibrations(lab: LabConfig, kinds=("fsr", "ft", "gripper", "camera")) -> dict:
    """Each device's calibration file, checked against the unit the lab config names."""
    out = {}
    for kind in kinds:
        unit = getattr(lab, CALIBRATION_SECTION[kind]).unit
        out[kind] = load(lab.calibration_dir / file_name(kind, unit), kind, unit,
                         make=f"dagrd calibrate {kind} --backend real --config {lab.path}")
    return out


def contact_thresholds(cal: dict) -> ContactThresholds:
    f, t = cal["fsr"].values, cal["ft"].values
    return ContactThresholds(float(f["trigger_counts"]), float(f["release_counts"]), float(t["fz_trigger_n"]),
                             float(t["fz_release_n"]))


def make_arm(lab: LabConfig, host: str | None = None) -> IsolatedUR5:
    """The arm, its ur_rtde in a child process: a crash or a GIL-holding call there cannot take
    the trial down. ``host``: another controller than lab.toml's (the dry run's)."""
    r = lab.robot
    return IsolatedUR5(host or r.host, limits=lab.motion_limits().arm_limits(lab.limits.table_z_m),
                       frequency=r.frequency_hz, connect_retries=r.connect_retries, watchdog_hz=r.watchdog_hz)


def make_gripper(lab: LabConfig, cal: GripperCalibration | None = None):
    return GRIPPERS[lab.gripper.connection](lab, cal)


def make_wrench(lab: LabConfig):
    return WRENCHES[lab.ft300.connection](lab)


def make_fsr(lab: LabConfig) -> ArduinoFSR:
    s = lab.fsr
    return ArduinoFSR(s.port, baudrate=s.baudrate, channels=s.channels, stall_s=s.stall_s)


def make_camera(lab: LabConfig, T_world_camera) -> RealSenseCamera:
    c = lab.camera
    return RealSenseCamera(c.serial or None, width=c.width, height=c.height, fps=c.fps,
                           T_world_camera=np.asarray(T_world_camera, float))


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


class EchoingPlant(UR5Plant):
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
    owned: list = field(default_factory=list)  # things to close after the devices (a virtual lab, an emulator)

    def connect(self) -> None:
        """Every device at once: an Arduino resets for 1-2 s when its port opens and ur_rtde's
        client starts a process, and one after another the bring-up took their sum. The cameras
        connect one after another (a virtual lab's share one channel). The first failure, in the
        devices' order, is raised once every connect has ended, so that none is left half-open
        behind the caller's close; so is Ctrl-C. Then the gripper is activated and the wrist's
        stream started."""
        groups = [[self.arm], [self.gripper], [self.fsr], [self.wrench], list(self.cameras)]
        errors: list[BaseException | None] = [None] * len(groups)

        def run(k: int) -> None:
            try:
                for dev in groups[k]:
                    dev.connect()
            except BaseException as e:  # re-raised below, in the caller's thread
                errors[k] = e

        threads = [threading.Thread(target=run, args=(k,), name=f"connect {k}", daemon=True) for k in range(len(groups))]
        for t in threads:
            t.start()
        try:
            for t in threads:
                t.join()
        except KeyboardInterrupt:
            for t in threads:
                t.join()
            raise
        for e in errors:
            if e is not None:
                raise e
        self.gripper.activate()
        if hasattr(self.wrench, "start"):
            self.wrench.start()

    def close(self) -> None:
        for dev in (*self.cameras, self.wrench, self.fsr, self.gripper, self.arm):
            try:
                dev.close()
            except DeviceError:
                pass  # closing the rest matters more
        for thing in self.owned:
            thing.close()


def build_devices(lab: LabConfig, *, dry_run: bool = False, echo=print, cameras=None) -> LabDevices:
    """The arm, gripper, sensors and camera the lab config names, with their calibrations.
    ``cameras`` lets a caller substitute its own; a virtual lab's are its recordings."""
    owned = []
    if cameras is None and lab.virtual_lab is not None:  # its cameras are rendered there, as recordings
        from trials.lab.virtual_client import VirtualLabClient

        client = VirtualLabClient(lab.virtual_lab.control)
        owned.append(client)
        cameras = client.cameras()
    kinds = ("fsr", "ft", "gripper") + (() if cameras is not None else ("camera",))
    cal = load_calibrations(lab, kinds)
    host = None
    if dry_run:
        ctl = EmulatedController(unused_loopback(), URController(EchoingPlant(lab.robot.home_tcp_pose, echo)))
        owned.append(ctl)
        host = ctl.address
    arm = make_arm(lab, host)
    gc = cal["gripper"].values
    gcal = GripperCalibration(gc["open_counts"], gc["closed_counts"], float(gc["max_width_m"]))
    gripper = DryRunGripper(echo, gcal.max_width_m) if dry_run else make_gripper(lab, gcal)
    if cameras is None:
        cameras = [make_camera(lab, cal["camera"].values["T_world_camera"])]
    return LabDevices(arm, gripper, make_fsr(lab), make_wrench(lab), cameras, ContactDetector(contact_thresholds(cal)),
                      lab.motion_limits(), lab.limits.table_z_m, cal, owned)
