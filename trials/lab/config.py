"""The lab config (``lab.toml``) as typed, frozen sections: where the devices are, the motion
limits every real motion is checked against, and the calibration files with each unit's id.

Loaded with pydantic's dataclasses: every bad value is one line naming the file, the section,
the key and what is allowed. ``dagrd config init`` writes the commented template below, whose
values are the defaults (a test holds the two together).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Literal

from pydantic import ConfigDict, Field, Strict, TypeAdapter, ValidationError, model_validator
from pydantic.dataclasses import dataclass

from calibration.files import read_toml
from drivers.errors import InputError
from drivers.ur5 import UR_TOOL_ACCEL_MAX, UR_TOOL_SPEED_MAX

from trials.limits import MotionLimits

TEMPLATE = """\
# dagrd lab configuration: the UR5, its gripper and sensors, the camera, the motion limits
# and the calibration files. Every real motion is checked against [limits] before it is sent.

[robot]
host = "192.168.1.10"        # the UR controller (ur_rtde)
frequency_hz = 125.0         # RTDE rate: 125 on a CB3, 500 on an e-Series
watchdog_hz = 5.0            # the controller stops the arm if this process is silent for 1/watchdog_hz s
connect_retries = 5          # reconnecting right after a protective stop often needs a few tries
home_tcp_pose = [0.5, 0.0, 0.3, 3.14159, 0.0, 0.0]  # start pose shown by --dry-run

[limits]
workspace_m = [0.2, 0.85, -0.4, 0.4, -0.005, 0.45]  # TCP box (xmin, xmax, ymin, ymax, zmin, zmax), base frame
table_z_m = 0.0              # table surface height in the base frame
max_speed = 0.25             # m/s, any motion
max_accel = 1.0              # m/s^2
transit_speed = 0.25         # m/s, moves in free space above clear_height
probe_speed = 0.05           # m/s, sweeps that stop on first FSR contact
descend_speed = 0.03         # m/s, vertical probes and grasp descents (wrist Fz contact)
clear_height = 0.12          # m above the table for every transit
grasp_force = 60.0           # N
grasp_speed = 0.05           # m/s

[gripper]
connection = "modbus"        # "modbus" (RS-485 adapter) or "urcap" (socket on the controller, TCP 63352)
port = "/dev/ttyUSB0"        # modbus: the serial port
slave_id = 9
baudrate = 115200
unit = "2f140-1"             # this unit's id: its calibration is gripper-<unit>.toml

[ft300]
connection = "serial"        # "serial" (stream mode) or "urcap" (ASCII stream on the controller, TCP 63351)
port = "/dev/ttyUSB1"
unit = "ft300-1"
stall_s = 0.1                # no valid frame for this long stops a guarded move and aborts the episode

[fsr]
port = "/dev/ttyACM0"        # the Arduino running drivers/firmware/fsr_stream
baudrate = 115200
channels = 2
unit = "fsr-1"
stall_s = 0.1                # no valid line for this long stops a guarded move and aborts the episode

[camera]
serial = ""                  # RealSense serial number; "" takes the only one connected
width = 640
height = 480
fps = 30
unit = "d435-1"

