"""What each pose hypothesis predicts a probe would sense, for many hypotheses and probes at once.

The same predictions serve the miss update (reject what a miss contradicts), the stored free
space, and the miss-exclusion mass of the probe score, so the score measures exactly what an
update would remove.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import numpy as np

from .geometry import RememberedGeometry
from .se2 import to_object_frame
from .types import ContactObservation, FingerGeometry, Grasp, HorizontalProbe, VerticalProbe

_CHUNK = 2048  # hypothesis x probe pairs per block; bounds memory at large N


def finger_centres(grasp: Grasp, opening: float, finger: FingerGeometry) -> np.ndarray:
    """World xy of the two finger centres of an open grasp, ``(2, 2)``."""
    u = np.array([np.cos(grasp.yaw), np.sin(grasp.yaw)])
    off = (opening / 2.0 + finger.thickness / 2.0) * u
    c = np.array([grasp.x, grasp.y])
    return np.stack((c + off, c - off))


def closing_sweeps(grasp: Grasp, finger: FingerGeometry) -> tuple[HorizontalProbe, HorizontalProbe]:
    """The two fingers closing from the grasp's opening to the centre, as horizontal sweeps."""
    a, b = finger_centres(grasp, grasp.width, finger)
    half = grasp.width / 2.0
    return (
        HorizontalProbe((float(a[0]), float(a[1])), grasp.yaw + np.pi, half, grasp.z, "close-a"),
        HorizontalProbe((float(b[0]), float(b[1])), grasp.yaw, half, grasp.z, "close-b"),
    )


def footprint_samples(grasp: Grasp, finger: FingerGeometry, shrink: float = 0.0,
                      n_u: int = 2, n_v: int = 4) -> np.ndarray:
    """World xy sample points covering both fingertip footprints (less ``shrink``).

    The default 2 x 4 grid per finger leaves at most 9 mm between samples across the pad: no
    object feature the planner cares about is that narrow. An exact oracle asks for more.
    """
    u = np.array([np.cos(grasp.yaw), np.sin(grasp.yaw)])
    v = np.array([-u[1], u[0]])
    au = np.linspace(-0.5, 0.5, n_u) * max(finger.thickness - 2 * shrink, 0.0)
    av = np.linspace(-0.5, 0.5, n_v) * max(finger.pad_width - 2 * shrink, 0.0)
    grid = (au[:, None, None] * u + av[None, :, None] * v).reshape(-1, 2)
    return (finger_centres(grasp, grasp.width, finger)[:, None, :] + grid[None]).reshape(-1, 2)


def palm_samples(grasp: Grasp, finger: FingerGeometry, shrink: float = 0.0, spacing: float = 0.009) -> np.ndarray:
    """World xy sample points covering the palm box's footprint (centred on the grasp, long
    axis along the closing axis), at most ``spacing`` apart."""
    return palm_grid(np.array([[grasp.x, grasp.y]]), np.array([grasp.yaw]), finger, shrink, spacing)[0]


def palm_grid(centres: np.ndarray, yaws: np.ndarray, finger: FingerGeometry, shrink: float = 0.0,
              spacing: float = 0.009) -> np.ndarray:
    """``palm_samples`` for many grasp centres ``(M, 2)`` and yaws ``(M,)`` at once: ``(M, S, 2)``."""
    along, across = max(finger.palm_along - 2 * shrink, 0.0), max(finger.palm_across - 2 * shrink, 0.0)
    au = np.linspace(-0.5, 0.5, int(np.ceil(along / spacing)) + 1) * along
    av = np.linspace(-0.5, 0.5, int(np.ceil(across / spacing)) + 1) * across
    a, b = (g.ravel() for g in np.meshgrid(au, av, indexing="ij"))
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    return np.stack((centres[:, :1] + a * c - b * s, centres[:, 1:2] + a * s + b * c), -1)


def wrist_contact(centre, yaw: float, width: float, z: float, finger: FingerGeometry) -> ContactObservation:
    """What a wrist-FT stop of the open hand at fingertip height ``z`` says: one of the two
    fingertips touched a top at ``z``, or the palm touched one ``finger_length`` higher."""
    u = np.array([math.cos(yaw), math.sin(yaw)])
    c = np.asarray(centre, float)[:2]
    off = (width / 2 + finger.thickness / 2) * u
    tips = np.array([[*(c + off), z], [*(c - off), z]])
    g = Grasp(float(c[0]), float(c[1]), z, yaw, width)
    spacing = 0.009
    palm = palm_samples(g, finger, spacing=spacing)
    zp = z + finger.finger_length
    palm_obs = ContactObservation(np.column_stack((palm, np.full(len(palm), zp))), spacing / math.sqrt(2), zp, zp)
    return ContactObservation(tips, math.hypot(finger.thickness, finger.pad_width) / 2, z, z, (palm_obs,))


