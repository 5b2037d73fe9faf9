"""Grasp coverage C(a, B) = sum_i w_i S(a, T_i G_O*), the largest compatible cluster and the
local refinement around it (paper, Sec. III-E). Uncertainty is judged in grasp space: the
object pose is never averaged into a single estimate here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .config import CoverageConfig
from .se2 import wrap_half_turn
from .types import Grasp


CLEAR_CHECKED = 32  # candidates re-ranked by clear coverage at each stage


def induced_grasps(poses: np.ndarray, g_obj: Grasp, table_z: float) -> np.ndarray:
    """``T_i G_O*`` for every pose, as rows ``(x, y, z, yaw, width)``."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    return np.column_stack((
        poses[:, 0] + c * g_obj.x - s * g_obj.y,
        poses[:, 1] + s * g_obj.x + c * g_obj.y,
        np.full(len(poses), g_obj.z + table_z),
        wrap_half_turn(poses[:, 2] + g_obj.yaw),
        np.full(len(poses), g_obj.width),
    ))


def _close(a: np.ndarray, g: np.ndarray, tol: float) -> np.ndarray | bool:
    """|a_i - g_j| <= tol for 1-D arrays; a scalar when both sides are constant (the usual case:
    every induced grasp shares G_O*'s height and width)."""
    if np.ptp(a) == 0 and np.ptp(g) == 0:
        return bool(abs(a[0] - g[0]) <= tol)
    return np.abs(a[:, None] - g[None, :]) <= tol


def compatible(a: np.ndarray, g: np.ndarray, cfg: CoverageConfig) -> np.ndarray:
    """S(a, G): ``(A, 5) x (N, 5) -> (A, N)`` booleans (position, yaw mod pi, height, width).

    Distances and yaw differences come from inner products (BLAS), not pairwise wrapping:
    |wrap_pi(da)| <= tol  <=>  cos(2 da) >= cos(2 tol) for tol < 45 deg.
    """
    d2 = (a[:, 0:1] ** 2 + a[:, 1:2] ** 2) + (g[:, 0] ** 2 + g[:, 1] ** 2)[None] - 2.0 * (a[:, :2] @ g[:, :2].T)
    ok = d2 <= cfg.pos_tol ** 2
    ca = np.column_stack((np.cos(2 * a[:, 3]), np.sin(2 * a[:, 3])))
    cg = np.column_stack((np.cos(2 * g[:, 3]), np.sin(2 * g[:, 3])))
    ok &= ca @ cg.T >= np.cos(2 * cfg.yaw_tol)
    if len(a) and len(g):
        ok &= _close(a[:, 2], g[:, 2], cfg.z_tol)
        ok &= _close(a[:, 4], g[:, 4], cfg.width_tol)
    return ok


def coverage(a: np.ndarray, g: np.ndarray, w: np.ndarray, cfg: CoverageConfig) -> np.ndarray:
    return compatible(np.atleast_2d(a), g, cfg) @ w


def representatives(g: np.ndarray, w: np.ndarray, k: int) -> np.ndarray:
    """Indices of at most k induced grasps that stand for the belief (highest weight first)."""
    if len(g) <= k:
        return np.arange(len(g))
    return np.argsort(-w, kind="stable")[:k]


def best_induced_coverage(g: np.ndarray, rep: np.ndarray, weights: np.ndarray,
                          cfg: CoverageConfig) -> np.ndarray:
    """C* approximated over the representative induced grasps, for many weight vectors at once.

    ``weights`` is ``(Q, N)`` (each row a belief, not necessarily normalised). Used for the
    counterfactual gain, where the same approximation must apply to B_t and to B_miss.
    """
    s = compatible(g[rep], g, cfg).astype(np.float32)  # (K, N)
    tot = weights.sum(axis=1)
    cov = weights.astype(np.float32) @ s.T  # (Q, K)
    return np.where(tot > 0, cov.max(axis=1) / np.where(tot > 0, tot, 1.0), 0.0)


def expected_coverage(g: np.ndarray, rep: np.ndarray, w: np.ndarray, hit: np.ndarray, reading: np.ndarray,
                      cfg: CoverageConfig, bin_m: float) -> np.ndarray:
    """The coverage each probe is expected to leave, ``(Q,)``: over its outcomes (a miss, or a
    hit read within one ``bin_m`` bin of travel or height), the chance of the outcome times the
    coverage of the belief that agrees with it (``hit``, ``reading``: ``(N, Q)``)."""
    n, q = hit.shape
    code = np.where(hit, np.floor(np.nan_to_num(reading) / bin_m), -1e9).astype(np.int64)
    rows, owner = [], []
    for k in range(q):
        _, inv = np.unique(code[:, k], return_inverse=True)
        r = np.zeros((int(inv.max()) + 1, n))
        r[inv.ravel(), np.arange(n)] = w
        rows.append(r)
        owner.append(np.full(len(r), k))
    weights, owner = np.concatenate(rows), np.concatenate(owner)
    chance = weights.sum(axis=1) / w.sum()
    return np.bincount(owner, weights=chance * best_induced_coverage(g, rep, weights, cfg), minlength=q)


