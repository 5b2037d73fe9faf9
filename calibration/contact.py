"""Contact-threshold calibration of the FSR pads and the wrist Fz, on the device interfaces (the
same procedure for the lab's sensors and the twin's).

FSR: record the untouched baseline per channel (mean, noise), then a set of presses per pad;
the trigger sits between the noise band and the weakest press (geometrically halfway), the
release at half the trigger (hysteresis); a fresh recording at rest and fresh presses validate
it (false triggers, missed presses). FT: the bias and noise per axis at rest, the Fz trigger
from the noise, validated the same way with downward presses.

A *presser* makes the presses: ``start(channel)`` begins one and ``done()`` says when it is
over (a robot pressing a fixture, or an operator prompted to press by hand); the procedure
keeps reading the stream meanwhile, so it works where reading is what advances time (the twin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drivers.contact import ContactDetector, ContactThresholds
from drivers.interfaces import DeviceError

from .files import Calibration

NOISE_K = 6.0  # the noise band is this many standard deviations above the baseline


class CalibrationFailed(DeviceError):
    """The recordings cannot support a threshold (presses too weak, no samples); says which."""


def record(stream, seconds: float, rate_hz: float) -> list:
    """The samples of ``seconds`` of a stream (read until that many samples at its rate)."""
    out = []
    want = max(1, int(seconds * rate_hz))
    misses = 0
    while len(out) < want:
        s = stream.read(0.5)
        if s is None:
            misses += 1
            if misses > 4:
                raise CalibrationFailed(f"calibration: {getattr(stream, 'name', stream)} sent nothing for 2 s")
            continue
        out.append(s)
    return out


def _values(samples, kind: str) -> np.ndarray:
    if kind == "fsr":
        return np.array([s.counts for s in samples], float)
    return np.array([[*s.force, *s.torque] for s in samples], float)


def _presses(stream, presser, channels, repeats: int) -> list[tuple[int, list]]:
    """Each press's samples, per channel; ``stream.discard_pending`` first so a press starts now."""
    out = []
    for _ in range(repeats):
        for ch in channels:
            stream.discard_pending()
            presser.start(ch)
            got = []
            while not presser.done():
                s = stream.read(0.05)
                if s is not None:
                    got.append(s)
            if not got:
                raise CalibrationFailed(f"calibration: no samples during press {len(out) + 1}")
            out.append((ch, got))
    return out


@dataclass
class FSRReport:
    baseline: list[float]
    noise: list[float]
    press_peaks: list[list[float]]  # per channel, above the baseline
    trigger: float
    release: float
    false_triggers: int = 0
    rest_seconds: float = 0.0
    detected: int = 0
    validation_presses: int = 0
    lines: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.false_triggers == 0 and self.detected == self.validation_presses


def _detects(th: ContactThresholds, rest_sample, samples, kind: str) -> bool:
    """Whether a detector tared at rest fires during these samples."""
    det = ContactDetector(th)
    if kind == "fsr":
        det.tare(fsr=rest_sample)
        return any(det.update_fsr(s) is not None for s in samples)
    det.tare(wrench=rest_sample)
    return any(det.update_wrench(s) is not None for s in samples)


def _false_triggers(samples, detector: ContactDetector, feed) -> int:
    n = 0
    for s in samples:
        n += feed(detector, s) is not None
    return n


