"""Calibration files: one TOML file per calibrated unit, in a directory the lab config names.

Each holds a ``[calibration]`` header (schema version, kind, unit id, date), the ``[values]`` the
drivers load, and the ``[figures]`` the calibration was based on, for whoever audits it later.
Loading checks the header against what the lab config expects, so a file from another unit (a
swapped FSR board, another camera) is refused rather than silently used.
"""

from __future__ import annotations

import datetime as _dt
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from drivers.errors import InputError

SCHEMA_VERSION = 1
KINDS = ("fsr", "ft", "gripper", "camera")

# Required [values] fields per kind, with their types (a number is int or float).
FIELDS: dict[str, dict[str, type | tuple]] = {
    "fsr": {"trigger_counts": (int, float), "release_counts": (int, float), "baseline_counts": list,
            "noise_counts": list},
    "ft": {"fz_trigger_n": (int, float), "fz_release_n": (int, float), "bias": list, "noise": list},
    "gripper": {"open_counts": int, "closed_counts": int, "max_width_m": (int, float)},
    "camera": {"K": list, "T_world_camera": list, "width": int, "height": int},
}


class CalibrationError(InputError):
    """A calibration file is missing, malformed, stale or of the wrong kind; names file and field."""


@dataclass
class Calibration:
    kind: str
    unit: str
    values: dict
    figures: dict = field(default_factory=dict)
    date: str = field(default_factory=lambda: _dt.datetime.now().isoformat(timespec="seconds"))
    schema_version: int = SCHEMA_VERSION

    def save(self, path: Path) -> Path:
        check_values(self.kind, self.values, str(path))
        doc = {"calibration": {"schema_version": self.schema_version, "kind": self.kind, "unit": self.unit,
                               "date": self.date},
               "values": self.values, "figures": self.figures}
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".toml.tmp")
        tmp.write_text(f"# dagrd {self.kind} calibration of unit {self.unit!r}\n" + tomli_w.dumps(doc))
        tmp.replace(path)
        return path


def file_name(kind: str, unit: str) -> str:
    return f"{kind}-{unit}.toml"


def check_values(kind: str, values: dict, where: str) -> None:
    if kind not in FIELDS:
        raise CalibrationError(f"{where}: kind {kind!r} is not one of {', '.join(KINDS)}")
    for name, typ in FIELDS[kind].items():
        if name not in values:
            raise CalibrationError(f"{where}: [values] {name} is missing")
        v = values[name]
        if isinstance(v, bool) or not isinstance(v, typ):
            raise CalibrationError(f"{where}: [values] {name} = {v!r} has the wrong type")


def read_toml(path, error: type[Exception], missing: str) -> dict:
    """A TOML file's document, or ``error`` naming the file (``missing`` says what to do if absent)."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {missing}")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise error(f"{path}: not valid TOML ({e})") from None


def load(path: Path, kind: str, unit: str | None = None, *, make: str | None = None) -> Calibration:
    """Read and check one file; ``unit`` is the id the lab config expects (None: any); ``make``
    is the command that writes it, for the error when it is missing."""
    path = Path(path)
    doc = read_toml(path, CalibrationError, f"calibration file not found (run `{make or f'dagrd calibrate {kind}'}`)")
    head = doc.get("calibration")
    if not isinstance(head, dict):
        raise CalibrationError(f"{path}: no [calibration] header")
    for name in ("schema_version", "kind", "unit", "date"):
        if name not in head:
            raise CalibrationError(f"{path}: [calibration] {name} is missing")
    if head["schema_version"] != SCHEMA_VERSION:
        raise CalibrationError(f"{path}: [calibration] schema_version {head['schema_version']!r} is not "
                               f"{SCHEMA_VERSION}; recalibrate")
    if head["kind"] != kind:
        raise CalibrationError(f"{path}: [calibration] kind is {head['kind']!r}, expected {kind!r}")
    if unit is not None and str(head["unit"]) != unit:
        raise CalibrationError(f"{path}: [calibration] unit is {head['unit']!r} but the lab config names unit "
                               f"{unit!r} (stale file: calibrate this unit)")
    values = doc.get("values")
    if not isinstance(values, dict):
        raise CalibrationError(f"{path}: no [values] table")
    check_values(kind, values, str(path))
    return Calibration(kind, str(head["unit"]), values, doc.get("figures", {}), str(head["date"]),
                       head["schema_version"])