def _mean_grasp(g: np.ndarray, w: np.ndarray) -> np.ndarray:
    w = w / w.sum()
    yaw = 0.5 * np.arctan2(w @ np.sin(2 * g[:, 3]), w @ np.cos(2 * g[:, 3]))
    return np.array([w @ g[:, 0], w @ g[:, 1], w @ g[:, 2], yaw, w @ g[:, 4]])


@dataclass(frozen=True)
class GraspChoice:
    grasp: Grasp
    coverage: float
    cluster_mass: float
    refined: bool

    def to_dict(self) -> dict:
        return {"grasp": self.grasp.to_dict(), "coverage": round(self.coverage, 4),
                "cluster_mass": round(self.cluster_mass, 4), "refined": self.refined}


def _grid(half: float, step: float) -> np.ndarray:
    k = int(np.floor(half / step + 1e-9))
    return np.arange(-k, k + 1) * step


def best_grasp(poses: np.ndarray, w: np.ndarray, g_obj: Grasp, table_z: float,
               cfg: CoverageConfig, clear: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
               ) -> GraspChoice:
    """The grasp with the largest posterior coverage, refined around the largest cluster.

    ``clear(grasps, poses)`` says, ``(A, N)``, whether a descent at each grasp reaches its
    height under each pose: a grasp only covers the hypotheses it can also be executed in (an
    aligned grasp whose finger lands on a neighbouring part fails as surely as a misaligned
    one). Plain coverage ranks the candidates; the best few are re-ranked by covered and clear
    mass, so the check costs a few hundred footprint lookups per pose, not the whole grid's.
    """
    g = induced_grasps(poses, g_obj, table_z)
    rep = representatives(g, w, cfg.max_grasp_set)

    def safe(a: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """Covered (and clear) mass of grasps ``a`` over hypotheses ``idx`` (default all)."""
        idx = np.arange(len(g)) if idx is None else idx
        s = compatible(a, g[idx], cfg)
        cols = np.flatnonzero(s.any(axis=0))  # a descent matters only where its grasp is aligned
        if clear is not None and len(cols):
            s[:, cols] &= clear(a, poses[idx[cols]])
        return s @ w[idx]

    cov = compatible(g[rep], g, cfg) @ w
    top = np.argsort(-cov, kind="stable")[:CLEAR_CHECKED]
    cov_top = safe(g[rep[top]]) if clear is not None else cov[top]
    j = int(rep[top[int(np.argmax(cov_top))]])
    c_seed = float(cov_top.max())
    members = compatible(g[j][None], g, cfg)[0]
    mass = float(w[members].sum())
    seed = g[j]
    if mass <= cfg.tau_c:
        return GraspChoice(Grasp(*map(float, seed)), c_seed, mass, False)
    centre = _mean_grasp(g[members], w[members])
    # Only hypotheses near the search box can be covered by any candidate in it.
    reach = cfg.search_xy + cfg.pos_tol
    near = np.flatnonzero((np.hypot(g[:, 0] - centre[0], g[:, 1] - centre[1]) <= reach) & (
        np.abs(wrap_half_turn(g[:, 3] - centre[3])) <= cfg.search_yaw + cfg.yaw_tol))

    def candidates(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = np.repeat(centre[None], len(offsets), 0)
        a[:, 0] += offsets[:, 0]
        a[:, 1] += offsets[:, 1]
        a[:, 3] = wrap_half_turn(a[:, 3] + offsets[:, 2])
        # Ties go to the candidate nearest the cluster centre.
        tie = 1e-6 * (np.hypot(offsets[:, 0], offsets[:, 1]) / cfg.pos_tol + np.abs(offsets[:, 2]) / cfg.yaw_tol)
        return a, tie

    def best_of(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The best offset and its grasp: plain coverage ranks, the best few are re-ranked."""
        a, tie = candidates(offsets)
        sc = compatible(a, g[near], cfg) @ w[near] - tie
        if clear is not None:
            top = np.argsort(-sc, kind="stable")[:CLEAR_CHECKED]
            offsets, a, tie = offsets[top], a[top], tie[top]
            sc = safe(a, near) - tie
        k = int(np.argmax(sc))
        return offsets[k], a[k]

    xs, ys = _grid(cfg.search_xy, cfg.coarse_xy), _grid(cfg.search_yaw, cfg.coarse_yaw)
    best, _ = best_of(np.stack(np.meshgrid(xs, xs, ys, indexing="ij"), -1).reshape(-1, 3))
    fx, fy = _grid(2 * cfg.step_xy, cfg.step_xy), _grid(2 * cfg.step_yaw, cfg.step_yaw)
    fine = best + np.stack(np.meshgrid(fx, fx, fy, indexing="ij"), -1).reshape(-1, 3)
    fine[:, :2] = np.clip(fine[:, :2], -cfg.search_xy, cfg.search_xy)
    fine[:, 2] = np.clip(fine[:, 2], -cfg.search_yaw, cfg.search_yaw)
    _, a_best = best_of(fine)
    c_best = float(safe(a_best[None])[0])
    if c_best < c_seed:  # never worse than the best sampled grasp
        return GraspChoice(Grasp(*map(float, seed)), c_seed, mass, False)
    return GraspChoice(Grasp(*map(float, a_best)), c_best, mass, True)
