"""RGB-D frames to the object's point cloud: back-projection, fusion of both cameras, RANSAC
table plane, and the largest cluster above the table inside the workspace.

Frames are duck-typed (``depth_m``, ``K``, ``T_world_camera``, optional ``color``) so this
module stays free of any device package.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.ndimage import gaussian_filter, maximum_filter
from scipy.spatial import cKDTree


def frame_points(frame, max_depth: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """World points of a frame's valid depth pixels, and their pixel indices ``(v, u)``."""
    depth = np.asarray(frame.depth_m, float)
    v, u = np.nonzero((depth > 0) & (depth < max_depth) & np.isfinite(depth))
    z = depth[v, u]
    K = np.asarray(frame.K, float)
    cam = np.stack(((u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z), 1)
    T = np.asarray(frame.T_world_camera, float)
    return cam @ T[:3, :3].T + T[:3, 3], np.stack((v, u), 1)


@dataclass(frozen=True)
class Plane:
    normal: np.ndarray  # unit, pointing up
    offset: float  # normal . p = offset on the plane

    def height(self, pts: np.ndarray) -> np.ndarray:
        return pts @ self.normal - self.offset


def fit_table_plane(pts: np.ndarray, rng: np.random.Generator, *, iters: int = 300, tol: float = 0.003,
                    max_tilt_deg: float = 10.0) -> Plane:
    """RANSAC for the dominant near-horizontal plane, refined by least squares on its inliers."""
    if len(pts) < 3:
        raise ValueError("table plane: fewer than 3 depth points in the capture")
    idx = rng.integers(len(pts), size=(iters, 3))
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n[ok] /= norm[ok, None]
    n[n[:, 2] < 0] *= -1
    ok &= n[:, 2] > np.cos(np.radians(max_tilt_deg))
    sample = pts[rng.choice(len(pts), size=min(len(pts), 4000), replace=False)]
    ks = np.flatnonzero(ok)
    if len(ks) == 0:
        raise ValueError("table plane: no near-horizontal plane found in the capture")
    counts = (np.abs(sample @ n[ks].T - (n[ks] * a[ks]).sum(axis=1)) < tol).sum(axis=0)
    best = ks[int(np.argmax(counts))]  # the first of the most supported, as a loop over them finds
    inl = pts[np.abs(pts @ n[best] - n[best] @ a[best]) < tol]
    centre = inl.mean(axis=0)
    _, _, vt = np.linalg.svd(inl - centre, full_matrices=False)
    normal = vt[2] if vt[2][2] > 0 else -vt[2]
    return Plane(normal, float(normal @ centre))


def largest_cluster(pts: np.ndarray, radius: float, z_scale: float = 1.0,
                    links: np.ndarray | None = None) -> np.ndarray:
    """Indices of the largest set of points connected by hops shorter than ``radius``, with
    heights multiplied by ``z_scale`` first (below 1, a vertical step counts as a shorter hop),
    or by the extra index pairs ``links`` ``(L, 2)``."""
    if len(pts) == 0:
        return np.empty(0, int)
    pairs = cKDTree(pts * np.array([1.0, 1.0, z_scale])).query_pairs(radius, output_type="ndarray")
    if links is not None and len(links):
        pairs = np.concatenate((pairs.reshape(-1, 2), links))
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(pts), len(pts)))
    _, labels = connected_components(graph, directed=False)
    return np.flatnonzero(labels == np.bincount(labels).argmax())


def sparse_points(pts: np.ndarray, radius: np.ndarray, min_neighbours: int) -> np.ndarray:
    """Which points have fewer than ``min_neighbours`` others within their ``radius`` (one per
    point): a depth camera's flying pixels. Where a ray grazes a silhouette its depth lands
    anywhere between the object and what lies behind; those points trail away from the object
    along the rays, each at its own depth, so they lie alone, while a surface point has a
    neighbour at every pixel's footprint around it (within 2.5 footprints a one-pixel sliver has
    four, its end pixels two)."""
    if len(pts) == 0:
        return np.zeros(0, bool)
    return cKDTree(pts).query_ball_point(pts, radius, return_length=True) - 1 < min_neighbours


