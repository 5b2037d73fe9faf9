"""lab.toml loads into typed, frozen sections; every bad value is one line naming the file, the
section and the key; the motion limits have one source, bounded by the UR5's own."""

import dataclasses
import re
import tomllib
import typing

import pytest

from drivers.ft300 import FT300Socket
from drivers.robotiq import RobotiqSocketGripper
from drivers.ur5 import UR_TOOL_SPEED_MAX, UR5Limits
from trials.lab import config as C
from trials.lab.devices import GRIPPERS, WRENCHES, make_gripper, make_wrench
from trials.limits import MotionLimits


def write(tmp_path, old=None, new=None):
    text = C.TEMPLATE if old is None else C.TEMPLATE.replace(old, new, 1)
    assert old is None or text != C.TEMPLATE, f"the template has no {old!r}"
    path = tmp_path / "lab.toml"
    path.write_text(text)
    return path


def test_the_template_is_the_defaults_and_the_limits_have_one_source(tmp_path):
    lab = C.load_lab_config(write(tmp_path))
    assert lab.motion_limits() == MotionLimits()  # the template's numbers are the executor's defaults
    assert lab.motion_limits().arm_limits(lab.limits.table_z_m) == UR5Limits()  # and the driver's
    for section, values in tomllib.loads(C.TEMPLATE).items():
        fields = {f.name: f.default for f in dataclasses.fields(C.SECTION_TYPES[section])}
        for key, value in values.items():
            if fields[key] is not dataclasses.MISSING:
                assert fields[key] == (tuple(value) if isinstance(value, list) else value), (section, key)
    with pytest.raises(dataclasses.FrozenInstanceError):
        lab.limits.max_speed = 1.0


CASES = [
    ("max_speed = 0.25", "max_speed = 25", r"\[limits\] max_speed = 25: input should be less than or equal to 3.*ur_rtde"),
    ("max_accel = 1.0", "max_accel = 200.0", r"\[limits\] max_accel = 200.0: .*150"),
    ("probe_speed = 0.05", "probe_speed = 0.5", r"\[limits\]: probe_speed = 0.5 exceeds max_speed = 0.25"),
    ("grasp_force = 60.0", "grasp_force = 300.0", r"\[limits\] grasp_force = 300.0: .*2F-140"),
    ("workspace_m = [0.2, 0.85,", "workspace_m = [0.9, 0.85,", r"\[limits\]: workspace_m must be .*min < max"),
    ("slave_id = 9", "slave_id = true", r"\[gripper\] slave_id = True: input should be a valid integer"),
    ('connection = "modbus"', 'connection = "usb"', r"\[gripper\] connection = 'usb': input should be 'modbus' or 'urcap'"),
    ("fps = 30", 'fps = "30"', r"\[camera\] fps = '30': input should be a valid integer"),
    ("stall_s = 0.1                # no valid frame", "stall_s = 2.0 #", r"\[ft300\] stall_s = 2.0: .*blind"),
    ("home_tcp_pose = [0.5, 0.0, 0.3, 3.14159, 0.0, 0.0]", "home_tcp_pose = [0.5, 0.0]", r"\[robot\] home_tcp_pose"),
    ('host = "192.168.1.10"', "host = 10", r"\[robot\] host = 10: input should be a valid string"),
    ('unit = "fsr-1"', "", r"\[fsr\] unit is required"),
    ("[camera]", "[cameras]", r"unknown section \[cameras\] \(known: robot, limits"),
    ("fps = 30", "fps = 30\nexposure = 3", r"\[camera\] exposure: unknown key \(known: unit, serial, width"),
    ('dir = "calibration"', "dir = 3", r"\[calibration\] dir = 3: input should be a valid string"),
]


