"""Rotational symmetry of the remembered shape about a vertical axis, and what it means for
grasps.

A torus (or a disc, a can) turned about its own axis is the same object: touch cannot tell those
poses apart, and a grasp is as good at every turn. Left alone, the belief stays spread over
yaw, every hypothesis induces the task grasp at a different place on the ring, no grasp ever
covers most of them, and the policy probes to its budget. So hypotheses are compared in grasp
space modulo the turn: each pose is replaced by its turned twin whose task grasp faces a fixed
reference (the stale grasp), which changes no geometry and so no observation.

A cube is the same object after a quarter turn: its hypotheses are compared modulo that turn
(each turned to the equivalent whose yaw is nearest the capture's). Two-fold symmetry is not
looked for: inside the +-45 deg support no two hypotheses differ by a half turn, and the
gripper is itself symmetric under one.

Detection uses the one view the memory has. The axis is the centre of a least-squares circle
through the footprint's outline (the farthest seen point in each of 36 directions). Continuous:
the outline must be that circle, and each ring of the footprint around the centre must be seen
in (nearly) all directions or in (nearly) none. n-fold (n = 4, 3, 6): the footprint turned by
1/n of a turn must land on itself: its outline within 6 % of the radius of itself on average, and 90 % of
its points within 1.5 mm of a seen point (heights are not compared: the cameras see different
walls from different sides).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

OUTLINE_DIRECTIONS = 36
RING_DIRECTIONS, RING_WIDTH = 24, 0.004  # m
MIN_RADIUS = 0.01  # m: smaller footprints are not judged
# The outline may leave the fitted circle by this much: a square's corners leave it by about
# 20 % of its radius, the twin's 48-section torus by 6 %.
OUTLINE_TOL, OUTLINE_TOL_REL = 0.0025, 0.08
FULL, EMPTY = 0.75, 0.20  # seen-direction fractions of a ring that count as all / none
MAX_PARTIAL_RINGS = 2
FOLDS = (4, 3, 6)  # a hexagon passes as 3-fold first: fewer turns, never a wrong one
FOLD_MATCH, FOLD_TOL = 0.90, 0.0015  # share of turned footprint points landing on it, within (m)
# The outline turned by 1/n of a turn may differ from itself by this much on average, relative to
# its radius (squares turned by a quarter: under 0.04; by a third or a sixth: over 0.15).
FOLD_OUTLINE_TOL = 0.06


@dataclass(frozen=True)
class SymmetryAxis:
    """A vertical axis at ``centre`` (O frame) the seen shape is unchanged by turning about, by
    any angle (``period`` 0) or by multiples of ``period`` (rad)."""

    centre: tuple[float, float]
    radius: float  # of the footprint's outline (m)
    period: float = 0.0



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
    if off.max() <= max(OUTLINE_TOL, OUTLINE_TOL_REL * radius) and _rings_whole(xy, centre, radius):
        return SymmetryAxis((float(centre[0]), float(centre[1])), radius)
    profile = _outline_profile(xy, centre)
    tree = cKDTree(xy)
    # Within FOLD_TOL or twice the cloud's own spacing, whichever is larger (a sparse cloud has
    # gaps that big).
    tol = max(FOLD_TOL, 2 * float(np.median(tree.query(xy, k=2)[0][:, 1])))
    for n in FOLDS:
        shifted = np.roll(profile, OUTLINE_DIRECTIONS // n)
        if np.abs(profile - shifted).mean() > FOLD_OUTLINE_TOL * radius:
            continue
        if _turned_match(xy, tree, centre, 2 * math.pi / n, tol) >= FOLD_MATCH:
            return SymmetryAxis((float(centre[0]), float(centre[1])), radius, 2 * math.pi / n)
    return None


def _outline_profile(xy: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The farthest seen distance from the centre in each of the outline directions."""
    bins, r = _direction_bins(xy, centre, OUTLINE_DIRECTIONS)
    out = np.zeros(OUTLINE_DIRECTIONS)
    np.maximum.at(out, bins, r)
    return out


def _rings_whole(xy: np.ndarray, centre: np.ndarray, radius: float) -> bool:
    """Every ring around the centre is seen all round or not at all (but for a few)."""
    bins, r = _direction_bins(xy, centre, RING_DIRECTIONS)
    n_rings = int(radius / RING_WIDTH)
    ring = (r / RING_WIDTH).astype(int)
    inside = ring < n_rings
    seen = np.zeros((n_rings, RING_DIRECTIONS), bool)
    seen[ring[inside], bins[inside]] = True
    frac = seen.mean(axis=1)
    return np.count_nonzero((frac > EMPTY) & (frac < FULL)) <= MAX_PARTIAL_RINGS


def _turned_match(xy: np.ndarray, tree: cKDTree, centre: np.ndarray, angle: float, tol: float) -> float:
    """Share of the points that, turned, land within ``tol`` of a seen point."""
    c, s = math.cos(angle), math.sin(angle)
    rel = xy - centre
    turned = np.column_stack((c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1])) + centre
    d, _ = tree.query(turned, distance_upper_bound=tol)
    return float(np.mean(d <= tol))


def turn_to_reference(poses: np.ndarray, axis: SymmetryAxis, g_xy: tuple[float, float],
                      reference_xy: tuple[float, float]) -> np.ndarray:
    """Each pose turned about its own symmetry axis to a representative that equivalent poses
    share. Continuous symmetry: the task grasp (``g_xy`` in O) on the ray from the axis towards
    ``reference_xy`` (world; a task grasp on the axis keeps yaw 0, the capture's). n-fold: the
    equivalent yaw nearest the capture's."""
    poses = np.asarray(poses, float)
    c = np.asarray(axis.centre)
    cos, sin = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    ax = poses[:, 0] + cos * c[0] - sin * c[1]  # the axis in the world, per pose
    ay = poses[:, 1] + sin * c[0] + cos * c[1]
    arm = np.asarray(g_xy, float) - c
    if axis.period > 0:
        yaw = poses[:, 2] - axis.period * np.round(poses[:, 2] / axis.period)
    elif math.hypot(*arm) < 0.005:
        yaw = np.zeros(len(poses))
    else:
        yaw = np.arctan2(reference_xy[1] - ay, reference_xy[0] - ax) - math.atan2(arm[1], arm[0])
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.column_stack((ax - (cy * c[0] - sy * c[1]), ay - (sy * c[0] + cy * c[1]), yaw))