def swept_volume(probe, finger: FingerGeometry) -> list[dict]:
    """The volume the whole hand sweeps, as oriented boxes (world frame, for logs and plots):
    centre xy, heading of the box's long axis, half extents, z range and what sweeps it. A
    sweep moves the closed hand: the leading finger (its FSR pad senses) and the palm above
    it; a descent lowers both open fingers and the palm from the start height."""
    top = finger.finger_length + finger.palm_height
    if isinstance(probe, HorizontalProbe):
        c = np.asarray(probe.start) + probe.length / 2 * probe.direction
        palm = c - (finger.thickness / 2) * probe.direction  # the TCP trails the leading finger's centre
        return [{"part": "finger", "centre": c.round(5).tolist(), "heading": probe.heading,
                 "half_extents": [probe.length / 2 + finger.thickness / 2, finger.pad_width / 2],
                 "z": [probe.z, probe.z + finger.finger_length]},
                {"part": "palm", "centre": palm.round(5).tolist(), "heading": probe.heading,
                 "half_extents": [probe.length / 2 + finger.palm_along / 2, finger.palm_across / 2],
                 "z": [probe.z + finger.finger_length, probe.z + top]}]
    g = probe.grasp
    fingers = [{"part": "finger", "centre": c.round(5).tolist(), "heading": g.yaw,
                "half_extents": [finger.thickness / 2, finger.pad_width / 2],
                "z": [g.z, probe.z_start + finger.finger_length]} for c in finger_centres(g, g.width, finger)]
    return fingers + [{"part": "palm", "centre": [round(g.x, 5), round(g.y, 5)], "heading": g.yaw,
                       "half_extents": [finger.palm_along / 2, finger.palm_across / 2],
                       "z": [g.z + finger.finger_length, probe.z_start + top]}]


