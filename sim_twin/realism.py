"""Realism profiles: what the lab's world does that the nominal twin leaves out, drawn per
episode from the ranges in a TOML file (``profiles/lab.toml`` is the built-in ``lab``).

A draw is seeded by its key (a trial's seed, object and episode), so every method meets the
same world and every object and episode its own, and each factor draws
from its own stream, so a profile restricted to some factors (the sensitivity table) draws those
exactly as the whole profile does. The draw acts only through the twin's devices and physics
(``TwinWorld`` applies it): the planner never sees it; the episode's record keeps it under
``realism`` for the report.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from drivers.errors import InputError

PROFILE_DIR = Path(__file__).parent / "profiles"
FACTORS = ("object", "shape", "camera", "fsr", "ft", "gripper", "latency", "inertia")

# Per factor: its keys and what each holds ("range": a number or [low, high] to draw from;
# "interval": [low, high] as it is; "bool";
# "names": a list of strings; "by_name": a table of ranges keyed by the names).
SCHEMA: dict[str, dict[str, str]] = {
    "object": {"mass_factor": "range", "materials": "names", "pad_friction": "by_name", "table_friction": "by_name"},
    "shape": {"scan_error_m": "range", "scan_wavelength_m": "range", "edge_rounding_m": "range"},
    "camera": {"registration_translation_m": "range", "registration_rotation_deg": "range",
               "depth_noise_at_0_8_m": "range", "hole_fraction": "range", "edge_step_m": "range",
               "edge_hole_probability": "range", "flying_pixel_probability": "range"},
    "fsr": {"scale_factor": "range", "rest_counts": "range", "noise_counts": "range",
            "drift_counts_per_s": "range", "relax_s": "range"},
    "ft": {"bias_force_n": "range", "bias_torque_nm": "range", "drift_force_n_per_s": "range",
           "noise_force_n": "range", "noise_torque_nm": "range"},
    "gripper": {"speed_range_m_s": "interval", "force_range_n": "interval", "force_gain": "range"},
    "latency": {"fsr_batch_s": "range", "ft_batch_s": "range", "fsr_delay_s": "range", "ft_delay_s": "range"},
    "inertia": {"enabled": "bool"},
}


class RealismError(InputError):
    """A realism profile that cannot be used; names the file and the field."""


@dataclass(frozen=True)
class Profile:
    name: str
    factors: dict  # factor -> its table, checked against SCHEMA
    source: str

    def only(self, names) -> "Profile":
        """The profile with only ``names`` of its factors (the others nominal)."""
        names = tuple(names)
        bad = [n for n in names if n not in FACTORS]
        if bad:
            raise RealismError(f"--realism-factors: unknown {', '.join(bad)}; choose from {', '.join(FACTORS)}")
        missing = [n for n in names if n not in self.factors]
        if missing:
            raise RealismError(f"--realism-factors: profile {self.name!r} ({self.source}) has no "
                               f"[{'], ['.join(missing)}] table")
        return Profile(f"{self.name}:{'+'.join(names)}", {n: self.factors[n] for n in names}, self.source)


NOMINAL = Profile("nominal", {}, "built in")


def _check_range(v, where: str) -> None:
    ok = (isinstance(v, (int, float)) and not isinstance(v, bool)) or (
        isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
        and v[0] <= v[1])
    if not ok:
        raise RealismError(f"{where} = {v!r}: need a number or [low, high] with low <= high")


def check_profile(doc: dict, source: str) -> dict:
    for factor, table in doc.items():
        if factor not in SCHEMA:
            raise RealismError(f"{source}: [{factor}] is not a realism factor; known: {', '.join(FACTORS)}")
        if not isinstance(table, dict):
            raise RealismError(f"{source}: [{factor}] must be a table")
        for key, kind in SCHEMA[factor].items():
            where = f"{source}: [{factor}] {key}"
            if key not in table:
                raise RealismError(f"{where} is missing")
            v = table[key]
            if kind == "range":
                _check_range(v, where)
            elif kind == "interval":
                if not isinstance(v, list):
                    raise RealismError(f"{where} = {v!r}: need [low, high]")
                _check_range(v, where)
            elif kind == "bool" and not isinstance(v, bool):
                raise RealismError(f"{where} = {v!r}: need true or false")
            elif kind == "names" and not (isinstance(v, list) and v and all(isinstance(x, str) for x in v)):
                raise RealismError(f"{where} = {v!r}: need a non-empty list of names")
            elif kind == "by_name":
                if not isinstance(v, dict):
                    raise RealismError(f"{where}: need a table keyed by {', '.join(table.get('materials', []))}")
                for name in table["materials"]:
                    if name not in v:
                        raise RealismError(f"{where}.{name} is missing")
                    _check_range(v[name], f"{where}.{name}")
        unknown = set(table) - set(SCHEMA[factor])
        if unknown:
            raise RealismError(f"{source}: [{factor}] {', '.join(sorted(unknown))}: unknown field")
    return doc


def load_profile(name: str = "nominal", path: str | Path | None = None) -> Profile:
    """``nominal``, ``lab`` (built in), or the profile in ``path`` (--realism-file)."""
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise RealismError(f"--realism-file: {p}: no such file")
        try:
            doc = tomllib.loads(p.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise RealismError(f"--realism-file: {p}: not valid TOML ({e})") from None
        return Profile(p.stem, check_profile(doc, str(p)), str(p))
    if name == "nominal":
        return NOMINAL
    p = PROFILE_DIR / f"{name}.toml"
    if not p.is_file():
        known = ["nominal", *sorted(f.stem for f in PROFILE_DIR.glob("*.toml"))]
        raise RealismError(f"--realism: unknown profile {name!r}; choose {', '.join(known)} or give --realism-file")
    return Profile(name, check_profile(tomllib.loads(p.read_text()), f"profile {name}"), f"built in ({p.name})")


# ----- one episode's draw ---------------------------------------------------------------------
@dataclass(frozen=True)
class ObjectDraw:
    material: str
    mass_factor: float
    pad_friction: float
    table_friction: float


@dataclass(frozen=True)
class ShapeDraw:
    amplitude_m: float
    wavelength_m: float
    edge_rounding_m: float
    waves: tuple  # ((kx, ky, kz, phase), ...): the smooth error field's plane waves


@dataclass(frozen=True)
class CameraDraw:
    registration: tuple  # (dx, dy, dz, rx, ry, rz): the reported pose's error (m, rad)
    depth_noise_at_0_8_m: float
    hole_fraction: float
    edge_step_m: float
    edge_hole_probability: float
    flying_pixel_probability: float
    seed: int


@dataclass(frozen=True)
class PadDraw:
    scale_factor: float
    rest_counts: float
    noise_counts: float
    drift_counts_per_s: float
    relax_s: float


@dataclass(frozen=True)
class FTDraw:
    bias_force: tuple
    bias_torque: tuple
    drift_force_n_per_s: tuple
    noise_force_n: float
    noise_torque_nm: float


@dataclass(frozen=True)
class GripperDraw:
    speed_range_m_s: tuple
    force_range_n: tuple
    force_gain: float


@dataclass(frozen=True)
class LatencyDraw:
    fsr_batch_s: float
    ft_batch_s: float
    fsr_delay_s: float
    ft_delay_s: float


@dataclass(frozen=True)
class Draw:
    """One episode's world. A factor that is None is nominal."""

    profile: str = "nominal"
    object: ObjectDraw | None = None
    shape: ShapeDraw | None = None
    cameras: tuple[CameraDraw, ...] | None = None
    fsr: tuple[PadDraw, ...] | None = None
    ft: FTDraw | None = None
    gripper: GripperDraw | None = None
    latency: LatencyDraw | None = None
    inertia: bool = False
    factors: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict:
        """For the episode's record: rounded, JSON-friendly."""
        def clean(v):
            if isinstance(v, float):
                return round(v, 6)
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            return v
        d = asdict(self)
        if d["shape"]:
            d["shape"].pop("waves")
        return clean({k: v for k, v in d.items() if v not in (None, False, ())} | {"profile": self.profile})


