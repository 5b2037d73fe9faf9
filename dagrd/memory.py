"""Visual memory: what the single pre-perturbation view leaves the tactile stage with."""

from __future__ import annotations

import json
from dataclasses import astuple, dataclass, field
from functools import cached_property

import numpy as np

from .geometry import RememberedGeometry
from .probe_model import ProbeModel
from .symmetry import SymmetryAxis, detect_symmetry, turn_to_reference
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
    capture_points: np.ndarray | None = None  # the full-resolution cloud in O, for saving

    def save(self, path, **meta) -> None:
        """One .npz: the captured cloud in O (P_O and its height map rebuild from it exactly),
        G_O*, O, the table height, the finger model, and JSON metadata (cameras, instruction)."""
        if self.capture_points is None:
            raise ValueError("visual memory: no capture cloud to save (built without one)")
        np.savez_compressed(
            path, capture_points=self.capture_points, task_grasp=np.array(astuple(self.task_grasp)),
            origin_xy=np.array(self.origin_xy), table_z=np.array(self.table_z),
            finger=np.array(astuple(self.finger)), meta=np.array(json.dumps(meta)))

    @classmethod
    def load(cls, path) -> tuple["VisualMemory", dict]:
        try:
            z = np.load(path)
            pts = z["capture_points"]
            mem = cls(RememberedGeometry.from_points(pts), Grasp(*map(float, z["task_grasp"])),
                      tuple(map(float, z["origin_xy"])), float(z["table_z"]),
                      FingerGeometry(*map(float, z["finger"])), pts)
            return mem, json.loads(str(z["meta"]))
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"{path}: not a saved visual memory ({e})") from e

    @property
    def height(self) -> float:
        """The remembered object's top above the table (m)."""
        return float(self.geometry.points[:, 2].max())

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

    @cached_property
    def symmetry(self) -> SymmetryAxis | None:
        """The seen shape's vertical symmetry axis, if it has one (see :mod:`dagrd.symmetry`)."""
        pts = self.capture_points if self.capture_points is not None else self.geometry.points
        return detect_symmetry(pts)

    def grasp_poses(self, poses: np.ndarray) -> np.ndarray:
        """The poses to induce task grasps from: for a symmetric shape, each turned about its
        axis so that its task grasp faces the stale one (the same object, the same observations),
        so that hypotheses differing only by a turn agree on the grasp."""
        if self.symmetry is None:
            return poses
        g = self.stale_grasp
        return turn_to_reference(poses, self.symmetry, (self.task_grasp.x, self.task_grasp.y), (g.x, g.y))


def memory_from_capture(points: np.ndarray, table_z: float, task_grasp_world: Grasp,
                        finger: FingerGeometry | None = None) -> VisualMemory:
    """The visual memory of a segmented capture: O at the footprint centroid on the table, axes
    parallel to the world, P_O the cloud in O, G_O* the task grasp in O."""
    rel = points - [0.0, 0.0, table_z]
    cells = np.unique(np.floor(rel[:, :2] / 0.002).astype(np.int64), axis=0)
    origin = (cells.mean(axis=0) + 0.5) * 0.002  # area centroid of the seen footprint
    nominal = np.array([origin[0], origin[1], 0.0])
    in_o = rel - [origin[0], origin[1], 0.0]
    geometry = RememberedGeometry.from_points(in_o)
    g_obj = task_grasp_world.in_object(nominal, table_z)
    return VisualMemory(geometry, g_obj, (float(origin[0]), float(origin[1])), table_z,
                        finger or FingerGeometry(), in_o)