@pytest.mark.parametrize("old,new,expect", CASES, ids=[c[1].split("=")[0].strip() or c[0] for c in CASES])
def test_a_bad_value_is_one_line_naming_the_file_section_and_key(tmp_path, old, new, expect):
    path = write(tmp_path, old, new)
    with pytest.raises(C.LabConfigError) as e:
        C.load_lab_config(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: "), msg
    assert re.search(expect, msg), msg


def test_the_arm_refuses_more_than_ur_rtde_allows():
    with pytest.raises(ValueError, match="max_speed 25 m/s outside"):
        UR5Limits(max_speed=25)
    assert UR5Limits(max_speed=UR_TOOL_SPEED_MAX).max_speed == 3.0


def test_device_kinds_come_from_a_registry_with_the_configs_choices(tmp_path):
    for registry, section in ((GRIPPERS, C.GripperSection), (WRENCHES, C.FT300Section)):
        choices = typing.get_args(section.__pydantic_fields__["connection"].annotation)
        assert set(registry) == set(choices)
    path = write(tmp_path, 'connection = "modbus"', 'connection = "urcap"')
    path.write_text(path.read_text().replace('connection = "serial"', 'connection = "urcap"', 1))
    lab = C.load_lab_config(path)
    gripper, wrench = make_gripper(lab), make_wrench(lab)
    assert isinstance(gripper, RobotiqSocketGripper) and isinstance(wrench, FT300Socket)
    assert lab.host_of(lab.gripper) == lab.robot.host == "192.168.1.10"  # a URCap's host defaults to the robot's


def test_a_missing_calibration_file_names_the_command_that_writes_it_for_this_lab(tmp_path):
    """The trial's error said `dagrd calibrate fsr`, which calibrates the twin (and writes
    fsr-twin-fsr.toml, which no unit of lab.toml names): it names the lab's command now."""
    from calibration.files import CalibrationError
    from trials.lab.devices import load_calibrations

    lab = C.load_lab_config(C.write_template(tmp_path / "lab.toml"))
    with pytest.raises(CalibrationError) as e:
        load_calibrations(lab, ("fsr",))
    assert str(e.value).endswith(f"fsr-fsr-1.toml: calibration file not found "
                                 f"(run `dagrd calibrate fsr --backend real --config {lab.path}`)")


class _Dev:
    """A device whose connect meets the others' at a barrier: connected one after another, the
    first would wait there alone until the barrier's timeout broke it."""

    def __init__(self, name, barrier=None, fails=None):
        self.name, self.barrier, self.fails, self.ended = name, barrier, fails, False
        self.activated = self.started = False

    def connect(self):
        try:
            if self.barrier is not None:
                self.barrier.wait(timeout=10)
            if self.fails:
                raise self.fails
        finally:
            self.ended = True

    def activate(self):
        self.activated = True

    def start(self):
        self.started = True


def _devices(arm, gripper, fsr, wrench, cameras=()):
    from drivers.contact import ContactDetector, ContactThresholds
    from trials.lab.devices import LabDevices

    return LabDevices(arm, gripper, fsr, wrench, list(cameras), ContactDetector(ContactThresholds(60, 30, 3, 1.5)),
                      MotionLimits(), 0.0)


def test_the_devices_connect_at_once_and_the_first_failure_in_order_is_raised_after_all_ended():
    """An Arduino resets for 1-2 s on open and ur_rtde's client starts a process: one after
    another, the bring-up took their sum."""
    import threading

    from drivers.interfaces import DeviceError

    together = threading.Barrier(5)
    devs = [_Dev(n, together) for n in ("arm", "gripper", "fsr", "wrench", "camera0")]
    lab = _devices(*devs[:4], cameras=devs[4:])
    lab.connect()  # sequential connects break the barrier: BrokenBarrierError
    assert all(d.ended for d in devs) and devs[1].activated and devs[3].started
    slow = _Dev("arm", threading.Barrier(2))  # ends only when the fsr has reached it too
    bad = [_Dev("gripper", fails=DeviceError("gripper: no answer")), _Dev("fsr", slow.barrier, DeviceError("fsr: gone"))]
    lab = _devices(slow, bad[0], bad[1], _Dev("wrench"))
    with pytest.raises(DeviceError, match="gripper: no answer"):  # the gripper's, before the fsr's
        lab.connect()
    assert slow.ended and all(d.ended for d in bad) and not bad[0].activated
