"""Visual memory: what the single pre-perturbation view leaves the tactile stage with."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .geometry import RememberedGeometry
from .probe_model import ProbeModel
from .types import FingerGeometry, Grasp


@dataclass
class VisualMemory:
    """P_O, G_O* and the object frame O (origin at the footprint centroid on the table, axes
    parallel to the world at capture).
    """

    geometry: RememberedGeometry
    task_grasp: Grasp  # G_O*, object frame
    origin_xy: tuple[float, float]  # O in the world at capture
    table_z: float
    finger: FingerGeometry = field(default_factory=FingerGeometry)

    @property
    def nominal_pose(self) -> np.ndarray:
        return np.array([self.origin_xy[0], self.origin_xy[1], 0.0])

    @property
    def stale_grasp(self) -> Grasp:
        """G_W^0: the task grasp where the object was when it was seen."""
        return self.task_grasp.in_world(self.nominal_pose, self.table_z)

    @property
    def approach_z(self) -> float:
        return self.stale_grasp.z + self.finger.approach_height

    @cached_property
    def model(self) -> ProbeModel:
        return ProbeModel(self.geometry, self.table_z, self.finger)