[calibration]
dir = "calibration"          # relative to this file; one TOML file per unit, written by dagrd calibrate
"""

_D = MotionLimits()
_STRICT = ConfigDict(extra="forbid")


# A number: an int is taken as a float; a bool or a string is refused.
Num = Annotated[float, Strict()]
Int = Annotated[int, Strict()]
Str = Annotated[str, Strict()]
Pose6 = tuple[Num, Num, Num, Num, Num, Num]


@dataclass(frozen=True, config=_STRICT)
class RobotSection:
    host: Str
    frequency_hz: Annotated[float, Strict(), Field(gt=0, le=500)] = 125.0
    watchdog_hz: Annotated[float, Strict(), Field(gt=0, le=500)] = 5.0
    connect_retries: Annotated[int, Strict(), Field(ge=0, le=100)] = 5
    home_tcp_pose: Pose6 = (0.5, 0.0, 0.3, 3.14159, 0.0, 0.0)


_SPEED = Field(gt=0, le=UR_TOOL_SPEED_MAX)


@dataclass(frozen=True, config=_STRICT)
class LimitsSection:
    """The executor's limits in the base frame; speeds are checked against ur_rtde's own bound
    on moveL and against ``max_speed``."""

    workspace_m: Pose6 = _D.workspace
    table_z_m: Num = 0.0
    max_speed: Annotated[float, Strict(), _SPEED] = _D.max_speed
    max_accel: Annotated[float, Strict(), Field(gt=0, le=UR_TOOL_ACCEL_MAX)] = _D.max_accel
    transit_speed: Annotated[float, Strict(), _SPEED] = _D.transit_speed
    probe_speed: Annotated[float, Strict(), _SPEED] = _D.probe_speed
    descend_speed: Annotated[float, Strict(), _SPEED] = _D.descend_speed
    clear_height: Annotated[float, Strict(), Field(gt=0, le=1.0)] = _D.clear_height
    grasp_force: Annotated[float, Strict(), Field(ge=10.0, le=125.0)] = _D.grasp_force  # the 2F-140's range
    grasp_speed: Annotated[float, Strict(), Field(ge=0.03, le=0.25)] = _D.grasp_speed  # the 2F-140's range

    @model_validator(mode="after")
    def _consistent(self):
        x0, x1, y0, y1, z0, z1 = self.workspace_m
        if not (x0 < x1 and y0 < y1 and z0 < z1):
            raise ValueError("workspace_m must be [xmin, xmax, ymin, ymax, zmin, zmax] with min < max")
        for name in ("transit_speed", "probe_speed", "descend_speed"):
            if getattr(self, name) > self.max_speed:
                raise ValueError(f"{name} = {getattr(self, name)} exceeds max_speed = {self.max_speed}")
        return self

    def motion_limits(self) -> MotionLimits:
        """The executor's limits (its z bounds are above the table)."""
        x0, x1, y0, y1, z0, z1 = self.workspace_m
        z = self.table_z_m
        return MotionLimits(workspace=(x0, x1, y0, y1, z0 - z, z1 - z), max_speed=self.max_speed,
                            max_accel=self.max_accel, transit_speed=self.transit_speed, probe_speed=self.probe_speed,
                            descend_speed=self.descend_speed, accel=min(_D.accel, self.max_accel),
                            clear_height=self.clear_height, grasp_force=self.grasp_force, grasp_speed=self.grasp_speed)


_STALL = Annotated[float, Strict(), Field(gt=0, le=1.0)]  # a probe moves blind for that long


@dataclass(frozen=True, config=_STRICT)
class GripperSection:
    unit: Str
    connection: Literal["modbus", "urcap"] = "modbus"
    port: Str = "/dev/ttyUSB0"
    host: Str | None = None  # urcap: default the robot's host
    slave_id: Annotated[int, Strict(), Field(ge=1, le=247)] = 9
    baudrate: Annotated[int, Strict(), Field(gt=0)] = 115200


@dataclass(frozen=True, config=_STRICT)
class FT300Section:
    unit: Str
    connection: Literal["serial", "urcap"] = "serial"
    port: Str = "/dev/ttyUSB1"
    host: Str | None = None
    stall_s: _STALL = 0.1


@dataclass(frozen=True, config=_STRICT)
class FSRSection:
    port: Str
    unit: Str
    baudrate: Annotated[int, Strict(), Field(gt=0)] = 115200
    channels: Annotated[int, Strict(), Field(ge=1, le=16)] = 2
    stall_s: _STALL = 0.1


@dataclass(frozen=True, config=_STRICT)
class CameraSection:
    unit: Str
    serial: Str = ""
    width: Annotated[int, Strict(), Field(gt=0)] = 640
    height: Annotated[int, Strict(), Field(gt=0)] = 480
    fps: Annotated[int, Strict(), Field(gt=0, le=90)] = 30


@dataclass(frozen=True, config=_STRICT)
class CalibrationSection:
    dir: Str


@dataclass(frozen=True, config=_STRICT)
class VirtualLabSection:
    control: Str  # address:port of the virtual lab's channel (``dagrd lab emulate``)


@dataclass(frozen=True, config=_STRICT)
class _LabFile:
    robot: RobotSection
    gripper: GripperSection
    ft300: FT300Section
    fsr: FSRSection
    camera: CameraSection
    calibration: CalibrationSection
    limits: LimitsSection = LimitsSection()
    virtual_lab: VirtualLabSection | None = None  # only in a virtual lab's lab.toml


