"""Top-down antipodal grasp proposal on the partial cloud, restricted to the grounded region.

A candidate is a grasp centre in the region and a closing-axis yaw. Along the closing line, at
the fingertip height, the material run through the centre gives the two contact points (the
opposing point must lie within the 140 mm stroke); the footprint outline's normals there must
lie inside the friction cone of the closing direction; both finger boxes, opened a clearance
beyond the contacts, must descend without touching the cloud and stay above the table, and the
palm box ``finger_length`` above the tips must clear everything under it.
Survivors are ranked by friction alignment, pad coverage and closeness to the region's centre.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .geometry import HeightMap, build_heightmap
from .probe_model import palm_grid
from .types import FingerGeometry, Grasp


@dataclass(frozen=True)
class ProposalConfig:
    mu: float = 0.5  # friction coefficient for the cone test
    clearance: float = 0.012  # each finger opens this far beyond its contact
    samples: int = 300
    yaws: int = 12
    min_tip_height: float = 0.003  # fingertips never lower than this above the table
    finger_margin: float = 0.002  # the collision test inflates each finger box by this much
    part_base_margin: float = 0.008  # a part's lowest seen points less this are where it starts
    seed: int = 0


@dataclass(frozen=True)
class ScoredGrasp:
    grasp: Grasp  # world frame
    score: float
    contact_width: float

    def to_dict(self) -> dict:
        return {"grasp": self.grasp.to_dict(), "score": round(self.score, 4),
                "contact_width": round(self.contact_width, 5)}


class GraspProposer(ABC):
    @abstractmethod
    def propose(self, points: np.ndarray, region: np.ndarray, table_z: float) -> list[ScoredGrasp]:
        """Ranked world-frame grasps on ``points`` (object cloud) inside ``region`` (a mask)."""


def _outline_normals(hm: HeightMap, z: float) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals of the footprint taller than ``z`` (per cell), from the gradient of
    the smoothed occupancy."""
    occ = ndimage.gaussian_filter((hm.height > z).astype(float), 1.5)
    gx, gy = ndimage.sobel(occ, 0), ndimage.sobel(occ, 1)
    norm = np.hypot(gx, gy) + 1e-12
    return -gx / norm, -gy / norm


