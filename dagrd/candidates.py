"""Probe candidates: DA-GRD's, regenerated from the belief after every update (paper,
Sec. III-C), and LGWS's fixed scans."""

from __future__ import annotations

import math

import numpy as np

from .config import CandidateConfig, CoverageConfig
from .coverage import compatible, induced_grasps
from .memory import VisualMemory
from .se2 import weighted_pose_stats
from .types import Grasp, HorizontalProbe, Probe, VerticalProbe


def weighted_quantile(values: np.ndarray, weights: np.ndarray, q) -> np.ndarray:
    """Quantiles of a weighted sample (midpoint interpolation of the weighted CDF)."""
    order = np.argsort(values, kind="stable")
    v, w = values[order], weights[order]
    cdf = (np.cumsum(w) - 0.5 * w) / w.sum()
    return np.interp(q, cdf, v)


def clip_segment(p0: np.ndarray, p1: np.ndarray, box) -> tuple[np.ndarray, np.ndarray] | None:
    """Liang-Barsky clip of a segment to the box ``(xmin, xmax, ymin, ymax)``."""
    if box is None:
        return p0, p1
    d = p1 - p0
    t0, t1 = 0.0, 1.0
    for p, q in ((-d[0], p0[0] - box[0]), (d[0], box[1] - p0[0]),
                 (-d[1], p0[1] - box[2]), (d[1], box[3] - p0[1])):
        if abs(p) < 1e-12:
            if q < 0:
                return None
            continue
        t = q / p
        if p < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return None
    return p0 + t0 * d, p0 + t1 * d


def clip_to_disc(p0: np.ndarray, p1: np.ndarray, radius: float | None) -> tuple[np.ndarray, np.ndarray] | None:
    """The part of a segment within ``radius`` of the origin (the arm's reach about its base)."""
    if radius is None:
        return p0, p1
    d = p1 - p0
    a, b, c = d @ d, 2 * p0 @ d, p0 @ p0 - radius * radius
    disc = b * b - 4 * a * c
    if a < 1e-18 or disc <= 0:
        return (p0, p1) if c <= 0 else None
    r = np.sqrt(disc)
    t0, t1 = max(0.0, (-b - r) / (2 * a)), min(1.0, (-b + r) / (2 * a))
    if t0 >= t1:
        return None
    return p0 + t0 * d, p0 + t1 * d


def _line(a0: float, a1: float, lateral: float, heading: float, z: float, label: str,
          cfg: CandidateConfig) -> HorizontalProbe | None:
    d = np.array([np.cos(heading), np.sin(heading)])
    n = np.array([-d[1], d[0]])
    seg = clip_segment(a0 * d + lateral * n, a1 * d + lateral * n, cfg.workspace)
    if seg is not None:
        seg = clip_to_disc(*seg, cfg.reach)
    if seg is None:
        return None
    s, e = seg
    length = float(np.linalg.norm(e - s))
    if length < cfg.min_length:
        return None
    return HorizontalProbe((float(s[0]), float(s[1])), float(heading), length, z, label)


PALM_CLEARANCE = 0.01  # a sweeping palm passes this far above the remembered object's top


def scan_height(memory: VisualMemory) -> float:
    """Horizontal probes sweep with the fingertips at the task grasp height (>= 5 mm), and high
    enough that the palm, ``finger_length`` above the tips, clears the whole object: its
    FSR-less box leads the sensing finger, so only the finger may touch."""
    top = float(memory.geometry.points[:, 2].max())
    return memory.table_z + max(memory.task_grasp.z, 0.005, top - memory.finger.finger_length + PALM_CLEARANCE)


def lgws_scans(memory: VisualMemory, count: int, support_xy: float, reach: float | None = None,
               workspace: tuple[float, float, float, float] | None = None) -> list[HorizontalProbe]:
    """15 parallel scans over the visual workspace, each moving from high to low Y (the part
    of each within the arm's ``reach`` of its base and inside the ``workspace`` box: a large
    remembered object, or stray points in a noisy capture, put scans beyond the table's
    limits, and the executor refused them)."""
    r = memory.geometry.radius + support_xy
    ox, oy = memory.origin_xy
    half_pad = memory.finger.pad_width / 2.0
    xs = np.linspace(ox - r + half_pad, ox + r - half_pad, count)
    y0 = oy + r + memory.finger.thickness + 0.02
    length = 2 * (r + memory.finger.thickness + 0.02)
    z = scan_height(memory)
    out = []
    top, bottom = y0, y0 - length
    if workspace is not None:
        wx0, wx1, wy0, wy1 = workspace
        top, bottom = min(top, wy1), max(bottom, wy0)
    for i, x in enumerate(xs):
        if workspace is not None and not wx0 <= x <= wx1:
            continue
        seg = clip_to_disc(np.array([x, top]), np.array([x, bottom]), reach) if top > bottom else None
        if seg is not None:
            (sx, sy), (_, ey) = seg
            out.append(HorizontalProbe((float(sx), float(sy)), -math.pi / 2, float(sy - ey), z, f"lgws scan {i + 1}"))
    return out