SECTION_TYPES = {"robot": RobotSection, "limits": LimitsSection, "gripper": GripperSection, "ft300": FT300Section,
                 "fsr": FSRSection, "camera": CameraSection, "calibration": CalibrationSection,
                 "virtual_lab": VirtualLabSection}
SECTIONS = tuple(SECTION_TYPES)
# Why a range is what it is, added to the error line.
WHY = {"max_speed": "m/s; ur_rtde's moveL refuses more than UR_TOOL_VELOCITY_MAX",
       "transit_speed": "m/s; ur_rtde's moveL bound", "probe_speed": "m/s; ur_rtde's moveL bound",
       "descend_speed": "m/s; ur_rtde's moveL bound",
       "max_accel": "m/s^2; ur_rtde's moveL refuses more than UR_TOOL_ACCELERATION_MAX",
       "grasp_force": "N; the Robotiq 2F-140 grips with 10 to 125 N",
       "grasp_speed": "m/s; the Robotiq 2F-140 closes at 0.03 to 0.25 m/s",
       "stall_s": "s; a probe moves blind for that long", "slave_id": "a Modbus RTU address"}
_ADAPTER = TypeAdapter(_LabFile)


class LabConfigError(InputError):
    """lab.toml is missing or wrong; the message names the file, section and key."""


@dataclass(frozen=True, config=ConfigDict(arbitrary_types_allowed=True))
class LabConfig:
    path: Path
    robot: RobotSection
    limits: LimitsSection
    gripper: GripperSection
    ft300: FT300Section
    fsr: FSRSection
    camera: CameraSection
    calibration: CalibrationSection
    virtual_lab: VirtualLabSection | None = None

    @property
    def calibration_dir(self) -> Path:
        d = Path(self.calibration.dir)
        return d if d.is_absolute() else self.path.parent / d

    def motion_limits(self) -> MotionLimits:
        return self.limits.motion_limits()

    def host_of(self, section: GripperSection | FT300Section) -> str:
        """A URCap device's host: its own, else the robot's."""
        return section.host or self.robot.host


def _where(loc: tuple) -> str:
    section, *rest = (str(p) for p in loc)
    if not rest:
        return f"[{section}]"
    key = rest[0] + "".join(f"[{p}]" for p in rest[1:])
    return f"[{section}] {key}"


def _line(path: Path, err: dict) -> str:
    """One pydantic error as one line: the file, the section and key, what is wrong."""
    loc, kind, msg = err["loc"], err["type"], err["msg"]
    if kind == "missing":
        return f"{path}: section [{loc[0]}] is missing" if len(loc) == 1 else f"{path}: {_where(loc)} is required"
    if kind == "unexpected_keyword_argument":
        if len(loc) == 1:
            return f"{path}: unknown section [{loc[0]}] (known: {', '.join(SECTIONS)})"
        known = [f.name for f in dataclasses.fields(SECTION_TYPES[loc[0]])]
        return f"{path}: {_where(loc)}: unknown key (known: {', '.join(known)})"
    if kind == "value_error":
        return f"{path}: {_where(loc)}: {msg.removeprefix('Value error, ')}"
    why = f" ({WHY[str(loc[-1])]})" if len(loc) == 2 and str(loc[-1]) in WHY else ""
    return f"{path}: {_where(loc)} = {err.get('input')!r}: {msg[0].lower()}{msg[1:]}{why}"


def load_lab_config(path) -> LabConfig:
    path = Path(path)
    doc = read_toml(path, LabConfigError, f"lab config not found (write a template with `dagrd config init {path}`)")
    for section, value in doc.items():
        if section not in SECTIONS:
            raise LabConfigError(f"{path}: unknown section [{section}] (known: {', '.join(SECTIONS)})")
        if not isinstance(value, dict):
            raise LabConfigError(f"{path}: [{section}] must be a table, got {value!r}")
    try:
        parsed = _ADAPTER.validate_python(doc)
    except ValidationError as e:
        # an unknown key first: a misspelt one also reads as the right one missing
        errors = sorted(e.errors(), key=lambda err: err["type"] != "unexpected_keyword_argument")
        raise LabConfigError(_line(path, errors[0])) from None
    return LabConfig(path, **{name: getattr(parsed, name) for name in SECTIONS})


def write_template(path) -> Path:
    path = Path(path)
    if path.exists():
        raise LabConfigError(f"{path}: exists already; not overwritten")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(TEMPLATE)
    return path
