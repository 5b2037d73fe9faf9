"""Grasp-relevant probe score (paper, eq. 4), computed for all candidates at once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import CandidateConfig, CoverageConfig, ScoreWeights
from .coverage import best_induced_coverage, expected_coverage, induced_grasps, representatives
from .memory import VisualMemory
from .se2 import wrap_angle, wrap_half_turn
from .types import HorizontalProbe, Probe
from .candidates import motion_time


@dataclass(frozen=True)
class ScoreTerms:
    """Per-candidate terms, arrays of shape ``(Q,)``."""

    miss_mass: np.ndarray
    novelty: np.ndarray
    gain: np.ndarray
    expected_gain: np.ndarray
    time_s: np.ndarray
    repeats: np.ndarray
    total: np.ndarray

    def row(self, k: int) -> dict:
        return {f: round(float(getattr(self, f)[k]), 4)
                for f in ("miss_mass", "novelty", "gain", "expected_gain", "time_s", "repeats", "total")}


def is_repeat(a: Probe, b: Probe) -> bool:
    """Two probes that would sense nearly the same thing."""
    if type(a) is not type(b):
        return False
    if isinstance(a, HorizontalProbe):
        if abs(wrap_angle(a.heading - b.heading)) > np.radians(10.0):
            return False
        lat = abs((np.asarray(a.start) - np.asarray(b.start)) @ b.normal)
        return bool(lat < 0.010)
    ga, gb = a.grasp, b.grasp
    return bool(np.hypot(ga.x - gb.x, ga.y - gb.y) < 0.010
                and abs(wrap_half_turn(ga.yaw - gb.yaw)) < np.radians(10.0))


def score_candidates(poses: np.ndarray, w: np.ndarray, memory: VisualMemory, probes: list[Probe],
                     explored: np.ndarray, history: list[Probe], from_xy: np.ndarray,
                     weights: ScoreWeights, cov: CoverageConfig, cand: CandidateConfig) -> ScoreTerms:
    hit, patch, reading = memory.model.outcomes(poses, probes)  # (N, Q)
    miss_mass = w @ hit
    unexplored = np.where(patch >= 0, 1.0 - explored[np.maximum(patch, 0)], 0.0)
    novelty = w @ (hit * unexplored)
    g = induced_grasps(memory.grasp_poses(poses), memory.task_grasp, memory.table_z)
    rep = representatives(g, w, cov.max_grasp_set)
    now = best_induced_coverage(g, rep, w[None], cov)[0]
    w_miss = (w[None, :] * ~hit.T)
    after = best_induced_coverage(g, rep, w_miss, cov)
    gain = np.where(w_miss.sum(axis=1) > 1e-9, after - now, 0.0)
    expected_gain = (expected_coverage(g, rep, w, hit, reading, cov, weights.reading_bin) - now
                     if weights.lam_E else np.zeros(len(probes)))
    time_s = np.array([motion_time(p, from_xy, cand) for p in probes])
    repeats = np.array([sum(is_repeat(p, h) for h in history) for p in probes], float)
    total = (weights.lam_M * miss_mass + weights.lam_N * novelty + weights.lam_G * gain
             + weights.lam_E * expected_gain - weights.lam_t * time_s - weights.lam_r * repeats)
    return ScoreTerms(miss_mass, novelty, gain, expected_gain, time_s, repeats, total)


def explored_update(poses: np.ndarray, w: np.ndarray, memory: VisualMemory, probe: Probe,
                    explored: np.ndarray) -> np.ndarray:
    """Mark the patches a probe touched, weighted by the (updated) belief."""
    _, patch = memory.model.hits(poses, [probe])
    p = patch[:, 0]
    touched = np.bincount(p[p >= 0], weights=w[p >= 0], minlength=len(explored))
    return np.minimum(1.0, explored + touched)



