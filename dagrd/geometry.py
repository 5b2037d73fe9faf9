"""Remembered partial geometry P_O in the object frame, and what the belief updates derive from it.

The camera sees the object once, mostly from above: walls facing away are missing, top rims are
there. The updates therefore treat the object as a solid column under its remembered surface
(true for objects resting on a table without overhangs), and compute everything on one height
map: the footprint outline that a horizontal sweep at a given height meets first, and the top
height a descending finger meets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy import ndimage
from scipy.cluster.vq import kmeans2
from scipy.spatial import cKDTree

_EMPTY = -1.0  # below the table: no column


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Mean point per occupied voxel (keeps the cloud's shape, bounds its size)."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    out = np.zeros((counts.size, points.shape[1]))
    np.add.at(out, inv.ravel(), points)
    return out / counts[:, None]


def estimate_normals(points: np.ndarray, k: int = 12) -> np.ndarray:
    """PCA normals over the k nearest neighbours, oriented as seen from above.

    Near-horizontal surfaces get normals pointing up; walls get normals pointing away from the
    cloud's vertical axis through its centroid.
    """
    k = int(min(k, len(points)))
    _, idx = cKDTree(points).query(points, k=k)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("mki,mkj->mij", nb, nb))
    n = vecs[:, :, 0]
    up = np.abs(n[:, 2]) > 0.7
    flip_up = up & (n[:, 2] < 0)
    out = points[:, :2] - points[:, :2].mean(axis=0)
    flip_out = ~up & (np.einsum("mi,mi->m", n[:, :2], out) < 0)
    n[flip_up | flip_out] *= -1.0
    return n


@dataclass
class HeightMap:
    """Max remembered height per grid cell in the object frame (-inf where empty)."""

    origin: np.ndarray  # xy of cell (0, 0)'s lower corner
    cell: float
    height: np.ndarray  # (nx, ny)
    patch: np.ndarray  # (nx, ny) patch label of the highest point, -1 where empty

    def _cells(self, xy: np.ndarray) -> np.ndarray:
        """Flat cell index of object-frame points ``(..., 2)``. The grid has an empty border,
        so clipping an index outside it lands on empty cells."""
        nx, ny = self.height.shape
        i = ((xy[..., 0] - self.origin[0]) * (1.0 / self.cell)).astype(np.int64)
        j = ((xy[..., 1] - self.origin[1]) * (1.0 / self.cell)).astype(np.int64)
        np.clip(i, 0, nx - 1, out=i)
        np.clip(j, 0, ny - 1, out=j)
        i *= ny
        i += j
        return i

    def heights(self, xy: np.ndarray) -> np.ndarray:
        """Heights at object-frame points ``(..., 2)``."""
        return self.height.ravel().take(self._cells(xy))

    def lookup(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Heights and patch labels at object-frame points ``(..., 2)``."""
        k = self._cells(xy)
        return self.height.ravel().take(k), self.patch.ravel().take(k)

    def cell_centres(self, mask: np.ndarray) -> np.ndarray:
        ij = np.argwhere(mask)
        return self.origin + (ij + 0.5) * self.cell


def build_heightmap(points: np.ndarray, labels: np.ndarray, cell: float) -> HeightMap:
    """Column heights on a grid from a full-resolution cloud.

    A 5x5 grey closing fills gaps between samples (up to 8 mm) without growing the footprint:
    free space must not reject a hypothesis for a bulge the object does not have, and a
    footprint that is too small is as bad, since a sweep meeting a rim at a shallow angle
    amplifies any error along its path.
    """
    lo = points[:, :2].min(axis=0) - 3 * cell
    hi = points[:, :2].max(axis=0) + 3 * cell
    shape = tuple(np.ceil((hi - lo) / cell).astype(int) + 1)
    ij = np.floor((points[:, :2] - lo) / cell).astype(np.int64)
    flat = np.ravel_multi_index((ij[:, 0], ij[:, 1]), shape)
    h = np.full(int(np.prod(shape)), _EMPTY)
    np.maximum.at(h, flat, points[:, 2])
    order = np.lexsort((points[:, 2], flat))  # highest point per cell last
    lab = np.full(h.size, -1, dtype=np.int64)
    lab[flat[order]] = labels[order]
    h, lab = h.reshape(shape), lab.reshape(shape)
    closed = ndimage.grey_closing(h, size=5, mode="constant", cval=_EMPTY)
    closed = np.where(closed > _EMPTY / 2, np.maximum(closed, h), _EMPTY)
    fill = (lab < 0) & (closed > _EMPTY / 2)
    if fill.any():  # a filled gap takes the patch of its highest neighbour
        ii, jj = np.nonzero(fill)
        best = np.full(ii.size, _EMPTY)
        blab = np.full(ii.size, -1, dtype=np.int64)
        for di in range(-2, 3):
            for dj in range(-2, 3):
                a = np.clip(ii + di, 0, shape[0] - 1)
                b = np.clip(jj + dj, 0, shape[1] - 1)
                better = h[a, b] > best
                best = np.where(better, h[a, b], best)
                blab = np.where(better, lab[a, b], blab)
        lab[ii, jj] = blab
    return HeightMap(lo, cell, np.where(closed > _EMPTY / 2, closed, -np.inf), lab)


