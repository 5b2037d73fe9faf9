"""Rotational symmetry of the remembered shape about a vertical axis, and what it means for
grasps.

A torus (or a disc, a can) turned about its own axis is the same object: touch cannot tell those
poses apart, and a grasp is as good at every turn. Left alone, the belief stays spread over
yaw, every hypothesis induces the task grasp at a different place on the ring, no grasp ever
covers most of them, and the policy probes to its budget. So hypotheses are compared in grasp
space modulo the turn: each pose is replaced by its turned twin whose task grasp faces a fixed
reference (the stale grasp), which changes no geometry and so no observation.

Detection uses the one view the memory has: the footprint's outline must be a circle (a
least-squares circle fit through the farthest seen point in each of 36 directions) and each
ring of the footprint around that centre must be seen in (nearly) all directions or in
(nearly) none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

OUTLINE_DIRECTIONS = 36
RING_DIRECTIONS, RING_WIDTH = 24, 0.004  # m
MIN_RADIUS = 0.01  # m: smaller footprints are not judged
# The outline may leave the fitted circle by this much: a square's corners leave it by about
# 20 % of its radius, the twin's 48-section torus by 6 %.
OUTLINE_TOL, OUTLINE_TOL_REL = 0.0025, 0.08
FULL, EMPTY = 0.75, 0.20  # seen-direction fractions of a ring that count as all / none
MAX_PARTIAL_RINGS = 2


@dataclass(frozen=True)
class SymmetryAxis:
    """A vertical axis the seen shape is unchanged by turning about, at ``centre`` (O frame)."""

    centre: tuple[float, float]
    radius: float  # of the footprint's outline (m)

    def to_dict(self) -> dict:
        return {"centre": [round(c, 5) for c in self.centre], "radius": round(self.radius, 5)}


def _circle_fit(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic (Kasa) least-squares circle: centre and radius."""
    a = np.column_stack((2 * xy, np.ones(len(xy))))
    sol = np.linalg.lstsq(a, (xy * xy).sum(1), rcond=None)[0]
    c = sol[:2]
    return c, math.sqrt(max(sol[2] + float(c @ c), 0.0))


def _direction_bins(xy: np.ndarray, centre: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    rel = xy - centre
    ang = np.arctan2(rel[:, 1], rel[:, 0])
    return ((ang + math.pi) / (2 * math.pi) * n).astype(int) % n, np.hypot(rel[:, 0], rel[:, 1])


def detect_symmetry(points: np.ndarray) -> SymmetryAxis | None:
    """The vertical symmetry axis of a seen object (points in O, table at z = 0), or None."""
    xy = np.asarray(points, float)[:, :2]
    if len(xy) < 4 * OUTLINE_DIRECTIONS:
        return None
    bins, r = _direction_bins(xy, xy.mean(axis=0), OUTLINE_DIRECTIONS)
    if len(np.unique(bins)) < OUTLINE_DIRECTIONS:  # the centroid is outside the shape
        return None
    order = np.lexsort((r, bins))
    last = np.flatnonzero(np.diff(bins[order], append=OUTLINE_DIRECTIONS))  # farthest per direction
    outline = xy[order[last]]
    centre, radius = _circle_fit(outline)
    if radius < MIN_RADIUS:
        return None
    off = np.abs(np.hypot(*(outline - centre).T) - radius)
    if off.max() > max(OUTLINE_TOL, OUTLINE_TOL_REL * radius):
        return None
    bins, r = _direction_bins(xy, centre, RING_DIRECTIONS)
    n_rings = int(radius / RING_WIDTH)
    ring = (r / RING_WIDTH).astype(int)
    inside = ring < n_rings
    seen = np.zeros((n_rings, RING_DIRECTIONS), bool)
    seen[ring[inside], bins[inside]] = True
    frac = seen.mean(axis=1)
    if np.count_nonzero((frac > EMPTY) & (frac < FULL)) > MAX_PARTIAL_RINGS:
        return None
    return SymmetryAxis((float(centre[0]), float(centre[1])), radius)


def turn_to_reference(poses: np.ndarray, axis: SymmetryAxis, g_xy: tuple[float, float],
                      reference_xy: tuple[float, float]) -> np.ndarray:
    """Each pose turned about its own symmetry axis so that the task grasp (``g_xy`` in O) lies
    on the ray from the axis towards ``reference_xy`` (world); a task grasp on the axis keeps
    the yaw it has at the reference pose (0)."""
    poses = np.asarray(poses, float)
    c = np.asarray(axis.centre)
    cos, sin = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    ax = poses[:, 0] + cos * c[0] - sin * c[1]  # the axis in the world, per pose
    ay = poses[:, 1] + sin * c[0] + cos * c[1]
    arm = np.asarray(g_xy, float) - c
    if math.hypot(*arm) < 0.005:
        yaw = np.zeros(len(poses))
    else:
        yaw = np.arctan2(reference_xy[1] - ay, reference_xy[0] - ax) - math.atan2(arm[1], arm[0])
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.column_stack((ax - (cy * c[0] - sy * c[1]), ay - (sy * c[0] + cy * c[1]), yaw))
