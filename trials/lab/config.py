"""The lab config (``lab.toml``): where the devices are, the motion limits every real motion is
checked against, and the directory of calibration files with the unit id of each device.
``dagrd config init`` writes the commented template below."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from calibration.files import read_toml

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

_NUM = (int, float)
# section -> key -> (type, required). Defaults are the template's values.
SCHEMA: dict[str, dict[str, tuple]] = {
    "robot": {"host": (str, True), "frequency_hz": (_NUM, False), "watchdog_hz": (_NUM, False),
              "connect_retries": (int, False), "home_tcp_pose": (list, False)},
    "limits": {k: (list if k == "workspace_m" else _NUM, False) for k in (
        "workspace_m", "table_z_m", "max_speed", "max_accel", "transit_speed", "probe_speed", "descend_speed",
        "clear_height", "grasp_force", "grasp_speed")},
    "gripper": {"connection": (str, False), "port": (str, False), "host": (str, False), "slave_id": (int, False),
                "baudrate": (int, False), "unit": (str, True)},
    "ft300": {"connection": (str, False), "port": (str, False), "host": (str, False), "unit": (str, True),
              "stall_s": (_NUM, False)},
    "fsr": {"port": (str, True), "baudrate": (int, False), "channels": (int, False), "unit": (str, True),
            "stall_s": (_NUM, False)},
    "camera": {"serial": (str, False), "width": (int, False), "height": (int, False), "fps": (int, False),
               "unit": (str, True)},
    "calibration": {"dir": (str, True)},
    "virtual_lab": {"control": (str, True)},
}
OPTIONAL = {"virtual_lab"}  # present only in a virtual lab's lab.toml (``dagrd lab emulate``)
DEFAULTS = tomllib.loads(TEMPLATE)


class LabConfigError(ValueError):
    """lab.toml is missing or wrong; the message names the file, section and key."""


@dataclass(frozen=True)
class LabConfig:
    path: Path
    sections: dict

    def __getitem__(self, section: str) -> dict:
        return self.sections[section]

    @property
    def calibration_dir(self) -> Path:
        d = Path(self.sections["calibration"]["dir"])
        return d if d.is_absolute() else self.path.parent / d


def load_lab_config(path) -> LabConfig:
    path = Path(path)
    doc = read_toml(path, LabConfigError, f"lab config not found (write a template with `dagrd config init {path}`)")
    for section in doc:
        if section not in SCHEMA:
            raise LabConfigError(f"{path}: unknown section [{section}] (known: {', '.join(SCHEMA)})")
    out = {}
    for section, keys in SCHEMA.items():
        given = doc.get(section)
        if given is None and section in OPTIONAL:
            continue
        if not isinstance(given, dict):
            raise LabConfigError(f"{path}: section [{section}] is missing")
        for key in given:
            if key not in keys:
                raise LabConfigError(f"{path}: [{section}] {key}: unknown key (known: {', '.join(keys)})")
        merged = {k: v for k, v in DEFAULTS.get(section, {}).items() if k in keys}
        for key, (typ, required) in keys.items():
            if key in given:
                v = given[key]
                if isinstance(v, bool) or not isinstance(v, typ):
                    raise LabConfigError(f"{path}: [{section}] {key} = {v!r} has the wrong type")
                merged[key] = v
            elif required:
                raise LabConfigError(f"{path}: [{section}] {key} is required")
        out[section] = merged
    _check(path, out)
    return LabConfig(path, out)


def _check(path: Path, c: dict) -> None:
    ws = c["limits"]["workspace_m"]
    if len(ws) != 6 or not all(isinstance(v, _NUM) for v in ws) or ws[0] >= ws[1] or ws[2] >= ws[3] or ws[4] >= ws[5]:
        raise LabConfigError(f"{path}: [limits] workspace_m must be [xmin, xmax, ymin, ymax, zmin, zmax] with min < max")
    if len(c["robot"]["home_tcp_pose"]) != 6:
        raise LabConfigError(f"{path}: [robot] home_tcp_pose must be [x, y, z, rx, ry, rz]")
    for section, choices in (("gripper", ("modbus", "urcap")), ("ft300", ("serial", "urcap"))):
        conn = c[section]["connection"]
        if conn not in choices:
            raise LabConfigError(f"{path}: [{section}] connection {conn!r} is not one of {', '.join(choices)}")
    for name in ("max_speed", "max_accel", "transit_speed", "probe_speed", "descend_speed", "grasp_speed"):
        if not c["limits"][name] > 0:
            raise LabConfigError(f"{path}: [limits] {name} must be > 0")
    for section in ("fsr", "ft300"):
        if not 0 < c[section]["stall_s"] <= 1.0:
            raise LabConfigError(f"{path}: [{section}] stall_s must be in (0, 1] s (a probe moves blind for that long)")
    for name in ("transit_speed", "probe_speed", "descend_speed"):
        if c["limits"][name] > c["limits"]["max_speed"]:
            raise LabConfigError(f"{path}: [limits] {name} exceeds max_speed")


def write_template(path) -> Path:
    path = Path(path)
    if path.exists():
        raise LabConfigError(f"{path}: exists already; not overwritten")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(TEMPLATE)
    return path
