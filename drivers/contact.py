"""Contact detection on raw signals, shared by the real sensors and the twin.

FSR pads on the fingers' outer faces sense lateral contacts; the wrist wrench's Fz senses
vertical ones. Each channel has a trigger and a lower release threshold (hysteresis) above the
baseline taken by ``tare()`` before every probe, so noise at rest cannot chatter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .interfaces import FSRSample, Wrench


@dataclass(frozen=True)
class ContactThresholds:
    fsr_trigger_counts: float = 60.0  # ADC counts above the tared baseline
    fsr_release_counts: float = 30.0
    fz_trigger_n: float = 3.0  # |Fz - tared Fz| (N)
    fz_release_n: float = 1.5

    def __post_init__(self):
        for name in ("fsr", "fz"):
            unit = "counts" if name == "fsr" else "n"
            trig = getattr(self, f"{name}_trigger_{unit}")
            rel = getattr(self, f"{name}_release_{unit}")
            if not 0 < rel < trig:
                raise ValueError(f"{name}_release_{unit}: need 0 < release < trigger, got {rel} and {trig}")


@dataclass(frozen=True)
class ContactEvent:
    t: float
    source: str  # "fsr0", "fsr1", ... or "ft"
    kind: str  # "lateral" (an FSR pad) or "vertical" (the wrist Fz)
    value: float  # how far above the baseline the signal was when it triggered


class ContactDetector:
    def __init__(self, thresholds: ContactThresholds | None = None):
        self.thresholds = thresholds or ContactThresholds()
        self._fsr_base: tuple[float, ...] | None = None
        self._fz_base: float | None = None
        self._fsr_on: list[bool] = []
        self._fz_on = False

    def tare(self, fsr: FSRSample | None = None, wrench: Wrench | None = None) -> None:
        """Take the current readings as the no-contact baseline (before every probe)."""
        if fsr is not None:
            self._fsr_base = tuple(float(c) for c in fsr.counts)
            self._fsr_on = [False] * len(fsr.counts)
        if wrench is not None:
            self._fz_base = float(wrench.force[2])
            self._fz_on = False

    @property
    def in_contact(self) -> bool:
        return self._fz_on or any(self._fsr_on)

    def update_fsr(self, sample: FSRSample) -> ContactEvent | None:
        """Feed one FSR sample; returns an event on a channel's rising edge."""
        if self._fsr_base is None:
            raise RuntimeError("contact detector: tare() the FSR channels before feeding samples")
        if len(sample.counts) != len(self._fsr_base):
            raise ValueError(f"FSR sample: {len(sample.counts)} channels, tared with {len(self._fsr_base)}")
        th = self.thresholds
        event = None
        for k, (c, b) in enumerate(zip(sample.counts, self._fsr_base)):
            v = c - b
            if not self._fsr_on[k] and v >= th.fsr_trigger_counts:
                self._fsr_on[k] = True
                event = event or ContactEvent(sample.t_host_s, f"fsr{k}", "lateral", float(v))
            elif self._fsr_on[k] and v < th.fsr_release_counts:
                self._fsr_on[k] = False
        return event

    def update_wrench(self, wrench: Wrench) -> ContactEvent | None:
        """Feed one wrench sample; returns an event when |dFz| rises past the trigger."""
        if self._fz_base is None:
            raise RuntimeError("contact detector: tare() the wrench before feeding samples")
        v = abs(wrench.force[2] - self._fz_base)
        if not self._fz_on and v >= self.thresholds.fz_trigger_n:
            self._fz_on = True
            return ContactEvent(wrench.t, "ft", "vertical", float(v))
        if self._fz_on and v < self.thresholds.fz_release_n:
            self._fz_on = False
        return None

    # ----- runs of samples at once ---------------------------------------------------------
    # What update_fsr / update_wrench do over a run of samples, for a caller that has them as
    # arrays (the twin's coasted stretches: hundreds of samples a stretch, where a call per
    # sample is most of the time): the same states, the same event, found with numpy.

    def update_fsr_run(self, counts: np.ndarray, times) -> tuple[int | None, ContactEvent | None]:
        """Feed FSR samples ``counts (n, channels)`` taken at ``times`` (host clock) until one
        raises an event: returns its index and the event, or (None, None) with all fed."""
        if self._fsr_base is None:
            raise RuntimeError("contact detector: tare() the FSR channels before feeding samples")
        counts = np.asarray(counts)
        if counts.ndim != 2 or counts.shape[1] != len(self._fsr_base):
            raise ValueError(f"FSR run: shape {counts.shape}, tared with {len(self._fsr_base)} channels")
        v = counts - np.asarray(self._fsr_base)
        th = self.thresholds
        first = [_first_rise(v[:, k], self._fsr_on[k], th.fsr_trigger_counts, th.fsr_release_counts)
                 for k in range(v.shape[1])]
        i = min((f for f in first if f is not None), default=None)
        end = len(v) if i is None else i + 1
        for k in range(v.shape[1]):
            self._fsr_on[k] = _state_after(v[:end, k], self._fsr_on[k], th.fsr_trigger_counts, th.fsr_release_counts)
        if i is None:
            return None, None
        k = first.index(i)  # the lowest channel rising there, as update_fsr reports it
        return i, ContactEvent(float(times[i]), f"fsr{k}", "lateral", float(v[i, k]))

    def update_wrench_run(self, force: np.ndarray, times) -> tuple[int | None, ContactEvent | None]:
        """``update_fsr_run`` for wrench samples' forces ``(n, 3)``."""
        if self._fz_base is None:
            raise RuntimeError("contact detector: tare() the wrench before feeding samples")
        v = np.abs(np.asarray(force)[:, 2] - self._fz_base)
        th = self.thresholds
        i = _first_rise(v, self._fz_on, th.fz_trigger_n, th.fz_release_n)
        end = len(v) if i is None else i + 1
        self._fz_on = _state_after(v[:end], self._fz_on, th.fz_trigger_n, th.fz_release_n)
        if i is None:
            return None, None
        return i, ContactEvent(float(times[i]), "ft", "vertical", float(v[i]))


def _first_rise(v: np.ndarray, on: bool, trigger: float, release: float) -> int | None:
    """Index of the first rising edge of one channel's hysteresis, starting ``on`` or off."""
    start = 0
    if on:  # a rise needs a release first
        rel = np.flatnonzero(v < release)
        if len(rel) == 0:
            return None
        start = int(rel[0]) + 1
    up = np.flatnonzero(v[start:] >= trigger)
    return start + int(up[0]) if len(up) else None


def _state_after(v: np.ndarray, on: bool, trigger: float, release: float) -> bool:
    """One channel's on/off state after the samples ``v``: set by the last sample that crossed
    a threshold the way that changes it."""
    high, low = v >= trigger, v < release
    last_high = int(np.flatnonzero(high)[-1]) if high.any() else -1
    last_low = int(np.flatnonzero(low)[-1]) if low.any() else -1
    if last_high == last_low == -1:
        return on
    return last_high > last_low