def horizontal_candidates(poses: np.ndarray, w: np.ndarray, memory: VisualMemory, explored: np.ndarray,
                          cfg: CandidateConfig) -> list[HorizontalProbe]:
    """8 directions x 3 weighted-quantile lines, then surface routes, at most ``max_horizontal``."""
    z = scan_height(memory)
    r = memory.geometry.radius + cfg.clearance + memory.finger.thickness
    out: list[HorizontalProbe] = []
    for k in range(cfg.n_directions):
        heading = 2 * np.pi * k / cfg.n_directions
        d = np.array([np.cos(heading), np.sin(heading)])
        n = np.array([-d[1], d[0]])
        along, lat = poses[:, :2] @ d, poses[:, :2] @ n
        for qv, l in zip(cfg.quantiles, weighted_quantile(lat, w, cfg.quantiles)):
            p = _line(along.min() - r, along.max() + r, float(l), heading, z,
                      f"line {np.degrees(heading):.0f}deg q{qv:.2f}", cfg)
            if p is not None:
                out.append(p)
    # Surface routes: sweep straight at wall patches, least explored first.
    mean, std = weighted_pose_stats(poses, w)
    cen, nrm = memory.geometry.patch_summary()
    horiz = np.hypot(nrm[:, 0], nrm[:, 1])
    walls = np.flatnonzero(horiz > 0.6)
    walls = walls[np.argsort(explored[walls], kind="stable")]
    c, s = np.cos(mean[2]), np.sin(mean[2])
    rot = np.array([[c, -s], [s, c]])
    for p in walls:
        if len(out) >= cfg.max_horizontal:
            break
        nw = rot @ (nrm[p, :2] / horiz[p])
        pw = rot @ cen[p, :2] + mean[:2]
        heading = float(np.arctan2(-nw[1], -nw[0]))
        d = -nw
        n = np.array([-d[1], d[0]])
        a = pw @ d
        spread = float(np.hypot(std[0], std[1]))
        probe = _line(a - (memory.geometry.radius + spread + r), a + memory.geometry.radius,
                      float(pw @ n), heading, z, f"route patch {p}", cfg)
        if probe is not None:
            out.append(probe)
    return out[: cfg.max_horizontal]


def vertical_candidates(poses: np.ndarray, w: np.ndarray, memory: VisualMemory, cfg: CandidateConfig,
                        cov: CoverageConfig) -> list[VerticalProbe]:
    """Descents at distinct hypothesis-induced grasps, heaviest first, at most ``max_vertical``,
    less those the belief expects to hit with more than ``max_vertical_hit`` of its mass: such
    a hit rejects only the little mass that predicted a miss, and is what happens (the
    airplane's fingers land on a wing again and again), while the score, which values what a
    miss would remove, would keep choosing them."""
    g = induced_grasps(poses, memory.task_grasp, memory.table_z)
    top = np.argsort(-w, kind="stable")[: cov.max_grasp_set]
    if cfg.workspace is not None:
        x0, x1, y0, y1 = cfg.workspace
        top = top[(g[top, 0] >= x0) & (g[top, 0] <= x1) & (g[top, 1] >= y0) & (g[top, 1] <= y1)]
    if cfg.reach is not None:
        top = top[np.hypot(g[top, 0], g[top, 1]) <= cfg.reach]
    near = compatible(g[top], g[top], cov)
    # Greedy suppression over candidates (not particles): heaviest first, no two compatible.
    free = np.ones(len(top), bool)
    chosen: list[int] = []
    for k in range(len(top)):
        if len(chosen) >= cfg.max_vertical:
            break
        if free[k]:
            chosen.append(int(top[k]))
            free &= ~near[k]
    probes = [VerticalProbe(Grasp(*map(float, g[i])), float(g[i, 2] + memory.finger.approach_height),
                            f"descent at hypothesis {i}") for i in chosen]
    if not probes:
        return probes
    hit, _, _ = memory.model.descents(poses, probes, patches=False)
    p_hit = (w @ hit) / w.sum()
    return [q for q, p in zip(probes, p_hit) if p <= cfg.max_vertical_hit]


def motion_time(probe: Probe, from_xy: np.ndarray, cfg: CandidateConfig) -> float:
    """Estimated seconds to reach, run and leave a probe."""
    if isinstance(probe, HorizontalProbe):
        start, length = np.asarray(probe.start), probe.length
    else:
        start, length = np.array([probe.grasp.x, probe.grasp.y]), probe.length
    return float(np.linalg.norm(start - from_xy) / cfg.transit_speed + length / cfg.sweep_speed + cfg.overhead_s)
