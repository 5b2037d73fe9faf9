"""What a twin episode's world is made of besides the object: the realism profile's draw for the
episode (``--realism``) and, with ``--calibration DIR``, the lab's own FSR and FT300 units (their
measured baselines, noise and contact thresholds) in place of the twin's defaults."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from calibration.files import CalibrationError, load
from drivers.contact import ContactThresholds
from sim_twin.realism import Draw, Profile, draw, load_profile
from sim_twin.sensors import PadModel, WrenchNoise
from sim_twin.world import TwinConfig


@functools.lru_cache(maxsize=8)
def profile(name: str, path: str | None, factors: tuple[str, ...]) -> Profile:
    p = load_profile(name, path)
    return p.only(factors) if factors else p


def _one(directory: Path, kind: str) -> Path:
    found = sorted(directory.glob(f"{kind}-*.toml"))
    if not found:
        raise CalibrationError(f"--calibration: {directory} has no {kind}-<unit>.toml (run `dagrd calibrate {kind}`)")
    if len(found) > 1:
        raise CalibrationError(f"--calibration: {directory} has {len(found)} {kind} files "
                               f"({', '.join(f.name for f in found)}); keep the one unit's the twin should rehearse")
    return found[0]


@functools.lru_cache(maxsize=4)
def calibrated(directory: str) -> tuple[TwinConfig, ContactThresholds, dict]:
    """The twin's sensors and the executor's thresholds from a lab's calibration files, and
    what was used (for the log)."""
    d = Path(directory)
    if not d.is_dir():
        raise CalibrationError(f"--calibration: {d} is not a directory")
    fsr_path, ft_path = _one(d, "fsr"), _one(d, "ft")
    fsr, ft = load(fsr_path, "fsr").values, load(ft_path, "ft").values
    base, noise = fsr["baseline_counts"], fsr["noise_counts"]
    if len(base) != 2 or len(noise) != 2:
        raise CalibrationError(f"{fsr_path}: [values] baseline_counts and noise_counts need one value per pad (2)")
    if len(ft["bias"]) != 6 or len(ft["noise"]) != 6:
        raise CalibrationError(f"{ft_path}: [values] bias and noise need 6 values (Fx Fy Fz Mx My Mz)")
    default = TwinConfig()
    pads = tuple(PadModel(default.fsr.f_scale_n, float(b), max(float(n), 0.5)) for b, n in zip(base, noise))
    bias, sd = np.asarray(ft["bias"], float), np.asarray(ft["noise"], float)
    wrench = WrenchNoise(tuple(bias[:3]), tuple(bias[3:]), tuple(sd[:3]), tuple(sd[3:]))
    th = ContactThresholds(float(fsr["trigger_counts"]), float(fsr["release_counts"]), float(ft["fz_trigger_n"]),
                           float(ft["fz_release_n"]))
    used = {"dir": str(d), "fsr": fsr_path.name, "ft": ft_path.name, "fsr_trigger_counts": th.fsr_trigger_counts,
            "fz_trigger_n": th.fz_trigger_n}
    return TwinConfig(fsr_pads=pads, wrench=wrench, calibrated=True), th, used


def episode_world(spec, episode: int) -> tuple[TwinConfig, Draw, ContactThresholds | None, dict | None]:
    """The twin config, the realism draw, the contact thresholds (None: the defaults) and the
    calibration used, for ``spec``'s episode."""
    r = draw(profile(spec.realism, spec.realism_file, tuple(spec.realism_factors)), *spec.draw_key(episode))
    if spec.calibration is None:
        return TwinConfig(), r, None, None
    cfg, th, used = calibrated(spec.calibration)
    return cfg, r, th, used
