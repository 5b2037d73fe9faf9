"""SE(2) registration of point clouds: the planar displacement that carries one cloud onto
another (point-to-point ICP on 3-D nearest neighbours, heights keeping levels apart). The
evaluator measures a perturbation with it (and, in the twin, where the capture placed the
object). Fusing two cameras with it (one camera's object points laid on the other's) was tried
for the lab realism's registration errors and left the fused cloud no closer to the true
surface (RMS 2.41 mm against 2.40 mm over 30 captures), so the cameras are not fused by it
(``dagrd.perception.align_cameras`` lays them on each other by their tops and shared faces)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from .se2 import wrap_angle


def register_se2(before: np.ndarray, after: np.ndarray, pivot_xy, *, coarse_points: int = 400, fine_points: int = 1500,
                 yaw_starts=tuple(np.radians(np.arange(-45.0, 46.0, 15.0)))) -> dict:
    """The planar displacement (about ``pivot_xy``) that carries the ``before`` cloud (world,
    (N, 3)) onto the ``after`` cloud: point-to-point ICP in SE(2) on nearest neighbours in 3-D
    (heights keep levels apart). Coarse on ``coarse_points`` of each cloud from several yaws,
    then the best start refined on ``fine_points`` of ``before`` against all of ``after``. Returns ``dx_m dy_m dyaw_rad`` (as the
    perturbation is logged) and ``residual_m``, the RMS distance of the matched points, the
    closest 90 %."""
    src, dst = np.asarray(before, float), np.asarray(after, float)
    if len(src) < 10 or len(dst) < 10:
        raise ValueError(f"register_se2: too few points ({len(src)} before, {len(dst)} after)")
    p = np.asarray(pivot_xy, float)
    rng = np.random.default_rng(0)
    few_src = src[rng.choice(len(src), min(coarse_points, len(src)), replace=False)]
    few_dst = dst[rng.choice(len(dst), min(coarse_points, len(dst)), replace=False)]
    few_tree = cKDTree(few_dst)
    shift0 = dst[:, :2].mean(axis=0) - src[:, :2].mean(axis=0)
    starts = [_icp(few_src, few_tree, few_dst, p, float(y), shift0, 30) for y in yaw_starts]
    yaw, t, _ = min(starts, key=lambda r: r[2])
    fine_src = src[rng.choice(len(src), min(fine_points, len(src)), replace=False)]
    yaw, t, res = _icp(fine_src, cKDTree(dst), dst, p, yaw, t, 60)
    return {"dx_m": float(t[0]), "dy_m": float(t[1]), "dyaw_rad": float(wrap_angle(yaw)), "residual_m": res}


def _icp(src, tree, dst, p, yaw, t, iters):
    t = np.array(t, float)
    for _ in range(iters):
        dist, idx = tree.query(_apply(src, p, yaw, t))
        keep = dist <= np.partition(dist, int(0.9 * (len(dist) - 1)))[int(0.9 * (len(dist) - 1))]
        a, b = src[keep, :2] - p, dst[idx[keep], :2] - p
        ca, cb = a.mean(axis=0), b.mean(axis=0)
        h = (a - ca).T @ (b - cb)
        new_yaw = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
        c, s = math.cos(new_yaw), math.sin(new_yaw)
        new_t = cb - np.array([[c, -s], [s, c]]) @ ca
        done = abs(wrap_angle(new_yaw - yaw)) < 1e-7 and np.linalg.norm(new_t - t) < 1e-7
        yaw, t = new_yaw, new_t
        if done:
            break
    dist, _ = tree.query(_apply(src, p, yaw, t))
    res = float(np.sqrt(np.mean(np.sort(dist)[: max(1, int(0.9 * len(dist)))] ** 2)))
    return yaw, t, res


def _apply(pts: np.ndarray, pivot: np.ndarray, yaw: float, t: np.ndarray) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    xy = (pts[:, :2] - pivot) @ np.array([[c, s], [-s, c]]) + pivot + t
    return np.column_stack((xy, pts[:, 2]))