def surface_normals(pts: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normals of a point cloud, from the plane through each point's ``k`` nearest neighbours."""
    if len(pts) < 3:
        return np.zeros((len(pts), 3))
    _, idx = cKDTree(pts).query(pts, min(k, len(pts)))
    nb = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    _, vec = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    return vec[:, :, 0]


def tops(pts: np.ndarray, cell: float = 0.0015, drop: float = 0.003) -> np.ndarray:
    """Which points are on a top: within ``drop`` of the highest point over their ``cell`` and
    its eight neighbours. Judged on both cameras' points together, a camera's own side face is
    never a top (its points lie below the edge above them) and the tops' edges are the same for
    both cameras; judged by each camera's normals alone, a camera lost the edge where its own
    side face meets the top (a 2.4 mm bias across a box)."""
    ij = np.floor(pts[:, :2] / cell).astype(np.int64)
    ij -= ij.min(axis=0) - 1
    grid = np.full(tuple(ij.max(axis=0) + 2), -np.inf)
    np.maximum.at(grid, (ij[:, 0], ij[:, 1]), pts[:, 2])
    return pts[:, 2] >= maximum_filter(grid, size=3)[ij[:, 0], ij[:, 1]] - drop


def _footprint_shift(mine: np.ndarray, other: np.ndarray, *, cell: float = 0.0005, blur: float = 0.0015,
                     span: float = 0.012) -> np.ndarray:
    """The table-plane shift that best lays one upward-facing patch set on the other: the peak of
    the cross-correlation of their blurred footprints on the table (``cell`` grid, within
    ``span``), refined to a fraction of a cell by a parabola through the peak and its neighbours.
    A point counts once wherever the cameras saw it densely (a footprint is capped at 1)."""
    lo = np.minimum(mine.min(0), other.min(0))[:2] - span
    hi = np.maximum(mine.max(0), other.max(0))[:2] + span
    shape = tuple(np.ceil((hi - lo) / cell).astype(int) + 1)

    def footprint(p):  # each point spread over its four nearest cells, so the grid keeps sub-cell positions
        g = np.zeros(shape)
        u = (p[:, :2] - lo) / cell
        ij = np.floor(u).astype(int)
        f = u - ij
        for di in (0, 1):
            for dj in (0, 1):
                np.add.at(g, (ij[:, 0] + di, ij[:, 1] + dj), np.abs(1 - di - f[:, 0]) * np.abs(1 - dj - f[:, 1]))
        return gaussian_filter(np.minimum(g, 1.0), blur / cell)

    f = np.fft.fftshift(np.fft.irfft2(np.fft.rfft2(footprint(other)) * np.conj(np.fft.rfft2(footprint(mine))), s=shape))
    n, c = int(span / cell), np.array(shape) // 2
    win = f[c[0] - n:c[0] + n + 1, c[1] - n:c[1] + n + 1]
    i, j = np.unravel_index(int(win.argmax()), win.shape)
    out = np.array([i, j], float)
    for axis, k in ((0, i), (1, j)):
        if 0 < k < win.shape[axis] - 1:
            y0, y1, y2 = (win[k - 1, j], win[k, j], win[k + 1, j]) if axis == 0 else (win[i, k - 1], win[i, k], win[i, k + 1])
            den = y0 - 2 * y1 + y2
            out[axis] += 0.5 * (y0 - y2) / den if den < 0 else 0.0
    return (out - n) * cell


def camera_offset(mine: np.ndarray, other: np.ndarray, *, reach: float = 0.006, iters: int = 12,
                  min_pairs: int = 50, agree: float = 0.8, passes: int = 3) -> np.ndarray:
    """The table-plane shift (x, y) that lays camera ``mine``'s points on camera ``other``'s where
    both see the same surface. Two cameras from one side of the table share the tops and the
    faces turned towards them and no face across the line between them (a face towards one camera
    is turned away from the other), so the tops' footprints fix the shift first (``_footprint_shift``),
    then point-to-plane ICP on the shared faces refines it: pairs of nearest points closer than
    ``reach`` whose normals agree to ``agree``, in the directions those faces fix (the others keep
    the tops' value). Zero when either camera has fewer than ``min_pairs`` points or pairs."""
    if len(mine) < min_pairs or len(other) < min_pairs:
        return np.zeros(2)
    t = np.zeros(2)
    for _ in range(passes):  # each pass judges the tops on the clouds as the last one laid them
        moved = mine + np.r_[t, 0.0]
        up = tops(np.vstack((moved, other)))
        up_mine, up_other = up[:len(mine)], up[len(mine):]
        if up_mine.sum() < min_pairs or up_other.sum() < min_pairs:
            return np.zeros(2)
        step = _footprint_shift(moved[up_mine], other[up_other])
        t = t + step
        if np.linalg.norm(step) < 2e-4:
            break
    n_mine, n_other = surface_normals(mine), surface_normals(other)
    tree = cKDTree(other)
    for _ in range(iters):
        moved = mine + np.r_[t, 0.0]
        dist, j = tree.query(moved, distance_upper_bound=reach)
        ok = np.isfinite(dist)
        ok[ok] &= np.abs(np.einsum("ij,ij->i", n_mine[ok], n_other[j[ok]])) >= agree
        if ok.sum() < min_pairs:
            break
        n = n_other[j[ok]]
        res = np.einsum("ij,ij->i", n, other[j[ok]] - moved[ok])  # along the normal, to the other surface
        a = n[:, :2]
        w, v = np.linalg.eigh(a.T @ a)
        fixed = w > 0.02 * len(a)  # directions the shared faces fix: a mean squared normal of 2 % along them
        step = v[:, fixed] @ ((v[:, fixed].T @ (a.T @ res)) / w[fixed])
        t = t + step
        if np.linalg.norm(step) < 1e-5:
            break
    return t


def image_links(frame_index: np.ndarray, pixels: np.ndarray, depth: np.ndarray, shapes, max_step: float) -> np.ndarray:
    """Pairs of points that are neighbouring pixels of one camera with depths less than
    ``max_step`` apart: the object continues across its silhouette even where the 3-D gap is
    hidden from every camera (a mug's handle behind its body, seen as a sliver beside it)."""
    out = []
    for k, (h, w) in enumerate(shapes):
        idx = np.flatnonzero(frame_index == k)
        if len(idx) == 0:
            continue
        grid = np.full((h, w), -1, np.int64)
        grid[pixels[idx, 0], pixels[idx, 1]] = idx
        zgrid = np.zeros((h, w))
        zgrid[pixels[idx, 0], pixels[idx, 1]] = depth[idx]
        for a, b, za, zb in ((grid[:, :-1], grid[:, 1:], zgrid[:, :-1], zgrid[:, 1:]),
                             (grid[:-1], grid[1:], zgrid[:-1], zgrid[1:])):
            ok = (a >= 0) & (b >= 0) & (np.abs(za - zb) < max_step)
            out.append(np.stack((a[ok], b[ok]), 1))
    return np.concatenate(out) if out else np.empty((0, 2), np.int64)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    v, c = np.cross(a, b), float(a @ b)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def align_to_table(pts: np.ndarray, src: np.ndarray, origins: np.ndarray, rng: np.random.Generator,
                   tol: float = 0.003) -> tuple[np.ndarray, Plane, float]:
    """Each camera's points moved so that its own table plane lies on the cameras' mean plane;
    that plane; and the table points' spread (std of their heights) after the move.

    A camera registered a few millimetres or half a degree off sees the table a few
    millimetres higher or lower than the other one, and a single plane through both left
    whole patches of table above the height cut (3 of 10 captures with 2 mm / 0.5 deg errors
    kept 16-25 k table points). Tilt and height are what the table itself tells about a
    camera's registration; the errors along the table remain. Each camera turns about its own
    origin (``origins``, one per camera), where a registration's rotation error turns it: about
    any other point the same turn would shift the object sideways."""
    planes = []
    for k in range(len(origins)):
        mine = src == k
        if mine.sum() < 3:
            planes.append(None)
            continue
        planes.append(fit_table_plane(pts[mine], rng, tol=tol))
    fitted = [p for p in planes if p is not None]
    if not fitted:
        raise ValueError("table plane: fewer than 3 depth points in the capture")
    n_ref = np.mean([p.normal for p in fitted], axis=0)
    n_ref /= np.linalg.norm(n_ref)
    o_ref = float(np.mean([p.offset for p in fitted]))
    ref = Plane(n_ref, o_ref)
    out = pts.copy()
    for k, p in enumerate(planes):
        if p is None:
            continue
        mine = src == k
        eye = np.asarray(origins[k], float)
        r = _rotation_between(p.normal, n_ref)
        moved = (pts[mine] - eye) @ r.T + eye
        # turned, the plane passes through eye + r (c - eye), c its point nearest the eye: lift it onto the mean plane
        c = eye - p.height(eye[None])[0] * p.normal
        on = eye + r @ (c - eye)
        out[mine] = moved - (n_ref @ on - o_ref) * n_ref
    h = ref.height(out)
    table = np.abs(h) < tol
    spread = float(h[table].std()) if table.any() else 0.0
    return out, ref, spread


def align_cameras(pts: np.ndarray, src: np.ndarray, cameras: int, max_shift: float) -> np.ndarray:
    """Each camera's points shifted along the table so that the cameras agree where they see the
    same surface (``camera_offset`` onto camera 0, then all moved by the mean, which keeps the
    fused cloud where the cameras put it on average). The table plane fixes a registration
    error's tilt and height; this fixes the rest that matters, the cameras' disagreement along
    the table (3-10 mm between them under the lab profile's 2 mm / 0.5 deg), which otherwise
    remembers the object wider or narrower than it is. A shift over ``max_shift`` is not
    applied (no registration error that large is plausible: a mismatch)."""
    if cameras < 2 or max_shift <= 0:
        return pts
    shifts = np.zeros((cameras, 2))
    ref = pts[src == 0]
    for k in range(1, cameras):
        t = camera_offset(pts[src == k], ref)
        shifts[k] = t if np.linalg.norm(t) <= max_shift else 0.0
    shifts -= shifts.mean(axis=0)
    out = pts.copy()
    out[:, :2] += shifts[src]
    return out


@dataclass
class Segmentation:
    """The object's points (world) and, per point, which frame and pixel it came from."""

    points: np.ndarray
    frame_index: np.ndarray
    pixels: np.ndarray
    table: Plane


def segment_object(frames, workspace: tuple[float, float, float, float], rng: np.random.Generator, *,
                   min_height: float = 0.004, cluster_radius: float = 0.008, z_scale: float = 0.25,
                   image_step: float = 0.1, voxel: float = 0.0015, lone_footprints: float = 2.5,
                   lone_neighbours: int = 3, max_shift: float = 0.012) -> Segmentation:
    """Fuse the frames, drop the table, keep the largest cluster above it inside ``workspace``
    ``(xmin, xmax, ymin, ymax)``.

    Hops are measured with heights shrunk by ``z_scale``: where a taller part meets a lower one
    (a hammer's head on its handle) the cameras see little of the step between their tops, and
    an isotropic 8 mm hop lost the head in 6 of 10 quick-start captures. Objects apart on the
    table stay apart: their gap is horizontal. Points on neighbouring pixels of one camera
    (depths within ``image_step``) are joined too: a part seen only beside the rest, across a
    gap no camera sees (a handle behind a mug), stays with it. An object standing less than
    ``image_step`` behind another in a camera's view would join it: place one object at a time.

    Above the table, a point with fewer than ``lone_neighbours`` others within ``lone_footprints``
    of its pixel's footprint (depth / focal length) is a flying pixel and is dropped: under the lab
    profile's edge artefacts 50-230 of them per capture lay 3-100 mm off the object and joined it,
    and alone they cost 23 points of strict task success on seed 0 (74 -> 51 %). Then the
    cameras are laid on each other along the table (``align_cameras``).
    """
    pts, src, pix, dep = [], [], [], []
    for k, f in enumerate(frames):
        p, vu = frame_points(f)
        pts.append(p)
        src.append(np.full(len(p), k))
        pix.append(vu)
        dep.append(np.asarray(f.depth_m, float)[vu[:, 0], vu[:, 1]])
    if not pts or sum(len(p) for p in pts) == 0:
        raise ValueError("segmentation: the capture holds no valid depth")
    pts, src, pix, dep = np.concatenate(pts), np.concatenate(src), np.concatenate(pix), np.concatenate(dep)
    origins = [np.asarray(f.T_world_camera, float)[:3, 3] for f in frames]
    pts, table, spread = align_to_table(pts, src, origins, rng)
    min_height = max(min_height, 3 * spread)
    x0, x1, y0, y1 = workspace
    keep = (table.height(pts) > min_height) & (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
    pts, src, pix, dep = pts[keep], src[keep], pix[keep], dep[keep]
    if lone_neighbours > 0:  # flying pixels: fewer than lone_neighbours within lone_footprints pixels' width
        focal = np.array([float(np.asarray(f.K, float)[0, 0]) for f in frames])
        keep = ~sparse_points(pts, lone_footprints * dep / focal[src], lone_neighbours)
        pts, src, pix, dep = pts[keep], src[keep], pix[keep], dep[keep]
    pts = align_cameras(pts, src, len(frames), max_shift)
    if len(pts) == 0:
        raise ValueError(f"segmentation: nothing stands on the table inside the workspace {workspace}")
    # Cluster on a thinned copy (both cameras overlap), then keep every point of that cluster.
    keys = np.floor(pts / voxel).astype(np.int64)
    _, first, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    shapes = [np.asarray(f.depth_m).shape for f in frames]
    links = inv[image_links(src, pix, dep, shapes, image_step)]
    members = largest_cluster(pts[first], cluster_radius, z_scale, links)
    chosen = np.isin(inv, members)
    return Segmentation(pts[chosen], src[chosen], pix[chosen], table)