def _u(rng: np.random.Generator, v) -> float:
    return float(rng.uniform(v[0], v[1])) if isinstance(v, list) else float(v)


def _stream(key: tuple[int, ...], factor: str) -> np.random.Generator:
    return np.random.default_rng([*key, 17, FACTORS.index(factor)])


def draw(profile: Profile, *key: int, cameras: int = 2, pads: int = 2) -> Draw:
    """The episode's world under ``profile``, from the integers ``key`` that name the episode."""
    f = profile.factors
    out: dict = {"profile": profile.name, "factors": tuple(k for k in FACTORS if k in f)}
    if "object" in f:
        t, r = f["object"], _stream(key, "object")
        mat = t["materials"][int(r.integers(len(t["materials"])))]
        out["object"] = ObjectDraw(mat, _u(r, t["mass_factor"]), _u(r, t["pad_friction"][mat]),
                                   _u(r, t["table_friction"][mat]))
    if "shape" in f:
        t, r = f["shape"], _stream(key, "shape")
        amp, lam = _u(r, t["scan_error_m"]), _u(r, t["scan_wavelength_m"])
        dirs = r.normal(size=(4, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        waves = tuple((*(2 * math.pi / lam * d), float(r.uniform(0, 2 * math.pi))) for d in dirs)
        out["shape"] = ShapeDraw(amp, lam, _u(r, t["edge_rounding_m"]), tuple(tuple(map(float, w)) for w in waves))
    if "camera" in f:
        t, r = f["camera"], _stream(key, "camera")
        cams = []
        for _ in range(cameras):
            # the profile gives the error's size (RMS): per axis that is size / sqrt(3)
            st = _u(r, t["registration_translation_m"]) / math.sqrt(3)
            sr = math.radians(_u(r, t["registration_rotation_deg"])) / math.sqrt(3)
            reg = (*r.normal(0, st, 3), *r.normal(0, sr, 3))
            cams.append(CameraDraw(tuple(map(float, reg)), _u(r, t["depth_noise_at_0_8_m"]), _u(r, t["hole_fraction"]),
                                   _u(r, t["edge_step_m"]), _u(r, t["edge_hole_probability"]),
                                   _u(r, t["flying_pixel_probability"]), int(r.integers(2**31))))
        out["cameras"] = tuple(cams)
    if "fsr" in f:
        t, r = f["fsr"], _stream(key, "fsr")
        out["fsr"] = tuple(PadDraw(*(_u(r, t[k]) for k in ("scale_factor", "rest_counts", "noise_counts",
                                                             "drift_counts_per_s", "relax_s"))) for _ in range(pads))
    if "ft" in f:
        t, r = f["ft"], _stream(key, "ft")
        out["ft"] = FTDraw(tuple(map(float, r.normal(0, _u(r, t["bias_force_n"]), 3))),
                           tuple(map(float, r.normal(0, _u(r, t["bias_torque_nm"]), 3))),
                           tuple(_u(r, t["drift_force_n_per_s"]) for _ in range(3)),
                           _u(r, t["noise_force_n"]), _u(r, t["noise_torque_nm"]))
    if "gripper" in f:
        t, r = f["gripper"], _stream(key, "gripper")
        out["gripper"] = GripperDraw(tuple(map(float, t["speed_range_m_s"])), tuple(map(float, t["force_range_n"])),
                                     _u(r, t["force_gain"]))
    if "latency" in f:
        t, r = f["latency"], _stream(key, "latency")
        out["latency"] = LatencyDraw(*(_u(r, t[k]) for k in ("fsr_batch_s", "ft_batch_s", "fsr_delay_s", "ft_delay_s")))
    if "inertia" in f:
        out["inertia"] = bool(f["inertia"]["enabled"])
    return Draw(**out)
