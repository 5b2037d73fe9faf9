"""Gripper calibration: the position counts this unit reports at its fully open and fully closed
stops (a 2F-140 does not span 0..255), so that counts map to an opening in metres."""

from __future__ import annotations

from dataclasses import dataclass, field

from drivers.robotiq import MAX_WIDTH_M

from .contact import CalibrationFailed
from .files import Calibration


@dataclass
class GripperReport:
    open_counts: int
    closed_counts: int
    max_width_m: float
    lines: list[str] = field(default_factory=list)


def calibrate_gripper(gripper, *, unit: str, max_width_m: float = MAX_WIDTH_M, cycles: int = 2) -> tuple[Calibration, GripperReport]:
    """Drive to raw 0 (open) and 255 (closed) with nothing between the fingers, ``cycles``
    times; the stops must repeat within a count. ``gripper`` is a Robotiq driver (``move_counts``)."""
    gripper.activate()
    opens, closes = [], []
    for _ in range(cycles):
        s = gripper.move_counts(0, speed=0.1, force=20.0)
        opens.append(s.position)
        s = gripper.move_counts(255, speed=0.1, force=20.0)
        if s.object == 2:
            raise CalibrationFailed(f"calibration: {gripper.name} stopped on something while closing at count "
                                    f"{s.position}; clear the fingers")
        closes.append(s.position)
    gripper.move_counts(0, speed=0.1, force=20.0)
    if max(opens) - min(opens) > 1 or max(closes) - min(closes) > 1:
        raise CalibrationFailed(f"calibration: {gripper.name} stops do not repeat (open {opens}, closed {closes})")
    o, c = round(sum(opens) / len(opens)), round(sum(closes) / len(closes))
    if c - o < 100:
        raise CalibrationFailed(f"calibration: {gripper.name} travelled only {c - o} counts (open {o}, closed {c})")
    report = GripperReport(o, c, max_width_m, [
        f"gripper stops: open at {o} counts, closed at {c} counts ({cycles} cycles: open {opens}, closed {closes})",
        f"opening: {max_width_m * 1000:.1f} mm at {o} counts, 0 mm at {c} counts, "
        f"{max_width_m * 1000 / (c - o):.3f} mm per count",
    ])
    cal = Calibration("gripper", unit, {"open_counts": o, "closed_counts": c, "max_width_m": max_width_m},
                      {"open_samples": opens, "closed_samples": closes})
    return cal, report