def calibrate_fsr(fsr, presser, *, unit: str, channels: int = 2, rate_hz: float = 250.0, rest_s: float = 3.0,
                  presses: int = 3, validate_rest_s: float = 5.0, validate_presses: int = 2) -> tuple[Calibration, FSRReport]:
    fsr.discard_pending()
    rest = _values(record(fsr, rest_s, rate_hz), "fsr")
    base, noise = rest.mean(axis=0), rest.std(axis=0)
    chans = list(range(channels))
    peaks = [[] for _ in chans]
    for ch, got in _presses(fsr, presser, chans, presses):
        peaks[ch].append(float(_values(got, "fsr")[:, ch].max() - base[ch]))
    band = NOISE_K * max(float(noise.max()), 1.0)  # integer counts: at least one count of noise
    weakest = min(min(p) for p in peaks)
    if weakest <= 2 * band:
        raise CalibrationFailed(f"calibration: the weakest FSR press peaked {weakest:.0f} counts above the baseline, "
                                f"too close to the noise band ({band:.0f}); press harder or check the pads")
    trigger = math.sqrt(band * weakest)
    release = max(trigger / 2, band)
    th = ContactThresholds(trigger, release)
    # Validation on fresh recordings.
    det = ContactDetector(th)
    fsr.discard_pending()
    calm = record(fsr, validate_rest_s, rate_hz)
    det.tare(fsr=calm[0])
    false = _false_triggers(calm[1:], det, ContactDetector.update_fsr)
    vpress = _presses(fsr, presser, chans, validate_presses)
    detected = sum(_detects(th, calm[-1], got, "fsr") for _, got in vpress)
    report = FSRReport(base.round(2).tolist(), noise.round(3).tolist(), [[round(x, 1) for x in p] for p in peaks],
                       round(trigger, 2), round(release, 2), false, validate_rest_s, detected, len(vpress))
    report.lines = [
        f"FSR baseline {', '.join(f'{b:.1f}' for b in base)} counts, noise (std) {', '.join(f'{n:.2f}' for n in noise)}",
        "press peaks above baseline: " + "; ".join(f"ch{k} {min(p):.0f}..{max(p):.0f}" for k, p in enumerate(peaks)),
        f"trigger {trigger:.1f} counts, release {release:.1f} counts (noise band {band:.1f})",
        f"validation: {false} false triggers in {validate_rest_s:g} s at rest; {detected} of {len(vpress)} presses detected",
    ]
    values = {"trigger_counts": report.trigger, "release_counts": report.release, "baseline_counts": report.baseline,
              "noise_counts": report.noise}
    figures = {"rest_s": rest_s, "rest_samples": len(rest), "press_peaks": report.press_peaks, "noise_band": round(band, 2),
               "false_triggers": false, "validation_rest_s": validate_rest_s, "presses_detected": detected,
               "validation_presses": len(vpress)}
    return Calibration("fsr", unit, values, figures), report


@dataclass
class FTReport:
    bias: list[float]
    noise: list[float]
    trigger: float
    release: float
    false_triggers: int
    detected: int
    validation_presses: int
    lines: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.false_triggers == 0 and self.detected == self.validation_presses


def calibrate_ft(wrench, presser, *, unit: str, rate_hz: float = 100.0, rest_s: float = 3.0,
                 validate_rest_s: float = 5.0, validate_presses: int = 2, floor_n: float = 1.5) -> tuple[Calibration, FTReport]:
    """Bias and noise at rest; Fz trigger at the noise band, but at least ``floor_n`` (the
    gripper's inertia loads the wrist by about 0.5 N when a probe accelerates), release at half."""
    wrench.discard_pending()
    rest = _values(record(wrench, rest_s, rate_hz), "ft")
    bias, noise = rest.mean(axis=0), rest.std(axis=0)
    trigger = max(NOISE_K * float(noise[2]), floor_n)
    release = trigger / 2
    th = ContactThresholds(fz_trigger_n=trigger, fz_release_n=release)
    wrench.discard_pending()
    calm = record(wrench, validate_rest_s, rate_hz)
    det = ContactDetector(th)
    det.tare(wrench=calm[0])
    false = _false_triggers(calm[1:], det, ContactDetector.update_wrench)
    vpress = _presses(wrench, presser, [2], validate_presses)
    detected = sum(_detects(th, calm[-1], got, "ft") for _, got in vpress)
    report = FTReport(bias.round(4).tolist(), noise.round(5).tolist(), round(trigger, 3), round(release, 3), false,
                      detected, len(vpress))
    report.lines = [
        "FT bias Fx Fy Fz " + " ".join(f"{b:+.3f}" for b in bias[:3]) + " N, Mx My Mz "
        + " ".join(f"{b:+.4f}" for b in bias[3:]) + " N m",
        "noise (std) " + " ".join(f"{n:.3f}" for n in noise[:3]) + " N, " + " ".join(f"{n:.4f}" for n in noise[3:]) + " N m",
        f"Fz trigger {trigger:.2f} N, release {release:.2f} N (the detector tares before every probe)",
        f"validation: {false} false triggers in {validate_rest_s:g} s at rest; {detected} of {len(vpress)} presses detected",
    ]
    values = {"fz_trigger_n": report.trigger, "fz_release_n": report.release, "bias": report.bias, "noise": report.noise}
    figures = {"rest_s": rest_s, "rest_samples": len(rest), "false_triggers": false, "validation_rest_s": validate_rest_s,
               "presses_detected": detected, "validation_presses": len(vpress)}
    return Calibration("ft", unit, values, figures), report