@dataclass
class ProbeModel:
    geometry: RememberedGeometry
    table_z: float
    finger: FingerGeometry = FingerGeometry()
    z_clearance: float = 0.002  # a column must rise this far above the fingertip to be touched

    def sweeps(self, poses: np.ndarray, probes: list[HorizontalProbe], shrink: float = 0.0):
        """Predicted first contact of each horizontal probe under each pose.

        Returns ``hit (N, Q)``, ``travel (N, Q)`` (inf where no contact) and the touched
        ``patch (N, Q)`` (-1 where none). ``shrink`` narrows the finger and shortens the
        sweep, so free-space tests tolerate small geometric error.
        """
        n, q = len(poses), len(probes)
        hit = np.zeros((n, q), bool)
        travel = np.full((n, q), np.inf)
        patch = np.full((n, q), -1, np.int64)
        by_z: dict[float, list[int]] = {}
        for k, p in enumerate(probes):
            by_z.setdefault(round(p.z, 5), []).append(k)
        hw = self.finger.pad_width / 2.0 - shrink
        ht = self.finger.thickness / 2.0
        for z, ks in by_z.items():
            pts, lab = self.geometry.outline(z - self.table_z + self.z_clearance)
            if len(pts) == 0:
                continue
            pts_t = np.ascontiguousarray(pts.T, dtype=np.float32)
            d = np.array([probes[k].direction for k in ks])  # (q, 2)
            nrm = np.array([probes[k].normal for k in ks])
            s = np.array([probes[k].start for k in ks])
            length = np.array([probes[k].length for k in ks]) - shrink
            axes = np.stack((d, nrm), 1)  # (q, 2 axes, 2)
            step = max(1, _CHUNK // len(ks))
            for i0 in range(0, n, step):
                pz = poses[i0:i0 + step]
                m = len(pz)
                c, si = np.cos(pz[:, 2]), np.sin(pz[:, 2])
                # Probe axes in each hypothesis's object frame, (m, q, 2 axes, 2).
                ax_o = np.stack((c[:, None, None] * axes[None, ..., 0] + si[:, None, None] * axes[None, ..., 1],
                                 -si[:, None, None] * axes[None, ..., 0] + c[:, None, None] * axes[None, ..., 1]), -1)
                # Pose origin in probe coordinates (along, lateral), (m, q, 2).
                off = np.einsum("mqk,qak->mqa", pz[:, None, :2] - s[None], axes).astype(np.float32)
                proj = (ax_o.reshape(-1, 2).astype(np.float32) @ pts_t).reshape(m, len(ks), 2, -1)
                proj += off[..., None]
                a, lat = proj[:, :, 0], proj[:, :, 1]
                away = np.abs(lat) > hw
                away |= a < -ht
                np.copyto(a, np.float32(np.inf), where=away)
                j = np.argmin(a, axis=-1)
                first = np.take_along_axis(a, j[..., None], -1)[..., 0].astype(float)
                tr = np.maximum(first - ht, 0.0)
                h = tr <= length[None, :]
                hit[i0:i0 + m, ks] = h
                travel[i0:i0 + m, ks] = np.where(h, tr, np.inf)
                patch[i0:i0 + m, ks] = np.where(h, lab[j], -1)
        return hit, travel, patch

    def descents(self, poses: np.ndarray, probes: list[VerticalProbe], shrink: float = 0.0,
                 dense: bool = False, patches: bool = True):
        """Predicted first contact of each vertical probe: ``hit``, the world fingertip height
        it stops at (``top``), ``patch`` (None unless ``patches``).

        The hand stops where a fingertip meets a top, or where the palm, ``finger_length``
        above the tips, meets one: the reading is the tip height either way. The palm is
        looked at only where the remembered object rises that high. ``dense`` samples the
        footprints every ~5 mm instead of ~9 mm, for tests that must not miss a sliver of the
        object under a fingertip edge.
        """
        n, q = len(poses), len(probes)
        grid = (4, 8) if dense else (2, 4)
        samples = np.concatenate([footprint_samples(p.grasp, self.finger, shrink, *grid) for p in probes])
        ns = len(samples) // max(q, 1)
        zg = np.array([p.grasp.z for p in probes]) - self.table_z
        lift = self.finger.finger_length
        palm = bool(q) and float(zg.min()) + lift < float(self.geometry.points[:, 2].max()) + self.z_clearance
        if palm:
            spacing = 0.005 if dense else 0.009
            psamples = np.concatenate([palm_samples(p.grasp, self.finger, shrink, spacing) for p in probes])
            nps = len(psamples) // q
        hm = self.geometry.heightmap
        top = np.empty((n, q))
        patch = np.empty((n, q), np.int64)
        step = max(1, _CHUNK // max(q, 1))
        for i0 in range(0, n, step):
            obj = to_object_frame(poses[i0:i0 + step], samples)
            m = len(obj)
            if not patches and not palm:
                top[i0:i0 + step] = hm.heights(obj).reshape(m, q, ns).max(axis=-1)
                continue
            h, lab = hm.lookup(obj)
            h, lab = h.reshape(m, q, ns), lab.reshape(m, q, ns)
            if palm:  # the palm's tops, as the tip heights they would stop the hand at
                hp, lp = hm.lookup(to_object_frame(poses[i0:i0 + step], psamples))
                h = np.concatenate((h, hp.reshape(m, q, nps) - lift), axis=-1)
                lab = np.concatenate((lab, lp.reshape(m, q, nps)), axis=-1)
            j = np.argmax(h, axis=-1)
            top[i0:i0 + step] = np.take_along_axis(h, j[..., None], -1)[..., 0]
            patch[i0:i0 + step] = np.take_along_axis(lab, j[..., None], -1)[..., 0]
        hit = top > zg[None, :] + self.z_clearance + shrink
        return hit, np.where(hit, top + self.table_z, -np.inf), np.where(hit, patch, -1) if patches else None

    def hits(self, poses: np.ndarray, probes: list, shrink: float = 0.0,
             dense: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Predicted hit and touched patch for a mixed list of probes, ``(N, Q)`` each.

        A positive ``shrink`` makes the fingers smaller (free-space tests that may only reject
        what surely intersects); a negative one larger (tests that something is surely there).
        """
        hit, patch, _ = self.outcomes(poses, probes, shrink, dense)
        return hit, patch

    def outcomes(self, poses: np.ndarray, probes: list, shrink: float = 0.0,
                 dense: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``hits`` and, for each hit, what the probe would read, ``(N, Q)``: a sweep's travel
        to the contact, a descent's contact height (world), m; nan where it misses."""
        hit = np.zeros((len(poses), len(probes)), bool)
        patch = np.full((len(poses), len(probes)), -1, np.int64)
        reading = np.full((len(poses), len(probes)), np.nan)
        for cls, fn in ((HorizontalProbe, self.sweeps), (VerticalProbe, partial(self.descents, dense=dense))):
            ks = [k for k, p in enumerate(probes) if isinstance(p, cls)]
            if ks:
                h, value, lab = fn(poses, [probes[k] for k in ks], shrink)
                hit[:, ks] = h
                patch[:, ks] = lab
                reading[:, ks] = np.where(h, value, np.nan)
        return hit, patch, reading

    def _any_height_in(self, z_range: tuple[float, float]) -> bool:
        """Whether any remembered point lies at a world height in ``z_range`` (a palm contact
        on an object lower than the fingers are long: none can)."""
        z = self.geometry.points[:, 2] + self.table_z
        return bool(np.any((z >= z_range[0]) & (z <= z_range[1])))

    def match_contact(self, poses: np.ndarray, points: np.ndarray, radius: float,
                      z_range: tuple[float, float] | None) -> np.ndarray:
        """xy residual from each pose's nearest explaining remembered point to a contact.

        ``points`` are the candidate contact points (world, ``(K, 3)``); the residual is the
        smallest over candidates. Points outside ``z_range`` (world heights) cannot explain
        it. Returns ``(N,)`` with inf where nothing lies within ``radius``.
        """
        if z_range is not None and not self._any_height_in(z_range):
            return np.full(len(poses), np.inf)
        obj = to_object_frame(poses, points[:, :2]).reshape(-1, 2)
        k = 1 if z_range is None else int(min(16, len(self.geometry.points)))  # more: some may be at other heights
        dist, idx = self.geometry.tree_xy.query(obj, k=k, distance_upper_bound=radius)
        dist = dist.reshape(len(obj), k)
        idx = idx.reshape(len(obj), k)
        if z_range is not None:
            z = np.append(self.geometry.points[:, 2] + self.table_z, np.nan)[idx]
            dist = np.where((z >= z_range[0]) & (z <= z_range[1]), dist, np.inf)
        return dist.min(axis=1).reshape(len(poses), len(points)).min(axis=1)

    def contact_excess(self, poses: np.ndarray, points: np.ndarray, radius_xy: float, radius: float,
                       z_range: tuple[float, float] | None) -> np.ndarray:
        """``max(match_contact(...) - radius_xy, 0)``, the same numbers, found faster: a pose
        with a candidate surely within ``radius_xy`` of the remembered points is 0 without a
        query, and a candidate surely beyond ``radius`` is not queried (``DistanceBounds``).
        A palm contact has hundreds of candidates per pose, and most are decided so."""
        if z_range is not None and not self._any_height_in(z_range):
            return np.full(len(poses), np.inf)
        bounds = self.geometry.xy_distance_bounds
        tol = 1e-9  # beyond the KD-tree's own rounding
        if radius + tol >= bounds.margin:
            return np.maximum(self.match_contact(poses, points, radius, z_range) - radius_xy, 0.0)
        lo, hi = bounds.bounds(to_object_frame(poses.astype(np.float32), points[:, :2].astype(np.float32)))
        out = np.full(len(poses), np.inf)
        if z_range is None:  # a surely-near candidate decides; with heights, a near point may be at another
            zero = (hi <= radius_xy - tol).any(axis=1)
            out[zero] = 0.0
            lo[zero] = np.inf
        pi, ki = np.nonzero(lo <= radius + tol)
        if len(pi):
            # The pairs in each pose's frame, computed as to_object_frame does (the same numbers).
            c, sn = np.cos(poses[:, 2])[pi], np.sin(poses[:, 2])[pi]
            dx, dy = points[ki, 0] - poses[pi, 0], points[ki, 1] - poses[pi, 1]
            ask = np.stack((c * dx + sn * dy, -sn * dx + c * dy), axis=-1)
            k = 1 if z_range is None else int(min(16, len(self.geometry.points)))
            dist, idx = self.geometry.tree_xy.query(ask, k=k, distance_upper_bound=radius)
            dist = dist.reshape(len(ask), k)
            if z_range is not None:
                z = np.append(self.geometry.points[:, 2] + self.table_z, np.nan)[idx.reshape(len(ask), k)]
                dist = np.where((z >= z_range[0]) & (z <= z_range[1]), dist, np.inf)
            r = np.full(len(poses), np.inf)
            np.minimum.at(r, pi, dist.min(axis=1))
            found = np.isfinite(r)
            out[found] = np.maximum(r[found] - radius_xy, 0.0)
        return out
