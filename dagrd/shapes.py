"""Synthetic test objects built from extruded primitives: a box, an L, a torus ring, a hammer T.

They give the planner exact ground truth without a physics engine: column heights, footprint
outlines at any height, and the partial cloud two cameras in front of the table would see.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .types import Grasp


@dataclass(frozen=True)
class BoxPrim:
    cx: float
    cy: float
    sx: float
    sy: float
    h: float

    def inside(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        return ((np.abs(xy[..., 0] - self.cx) < self.sx / 2 - margin)
                & (np.abs(xy[..., 1] - self.cy) < self.sy / 2 - margin))

    def perimeter(self, step: float) -> tuple[np.ndarray, np.ndarray]:
        """Points on the outline and their outward normals."""
        hx, hy = self.sx / 2, self.sy / 2
        nx, ny = max(2, int(math.ceil(self.sx / step)) + 1), max(2, int(math.ceil(self.sy / step)) + 1)
        xs, ys = np.linspace(-hx, hx, nx), np.linspace(-hy, hy, ny)
        pts = [np.column_stack((xs, np.full(nx, -hy))), np.column_stack((xs, np.full(nx, hy))),
               np.column_stack((np.full(ny, -hx), ys)), np.column_stack((np.full(ny, hx), ys))]
        nrm = [np.tile([0, -1.0], (nx, 1)), np.tile([0, 1.0], (nx, 1)),
               np.tile([-1.0, 0], (ny, 1)), np.tile([1.0, 0], (ny, 1))]
        return np.concatenate(pts) + [self.cx, self.cy], np.concatenate(nrm)

    def shifted(self, dx: float, dy: float) -> "BoxPrim":
        return replace(self, cx=self.cx + dx, cy=self.cy + dy)


@dataclass(frozen=True)
class RingPrim:
    cx: float
    cy: float
    r_in: float
    r_out: float
    h: float

    def inside(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        r = np.hypot(xy[..., 0] - self.cx, xy[..., 1] - self.cy)
        return (r > self.r_in + margin) & (r < self.r_out - margin)

    def perimeter(self, step: float) -> tuple[np.ndarray, np.ndarray]:
        out_p, out_n = [], []
        for r, sign in ((self.r_out, 1.0), (self.r_in, -1.0)):
            a = np.linspace(0, 2 * np.pi, max(8, int(2 * np.pi * r / step)), endpoint=False)
            u = np.column_stack((np.cos(a), np.sin(a)))
            out_p.append(u * r + [self.cx, self.cy])
            out_n.append(sign * u)
        return np.concatenate(out_p), np.concatenate(out_n)

    def shifted(self, dx: float, dy: float) -> "RingPrim":
        return replace(self, cx=self.cx + dx, cy=self.cy + dy)


class _Lookup:
    """Height-map-like view of the analytic column heights (labels are not tracked)."""

    def __init__(self, shape: "Shape"):
        self.shape = shape

    def lookup(self, xy: np.ndarray):
        return self.shape.height_at(xy), np.full(xy.shape[:-1], -1, np.int64)


@dataclass(frozen=True)
class Shape:
    """A union of extruded primitives in its object frame (origin at the footprint centroid)."""

    name: str
    prims: tuple
    task_grasp: Grasp

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        h = np.full(xy.shape[:-1], -np.inf)
        for p in self.prims:
            h = np.where(p.inside(xy), np.maximum(h, p.h), h)
        return h

    @property
    def heightmap(self) -> _Lookup:
        return _Lookup(self)

    def _union_edges(self, z: float, step: float) -> tuple[np.ndarray, np.ndarray]:
        pts, nrm = [], []
        for k, p in enumerate(self.prims):
            if p.h <= z:
                continue
            pp, nn = p.perimeter(step)
            covered = np.zeros(len(pp), bool)
            for j, o in enumerate(self.prims):
                if j != k and o.h > z:
                    covered |= o.inside(pp + 1e-4 * nn) | o.inside(pp, margin=1e-4)
            pts.append(pp[~covered])
            nrm.append(nn[~covered])
        if not pts:
            return np.empty((0, 2)), np.empty((0, 2))
        return np.concatenate(pts), np.concatenate(nrm)

    def outline(self, z: float, step: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
        """Exact outline of the columns taller than ``z``; a point's label is its own index."""
        pts, _ = self._union_edges(z, step)
        return pts, np.arange(len(pts))

    def partial_cloud(self, *, step: float = 0.003, noise: float = 0.0005, seed: int = 0,
                      views=((0.45, -0.55), (-0.45, -0.55))) -> np.ndarray:
        """What two cameras in front of the table see: the tops and the walls facing them."""
        rng = np.random.default_rng(seed)
        xs = np.arange(-0.2, 0.2, step)
        grid = np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
        h = self.height_at(grid)
        tops = np.column_stack((grid[np.isfinite(h)], h[np.isfinite(h)]))
        walls = []
        for p in self.prims:  # the top rims are seen from above, hidden walls or not
            rim, _ = self._union_edges(p.h - 1e-6, step)
            walls.append(np.column_stack((rim, np.full(len(rim), p.h))))
        for z in np.arange(step, max(p.h for p in self.prims), step):
            pp, nn = self._union_edges(z, step)
            seen = np.zeros(len(pp), bool)
            for v in views:
                seen |= nn @ np.asarray(v) > 0.1
            walls.append(np.column_stack((pp[seen], np.full(seen.sum(), z))))
        cloud = np.concatenate([tops, *walls])
        return cloud + rng.normal(0, noise, cloud.shape)


def _centred(name: str, prims: tuple, grasp: Grasp) -> Shape:
    """Shift a shape so its footprint centroid is the object-frame origin."""
    tmp = Shape(name, prims, grasp)
    xs = np.arange(-0.3, 0.3, 0.001)
    grid = np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
    c = grid[np.isfinite(tmp.height_at(grid))].mean(axis=0)
    return Shape(name, tuple(p.shifted(-c[0], -c[1]) for p in prims),
                 replace(grasp, x=grasp.x - c[0], y=grasp.y - c[1]))


SHAPES: dict[str, Shape] = {
    "box": _centred("box", (BoxPrim(0, 0, 0.08, 0.05, 0.04),), Grasp(0.0, 0.0, 0.015, math.pi / 2, 0.09)),
    "l-shape": _centred("l-shape", (BoxPrim(0, 0, 0.14, 0.04, 0.035), BoxPrim(0.05, 0.05, 0.04, 0.06, 0.035)),
                        Grasp(-0.035, 0.0, 0.012, math.pi / 2, 0.08)),
    "torus": _centred("torus", (RingPrim(0, 0, 0.035, 0.06, 0.03),), Grasp(0.0475, 0.0, 0.010, 0.0, 0.065)),
    "hammer-t": _centred("hammer-t", (BoxPrim(0, 0, 0.22, 0.03, 0.03), BoxPrim(0.125, 0, 0.03, 0.11, 0.04)),
                         Grasp(-0.05, 0.0, 0.010, math.pi / 2, 0.07)),
}


def get_shape(name: str) -> Shape:
    try:
        return SHAPES[name]
    except KeyError:
        raise ValueError(f"shape: unknown shape {name!r}; choose one of {', '.join(SHAPES)}") from None
