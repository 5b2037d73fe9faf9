"""The weighted SE(2) belief over the object pose and its hit/miss updates (paper, Sec. III-B).

Evidence is kept, not folded away: every free volume and every contact stays in the belief and
is re-applied to each new hypothesis, so successors and refilled particles must agree with the
whole history. Particles are kept roughly uniform over the consistent set; a particle's weight
is its contact likelihood (how closely its remembered surface explains each contact).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .config import BeliefConfig
from .probe_model import ProbeModel, closing_sweeps
from .se2 import weighted_pose_stats, wrap_angle
from .types import ContactObservation, Grasp, GraspOutcome, HorizontalProbe, Probe, ProbeOutcome, VerticalProbe


@dataclass(frozen=True)
class Contact:
    """A contact and the probe that made it (a horizontal one matches boundary points only)."""

    observation: ContactObservation
    probe: Probe


def truncated(probe: Probe, travel: float) -> Probe | None:
    """The first ``travel`` metres of a probe (None when that is nothing)."""
    if travel <= 1e-4:
        return None
    if isinstance(probe, HorizontalProbe):
        return replace(probe, length=min(travel, probe.length))
    return replace(probe, grasp=replace(probe.grasp, z=probe.z_start - min(travel, probe.length)))


@dataclass(frozen=True)
class BeliefSummary:
    n: int
    ess: float
    mean: tuple[float, float, float]
    std: tuple[float, float, float]

    def to_dict(self) -> dict:
        return {"n": self.n, "ess": round(self.ess, 2), "mean": [round(v, 5) for v in self.mean],
                "std": [round(v, 5) for v in self.std]}


class Belief:
    """N weighted pose hypotheses of the object frame, with the evidence that shaped them."""

    def __init__(self, model: ProbeModel, nominal_pose, cfg: BeliefConfig, rng: np.random.Generator,
                 *, estimate_yaw: bool = True):
        self.model = model
        self.nominal = np.asarray(nominal_pose, float)
        self.cfg = cfg
        self.rng = rng
        self.yaw_support = cfg.support_yaw if estimate_yaw else 0.0
        self.free: list[Probe] = []
        self.contacts: list[Contact] = []
        self.occupied: list[tuple[Probe, ...]] = []
        self.unexplained = 0  # contacts no hypothesis in the support could explain
        self.relaxed = 0.0  # how much every evidence margin was widened (``relax_step``)
        self.closing_pushed = False  # the nominal closing's free space was doubted (``closing_free_min``)
        self.poses = np.empty((0, 3))
        self.weights = np.empty(0)
        self.loglik = np.empty(0)  # each particle's contact log-likelihood (its unnormalised weight)

    # ----- consistency with the stored evidence -------------------------------------------
    def in_support(self, poses: np.ndarray) -> np.ndarray:
        d = poses - self.nominal
        return ((np.abs(d[:, 0]) <= self.cfg.support_xy) & (np.abs(d[:, 1]) <= self.cfg.support_xy)
                & (np.abs(wrap_angle(d[:, 2])) <= self.yaw_support + 1e-9))

    def _contact_radius(self, obs: ContactObservation) -> float:
        return obs.radius_xy + self.cfg.eps_c + self.relaxed

    @property
    def free_shrink(self) -> float:
        return self.cfg.free_shrink + self.relaxed

    def _z_range(self, obs: ContactObservation):
        if self.cfg.contact_model == "xy":
            return None
        return (obs.z_low - self.cfg.tol_z, obs.z_high + self.cfg.tol_z)

    def evidence_mark(self) -> tuple[int, int, int]:
        """How much evidence there is now (free probes, contacts, occupied sets), for ``check(since=)``."""
        return len(self.free), len(self.contacts), len(self.occupied)

    def check(self, poses: np.ndarray, since: tuple[int, int, int] = (0, 0, 0)) -> tuple[np.ndarray, np.ndarray]:
        """Which poses agree with all evidence, and their contact log-likelihood. ``since``:
        an ``evidence_mark()`` the poses are known to agree with; only the evidence added after
        it is checked, and the log-likelihood returned is that evidence's (the particles carry
        theirs, so an update checks them against the new probe alone)."""
        nf, nc, no = since
        ok = self.in_support(poses)
        loglik = np.zeros(len(poses))
        if len(self.free) > nf and ok.any():
            idx = np.flatnonzero(ok)
            hit, _ = self.model.hits(poses[idx], self.free[nf:], shrink=self.free_shrink)
            ok[idx[hit.any(axis=1)]] = False
        for c in self.contacts[nc:]:
            idx = np.flatnonzero(ok)
            if idx.size == 0:
                break
            # Flat across the sensor's own uncertainty (a pad-centre report could be anywhere
            # on the pad), Gaussian beyond it; the best-explained of the contact's options counts.
            excess = np.full(len(idx), np.inf)
            for obs in c.observation.options():
                excess = np.minimum(excess, self.model.contact_excess(
                    poses[idx], obs.points, obs.radius_xy, self._contact_radius(obs), self._z_range(obs)))
            found = np.isfinite(excess)
            ok[idx[~found]] = False
            if self.cfg.contact_sigma > 0:
                loglik[idx] += np.where(found, -0.5 * (excess / self.cfg.contact_sigma) ** 2, 0.0)
        for probes in self.occupied[no:]:
            idx = np.flatnonzero(ok)
            if idx.size == 0:
                break
            hit, _ = self.model.hits(poses[idx], list(probes), shrink=-self.free_shrink, dense=True)
            ok[idx[~hit.any(axis=1)]] = False
        return ok, loglik

    # ----- proposals -----------------------------------------------------------------------
    def _uniform(self, n: int, rng=None) -> np.ndarray:
        m = max(int(np.ceil(np.log2(max(n, 2)))), 1)
        from scipy.stats import qmc  # here, not at the top: scipy.stats takes 0.4 s to import in every process
        u = qmc.Sobol(3, scramble=True, seed=self.rng if rng is None else rng).random_base2(m)[:n] * 2.0 - 1.0
        scale = np.array([self.cfg.support_xy, self.cfg.support_xy, self.yaw_support])
        return self.nominal + u * scale

    def _jittered(self, n: int, sxy: float, syaw: float) -> np.ndarray:
        w = self.weights / self.weights.sum()
        parents = self.poses[self.rng.choice(len(self.poses), size=n, p=w)]
        noise = self.rng.normal(size=(n, 3)) * np.array([sxy, sxy, syaw if self.yaw_support > 0 else 0.0])
        return parents + noise

    def _successors(self, contact: Contact, n: int) -> np.ndarray:
        """Eq. (2): poses that put a remembered surface point on the contact (on one of its
        options, shared out evenly among those some remembered point can explain)."""
        pairs = []
        for obs in contact.observation.options():
            if isinstance(contact.probe, HorizontalProbe):
                cand, _ = self.model.geometry.outline(contact.probe.z - self.model.table_z + self.model.z_clearance)
            else:
                pts = self.model.geometry.points
                zr = self._z_range(obs)
                if zr is not None:
                    zw = pts[:, 2] + self.model.table_z
                    pts = pts[(zw >= zr[0]) & (zw <= zr[1])]
                cand = pts[:, :2]
            if len(cand):
                pairs.append((cand, obs))
        if not pairs or n <= 0:
            return np.empty((0, 3))
        shares = np.diff(np.linspace(0, n, len(pairs) + 1).round().astype(int))
        return np.concatenate([self._place(cand, obs, m) for (cand, obs), m in zip(pairs, shares)])

    def _place(self, cand: np.ndarray, obs: ContactObservation, n: int) -> np.ndarray:
        """``n`` poses, each putting one of the candidate object-frame points ``cand`` on a point
        of the observation (within its radius)."""
        n_uni = int(round(n * self.cfg.uniform_fraction)) if len(self.poses) else n
        yaw = self.nominal[2] + self.rng.uniform(-1, 1, n_uni) * self.yaw_support
        if n - n_uni > 0:
            w = self.weights / self.weights.sum()
            pick = self.rng.choice(len(self.poses), size=n - n_uni, p=w)
            spread = np.radians(2.0) if self.yaw_support > 0 else 0.0
            yaw = np.concatenate((yaw, self.poses[pick, 2] + self.rng.normal(0, spread, n - n_uni)))
        p = cand[self.rng.integers(len(cand), size=n)]
        c = obs.points[self.rng.integers(len(obs.points), size=n), :2]
        ang = self.rng.uniform(0, 2 * np.pi, n)
        rad = obs.radius_xy * np.sqrt(self.rng.uniform(0, 1, n))
        c = c + np.stack((np.cos(ang), np.sin(ang)), 1) * rad[:, None]
        cs, sn = np.cos(yaw), np.sin(yaw)
        rp = np.stack((cs * p[:, 0] - sn * p[:, 1], sn * p[:, 0] + cs * p[:, 1]), 1)
        t = c - rp + self.rng.normal(0, self.cfg.eps_c / 2.0, (n, 2))
        return np.column_stack((t, yaw))

    def _motion_variants(self, poses: np.ndarray, probe: Probe, obs: ContactObservation) -> np.ndarray:
        """No-motion is the pose itself; add sliding, lateral translation and pivot interpretations."""
        if len(poses) == 0:
            return poses
        if isinstance(probe, HorizontalProbe):
            d, nrm = probe.direction, probe.normal
        else:
            d, nrm = np.array([1.0, 0.0]), np.array([0.0, 1.0])
        out = [poses + np.r_[s * self.cfg.slide * d, 0.0] for s in (-1.0, 1.0, 2.0)]
        out += [poses + np.r_[s * self.cfg.slide * nrm, 0.0] for s in (-1.0, 1.0)]
        if self.yaw_support > 0:
            c = obs.points[0, :2]
            for a in (-self.cfg.pivot, self.cfg.pivot):
                rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
                t = (poses[:, :2] - c) @ rot.T + c
                out.append(np.column_stack((t, poses[:, 2] + a)))
        return np.concatenate(out)

    # ----- set maintenance -----------------------------------------------------------------
    def _thin(self, pool: np.ndarray, n: int) -> np.ndarray:
        """Pick n of the pool spread evenly over the space it covers (one per 2 mm / 2 deg
        cell first), so the set stays close to uniform over the consistent poses however
        unevenly the proposals fell: a mode that drew few proposals keeps its share."""
        keys = np.floor(pool / np.array([0.002, 0.002, np.radians(2.0)])).astype(np.int64)
        _, inv = np.unique(keys, axis=0, return_inverse=True)
        inv = inv.ravel()
        order = self.rng.permutation(len(pool))
        # Rank of each proposal inside its cell, in random order: rank 0 first, then 1, ...
        sorted_cells = inv[order]
        by_cell = np.argsort(sorted_cells, kind="stable")
        first_of_cell = np.r_[0, np.flatnonzero(np.diff(sorted_cells[by_cell])) + 1]
        counts = np.diff(np.r_[first_of_cell, len(pool)])
        rank = np.empty(len(pool), np.int64)
        rank[by_cell] = np.arange(len(pool)) - np.repeat(first_of_cell, counts)
        pick = order[np.lexsort((self.rng.random(len(pool)), rank))[:n]]
        return pick

    def _set(self, pool: np.ndarray, loglik: np.ndarray):
        n = self.cfg.n_particles
        if len(pool) > n:
            keep = self._thin(pool, n)
            pool, loglik = pool[keep], loglik[keep]
        pool = pool.copy()
        pool[:, 2] = wrap_angle(pool[:, 2])
        self.poses, self.loglik = pool, loglik
        self.weights = np.exp(loglik - loglik.max()) if len(pool) else np.empty(0)
        if len(pool):
            self.weights /= self.weights.sum()

    def _refill(self):
        """Top the set back up to N with proposals that agree with all evidence."""
        n = self.cfg.n_particles
        levels = [(0.004, np.radians(4.0)), (0.0015, np.radians(1.5))]
        for r in range(self.cfg.refill_rounds):
            short = n - len(self.poses)
            if short <= 0:
                return
            m = max(4 * short, 64)
            props = [self._uniform(int(m * self.cfg.uniform_fraction) + (m if len(self.poses) == 0 else 0))]
            if len(self.poses):
                props.append(self._jittered(m, *levels[r % 2]))
            for c in self.contacts[-2:]:
                props.append(self._successors(c, m // 2))
            cand = np.concatenate(props)
            ok, loglik = self.check(cand)
            keep = np.flatnonzero(ok)[:short]
            self._set(np.concatenate((self.poses, cand[keep])), np.concatenate((self.loglik, loglik[keep])))

    def _rebuild(self, pool: np.ndarray, since: tuple[int, int, int] = (0, 0, 0), loglik=0.0):
        """The pool (known to agree with the evidence up to ``since``, with ``loglik`` from it)
        filtered by the rest, then topped up."""
        ok, more = self.check(pool, since)
        self._set(pool[ok], (loglik + more)[ok])
        self._refill()

    def _state(self):
        return self.poses, self.weights, self.loglik

    def _restore(self, state) -> None:
        self.poses, self.weights, self.loglik = state

    # ----- updates --------------------------------------------------------------------------
    def initialise(self, *, free=(), contacts=(), occupied=()):
        """B_0 from the nominal attempt's evidence: uniform over the support, then filtered."""
        self.free.extend(free)
        self.contacts.extend(contacts)
        self.occupied.extend(occupied)
        n = self.cfg.n_particles
        props = [self._uniform(4 * n)]
        for c in self.contacts:
            props.append(self._successors(c, self.cfg.successors_per_particle * n))
        self._rebuild(np.concatenate(props))

    def _hit_evidence(self, probe: Probe, outcome: ProbeOutcome):
        """A hit says: free space up to the contact, the surface reached right there (first
        contact), and a remembered point explaining the contact position."""
        margin = self.cfg.eps_c + self.cfg.free_shrink
        part = truncated(probe, outcome.travel - self.cfg.eps_c)
        free = [part] if part is not None else []
        reach = truncated(probe, outcome.travel + margin)
        occupied = [(reach,)] if reach is not None else []
        return free, Contact(outcome.contact, probe), occupied

    def update(self, probe: Probe, outcome: ProbeOutcome):
        """Apply one probe's hit or miss. Evidence no hypothesis in the support can explain is
        set aside (counted in ``unexplained``) rather than emptying the belief."""
        mark, previous = self.evidence_mark(), self._state()
        if not outcome.hit:
            self.free.append(probe)
            self._rebuild(self.poses, mark, self.loglik)
            if self.empty:
                self.free.pop()
                self.unexplained += 1
                self._restore(previous)
            return
        free, contact, occupied = self._hit_evidence(probe, outcome)
        n_free, _, n_occ = mark
        self.free.extend(free)
        self.occupied.extend(occupied)
        self.contacts.append(contact)
        n = self.cfg.n_particles
        new = np.concatenate((self._motion_variants(self.poses, probe, outcome.contact),
                              self._successors(contact, self.cfg.successors_per_particle * n)))
        ok_old, more = self.check(self.poses, mark)
        ok_new, loglik_new = self.check(new)
        pool = np.concatenate((self.poses, new))
        ok = np.concatenate((ok_old, ok_new))
        loglik = np.concatenate((self.loglik + more, loglik_new))
        if not ok.any():
            # Nothing near the current belief explains the contact: search the whole support,
            # then with every margin widened, a step at a time.
            pool, ok, loglik = self._search(contact)
        if not ok.any():
            # Still nothing: keep only the free space the probe swept, and say so.
            self.contacts.pop()
            del self.occupied[n_occ:]
            self.unexplained += 1
            self._rebuild(self.poses, mark, self.loglik)
            if self.empty:
                del self.free[n_free:]
                self._restore(previous)
            return
        self._set(pool[ok], loglik[ok])
        self._refill()

    def _search(self, contact: Contact):
        """Poses anywhere in the support that explain the whole history and ``contact`` (its
        successors proposed densely), widening the margins by ``relax_step`` (to ``relax_max``)
        while none do; the widening stays if it found one."""
        n, before = self.cfg.n_particles, self.relaxed
        while True:
            pool = np.concatenate((self.poses, self._uniform(8 * n),
                                   self._successors(contact, 4 * self.cfg.successors_per_particle * n)))
            ok, loglik = self.check(pool)
            if ok.any() or self.cfg.relax_step <= 0 or self.relaxed >= self.cfg.relax_max - 1e-12:
                break
            self.relaxed = min(self.relaxed + self.cfg.relax_step, self.cfg.relax_max)
        if not ok.any():
            self.relaxed = before
        return pool, ok, loglik

    def apply_grasp_outcome(self, grasp: Grasp, outcome: GraspOutcome, finger, approach_z: float):
        """Initialise from the nominal attempt (descent contact, closed on nothing, or dropped)."""
        descent = VerticalProbe(grasp, approach_z, "nominal-descent")
        if outcome.descent.hit:
            free, contact, occupied = self._hit_evidence(descent, outcome.descent)
            self.initialise(free=free, contacts=[contact], occupied=occupied)
            return
        sweeps = closing_sweeps(grasp, finger)
        if outcome.caught:
            self.initialise(free=[descent], occupied=[sweeps])
        elif self._share_left_free([descent, *sweeps]) < self.cfg.closing_free_min:
            self.closing_pushed = True
            self.initialise(free=[descent])
        else:
            self.initialise(free=[descent, *sweeps])

    def _share_left_free(self, probes: list) -> float:
        """The share of the support's poses (a fixed low-discrepancy draw, not the belief's own
        random stream) under which every probe's path is free."""
        poses = self._uniform(4 * self.cfg.n_particles, np.random.default_rng(0))
        hit, _ = self.model.hits(poses, probes, shrink=self.free_shrink)
        return float(np.mean(~hit.any(axis=1)))

    # ----- reading it -------------------------------------------------------------------------
    @property
    def empty(self) -> bool:
        return len(self.poses) == 0

    def summary(self) -> BeliefSummary:
        if self.empty:
            nan = float("nan")
            return BeliefSummary(0, 0.0, (nan, nan, nan), (nan, nan, nan))
        mean, std = weighted_pose_stats(self.poses, self.weights)
        ess = float(1.0 / np.sum(self.weights ** 2))
        return BeliefSummary(len(self.poses), ess, tuple(map(float, mean)), tuple(map(float, std)))