class AntipodalProposer(GraspProposer):
    def __init__(self, finger: FingerGeometry | None = None, cfg: ProposalConfig | None = None):
        self.finger = finger or FingerGeometry()
        self.cfg = cfg or ProposalConfig()

    # long: the antipodal search's stages in order (sample, pair, filter, score); each needs the last's arrays
    def propose(self, points: np.ndarray, region: np.ndarray, table_z: float) -> list[ScoredGrasp]:
        f, cfg = self.finger, self.cfg
        if region.sum() == 0:
            raise ValueError("grasp proposal: the grounded region holds no points")
        rel = points - [0.0, 0.0, table_z]
        hm = build_heightmap(rel, region.astype(np.int64), 0.002)
        rng = np.random.default_rng(cfg.seed)
        reg = rel[region]
        centres = reg[rng.choice(len(reg), size=min(cfg.samples, len(reg)), replace=False), :2]
        centres = np.vstack((reg[:, :2].mean(axis=0), centres))
        yaws = np.arange(cfg.yaws) * np.pi / cfg.yaws
        c = np.repeat(centres, len(yaws), 0)
        yaw = np.tile(yaws, len(centres))
        u = np.stack((np.cos(yaw), np.sin(yaw)), 1)
        v = np.stack((-u[:, 1], u[:, 0]), 1)
        h_c, lab_c = hm.lookup(c)
        ok = np.isfinite(h_c) & (lab_c == 1)
        # Halfway up the part (from where it starts, for a part that does not reach the table,
        # such as a bottle's neck), at least 15 mm below its top.
        base = max(0.0, float(np.quantile(reg[:, 2], 0.05)) - cfg.part_base_margin)
        z = np.maximum(cfg.min_tip_height, np.minimum(base + 0.5 * (h_c - base), h_c - 0.015))
        ok &= z >= base  # the fingertips on the part, not on what it stands on (a bottle's shoulder)
        # The whole hand must reach: the palm, finger_length above the tips, stays clear of
        # everything under its box, so a tall object is taken high on its body or its neck.
        if float(np.max(hm.height)) - f.finger_length + cfg.finger_margin > float(z[ok].min(initial=np.inf)):
            h_palm = hm.heights(palm_grid(c, yaw, f)).max(axis=1)
            z = np.maximum(z, h_palm - f.finger_length + cfg.finger_margin)
        else:  # the whole object is lower than the fingers are long: the palm clears it anywhere
            h_palm = np.full(len(c), float(np.max(hm.height)))
        reach = z < h_c - 0.002
        ok &= reach
        # Material along the closing line at the fingertip height: s in [-70, 70] mm.
        s = np.arange(-0.5 * f.max_opening, 0.5 * f.max_opening + 1e-9, 0.001)
        mid = len(s) // 2
        line = c[:, None, :] + s[None, :, None] * u[:, None, :]
        h_line, _ = hm.lookup(line)
        mat = h_line > (z + 0.002)[:, None]
        gap_right = ~mat[:, mid:]
        gap_left = ~mat[:, :mid + 1][:, ::-1]
        ok &= gap_right.any(axis=1) & gap_left.any(axis=1)  # the opposing side lies within the stroke
        s_b = s[mid + np.argmax(gap_right, axis=1)] - 0.001
        s_a = s[mid - np.argmax(gap_left, axis=1)] + 0.001
        width = s_b - s_a
        opening = width + 2 * cfg.clearance
        ok &= opening <= f.max_opening
        centre = c + (0.5 * (s_a + s_b))[:, None] * u
        # Finger boxes: nothing above the fingertip height under either footprint, and nothing
        # in the clearance between finger and contact.
        half = (0.5 * opening + 0.5 * f.thickness)[:, None]
        m = cfg.finger_margin
        au = np.linspace(-1.0, 1.0, 5) * (0.5 * f.thickness + m)  # finger centre +- half + margin
        av = np.linspace(-1.0, 1.0, 7) * (0.5 * f.pad_width + m)
        for sign in (1.0, -1.0):
            base = centre + sign * half * u
            pts = (base[:, None, None, :] + au[None, :, None, None] * u[:, None, None, :]
                   + av[None, None, :, None] * v[:, None, None, :]).reshape(len(c), -1, 2)
            h, _ = hm.lookup(pts)
            ok &= ~np.any(h > z[:, None], axis=1)
        # Friction cone at both contacts (outline normals at the fingertip height).
        cone = np.cos(np.arctan(cfg.mu))
        align = np.ones(len(c))
        normals: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        for k in np.flatnonzero(ok):
            key = round(float(z[k]), 3)
            if key not in normals:
                normals[key] = _outline_normals(hm, key)
            nx, ny = normals[key]
            hit = []
            for sv, sign in ((s_a[k], -1.0), (s_b[k], 1.0)):
                p = c[k] + sv * u[k]
                i, j = np.clip(((p - hm.origin) / hm.cell).astype(int), 0, np.array(nx.shape) - 1)
                hit.append(sign * (nx[i, j] * u[k, 0] + ny[i, j] * u[k, 1]))
            align[k] = min(hit)
            if align[k] < cone:
                ok[k] = False
        if not ok.any():
            if not reach[np.isfinite(h_c) & (lab_c == 1)].any():
                top = float(np.max(h_palm[np.isfinite(h_palm)], initial=0.0))
                raise ValueError(f"grasp proposal: the hand cannot reach the grounded part: with its palm clear "
                                 f"of the object ({1000 * top:.0f} mm tall under it), the "
                                 f"{1000 * f.finger_length:.0f} mm fingers end above every point of the part")
            raise ValueError("grasp proposal: no collision-free antipodal top-down grasp in the grounded region")
        # Pad coverage: material across the pad at both contacts' depth.
        cover = np.zeros(len(c))
        for off in (-0.35, 0.35):
            q = centre + off * f.pad_width * v
            hq, _ = hm.lookup(q)
            cover += (hq > z + 0.002) * 0.5
        dist = np.linalg.norm(centre - reg[:, :2].mean(axis=0), axis=1)
        score = np.where(ok, align + 0.5 * cover - dist / 0.05, -np.inf)
        order = np.argsort(-score)[: int(ok.sum())]
        return [ScoredGrasp(Grasp(float(centre[k, 0]), float(centre[k, 1]), float(z[k] + table_z),
                                  float(yaw[k]), float(opening[k])), float(score[k]), float(width[k]))
                for k in order[:20]]