@dataclass
class DistanceBounds:
    """Bounds on the xy distance from any point to the nearest remembered point, from a
    distance transform on a fine grid: with ``d`` the distance between the cell centres of a
    query and of its nearest occupied cell, the true distance lies within ``d +- 2h`` (``h``
    the cell's half diagonal: each point is that close to its cell's centre). Beyond the grid,
    which reaches ``margin`` past the points on every side, it is at least ``margin``. The
    contact match asks a KD-tree only where these bounds cannot decide (see
    ``ProbeModel.contact_excess``)."""

    origin: np.ndarray
    cell: float
    dist: np.ndarray  # (nx, ny) distance between cell centres (m)
    margin: float

    @classmethod
    def of(cls, xy: np.ndarray, cell: float = 0.001, margin: float = 0.03) -> "DistanceBounds":
        lo = xy.min(axis=0) - margin
        shape = tuple(np.ceil((xy.max(axis=0) + margin - lo) / cell).astype(int) + 1)
        ij = np.floor((xy - lo) / cell).astype(np.int64)
        free = np.ones(shape, bool)
        free[ij[:, 0], ij[:, 1]] = False
        return cls(lo, cell, ndimage.distance_transform_edt(free) * cell, margin)

    def bounds(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds (m) on the nearest distance of points ``(..., 2)``, which
        may be single precision (a micrometre of slack covers its rounding)."""
        nx, ny = self.dist.shape
        inv = np.float32(1.0 / self.cell)
        i = ((xy[..., 0] - np.float32(self.origin[0])) * inv).astype(np.int32)
        j = ((xy[..., 1] - np.float32(self.origin[1])) * inv).astype(np.int32)
        # Truncation sends (-1, 0) to cell 0: a point there is still within h of that cell's
        # centre plus the slack, and a point beyond the first cell's lower edge is outside.
        inside = (xy[..., 0] >= self.origin[0]) & (xy[..., 1] >= self.origin[1]) & (i < nx) & (j < ny)
        np.clip(i, 0, nx - 1, out=i)
        np.clip(j, 0, ny - 1, out=j)
        d = self._dist32.take(i * np.int32(ny) + j)
        slack = np.float32(self.cell * math.sqrt(2.0) + 1e-6)
        return np.where(inside, d - slack, np.float32(self.margin)), np.where(inside, d + slack, np.float32(np.inf))

    @cached_property
    def _dist32(self) -> np.ndarray:
        return self.dist.ravel().astype(np.float32)


@dataclass
class RememberedGeometry:
    """P_O: object-frame points (z = height above the table top), normals, surface patches,
    and the column height map built from the full-resolution capture."""

    points: np.ndarray
    normals: np.ndarray
    patch: np.ndarray
    heightmap: HeightMap
    outline_spacing: float = 0.005
    _outline_cache: dict = field(default_factory=dict, repr=False)

    @classmethod
    def from_points(cls, points: np.ndarray, *, voxel: float = 0.004, n_patches: int = 16,
                    seed: int = 0, cell: float = 0.002) -> "RememberedGeometry":
        points = np.asarray(points, float)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) < 8:
            raise ValueError(f"points: need an (M, 3) cloud with M >= 8, got shape {points.shape}")
        if not np.isfinite(points).all():
            raise ValueError("points: the cloud holds NaN or inf values")
        pts = voxel_downsample(points, voxel)
        normals = estimate_normals(pts)
        k = int(max(1, min(n_patches, len(pts) // 8)))
        feats = np.hstack((pts, 0.02 * normals))
        _, labels = kmeans2(feats, k, minit="++", seed=seed)
        labels = labels.astype(np.int64)
        _, nearest = cKDTree(pts).query(points)
        return cls(pts, normals, labels, build_heightmap(points, labels[nearest], cell))

    @property
    def n_patches(self) -> int:
        return int(self.patch.max()) + 1

    @cached_property
    def tree_xy(self) -> cKDTree:
        return cKDTree(self.points[:, :2])

    @cached_property
    def xy_distance_bounds(self) -> "DistanceBounds":
        return DistanceBounds.of(self.points[:, :2])

    @cached_property
    def radius(self) -> float:
        """Largest xy distance of a remembered point from the object origin."""
        return float(np.hypot(self.points[:, 0], self.points[:, 1]).max())

    def outline(self, z: float) -> tuple[np.ndarray, np.ndarray]:
        """Footprint boundary of the columns taller than ``z`` (object frame): points and patches.

        These are the only places a finger sweeping at fingertip height ``z`` from outside can
        touch first. Edge cells are thinned to about ``outline_spacing`` apart, far closer than
        a finger is wide, so no sweep can pass between them.
        """
        key = round(float(z), 4)
        if key not in self._outline_cache:
            hm = self.heightmap
            occ = hm.height > z
            edge = occ & ~ndimage.binary_erosion(occ, border_value=0)
            pts = hm.cell_centres(edge)
            if len(pts):
                # One cell per thinning voxel: the one farthest out, so convex corners (the
                # places sweeps touch first) survive.
                pts = pts[np.argsort(-np.hypot(pts[:, 0], pts[:, 1]), kind="stable")]
                keys = np.floor(pts / self.outline_spacing).astype(np.int64)
                _, first = np.unique(keys, axis=0, return_index=True)
                pts = pts[np.sort(first)]
            _, lab = hm.lookup(pts)
            self._outline_cache[key] = (pts, lab)
        return self._outline_cache[key]

    def patch_summary(self) -> tuple[np.ndarray, np.ndarray]:
        """Centroid and mean unit normal of each surface patch."""
        k = self.n_patches
        cnt = np.bincount(self.patch, minlength=k).astype(float)[:, None]
        cen = np.stack([np.bincount(self.patch, self.points[:, i], minlength=k) for i in range(3)], 1)
        nrm = np.stack([np.bincount(self.patch, self.normals[:, i], minlength=k) for i in range(3)], 1)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        return cen / np.maximum(cnt, 1.0), nrm
