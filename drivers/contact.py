"""Contact detection on raw signals, shared by the real sensors and the twin.

FSR pads on the fingers' outer faces sense lateral contacts; the wrist wrench's Fz senses
vertical ones. Each channel has a trigger and a lower release threshold (hysteresis) above the
baseline taken by ``tare()`` before every probe, so noise at rest cannot chatter.
"""

from __future__ import annotations

from dataclasses import dataclass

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
