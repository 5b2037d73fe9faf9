"""Recovery policies behind one interface: DA-GRD (PI, PS) and the baselines AG, LGWS, LGWS-A.

A policy starts from the nominal attempt's outcome, then alternates ``decide()`` (probe or
commit) and ``observe()`` (the probe's outcome). It never sees the object's true pose.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .belief import Belief
from .candidates import horizontal_candidates, lgws_scans, vertical_candidates
from .config import PlannerConfig
from .coverage import GraspChoice, best_grasp
from .memory import VisualMemory
from .probe_model import closing_sweeps, swept_volume
from .scoring import explored_update, score_candidates
from .se2 import weighted_pose_stats
from .types import LANDED_GRASP, Grasp, GraspOutcome, HorizontalProbe, Probe, ProbeOutcome, VerticalProbe


@dataclass
class Decision:
    """Either a probe to execute or a grasp to commit to (``probe is None``)."""

    probe: Probe | None = None
    grasp: Grasp | None = None
    coverage: float | None = None
    reason: str = ""
    info: dict = field(default_factory=dict)

    @property
    def commits(self) -> bool:
        return self.probe is None


class Policy(ABC):
    name: str = ""
    recovers: bool = True  # False: the episode ends with the nominal attempt
    overrides: Mapping = MappingProxyType({})  # a variant's settings over its configuration (read-only)
    support_yaw_cap: float | None = None  # the paper's variants keep its +-45 deg support whatever the trial's

    def __init__(self, cfg: PlannerConfig | None = None, rng: np.random.Generator | None = None):
        self.cfg = (cfg or PlannerConfig()).with_overrides(**self.overrides)
        if self.support_yaw_cap is not None and self.cfg.belief.support_yaw > self.support_yaw_cap:
            self.cfg = self.cfg.with_overrides(belief={"support_yaw": self.support_yaw_cap})
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.memory: VisualMemory | None = None
        self.probes_done = 0

    def begin(self, memory: VisualMemory, nominal: GraspOutcome) -> None:
        self.memory = memory
        self.probes_done = 0

    @abstractmethod
    def decide(self, force_commit: bool = False) -> Decision:
        """The next probe, or the grasp to execute (always a grasp when ``force_commit``)."""

    def observe(self, probe: Probe, outcome: ProbeOutcome) -> None:
        self.probes_done += 1

    def belief_summary(self) -> dict | None:
        return None

    def particles(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The current hypotheses (poses of O) and weights, for logs and plots."""
        return None

    @property
    def budget(self) -> int:
        return self.cfg.probe_budget

    @property
    def retries_landed_grasp(self) -> bool:
        """Whether a committed grasp that lands on the object is observed as a probe's hit and
        planning goes on (DA-GRD with ``retry_landed_grasp``); the baselines end there."""
        return False


class StaleGrasp(Policy):
    """AG: execute the stale visual grasp; no tactile recovery."""

    name = "ag"
    recovers = False

    def decide(self, force_commit: bool = False) -> Decision:
        return Decision(grasp=self.memory.stale_grasp, reason="stale grasp")


class _SE2Policy(Policy):
    """Shared by DA-GRD and LGWS-A: the SE(2) belief with DA-GRD's hit model."""

    def begin(self, memory: VisualMemory, nominal: GraspOutcome) -> None:
        super().begin(memory, nominal)
        self.belief = Belief(memory.model, memory.nominal_pose, self.cfg.belief, self.rng)
        self.belief.apply_grasp_outcome(memory.stale_grasp, nominal, memory.finger, memory.approach_z)

    def observe(self, probe: Probe, outcome: ProbeOutcome) -> None:
        super().observe(probe, outcome)
        self.belief.update(probe, outcome)

    def belief_summary(self) -> dict | None:
        return {**self.belief.summary().to_dict(), "unexplained_contacts": self.belief.unexplained,
                "relaxed_m": self.belief.relaxed, "closing_pushed": self.belief.closing_pushed}

    def particles(self):
        return self.belief.poses, self.belief.weights

    def _choice(self) -> GraspChoice:
        return best_grasp(self.memory.grasp_poses(self.belief.poses), self.belief.weights, self.memory.task_grasp,
                          self.memory.table_z, self.cfg.coverage, clear=self._clear)

    descent_margin = 0.0  # how far the fingers must miss the remembered shape for a clear descent

    def _clear(self, grasps: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """``(A, N)``: the remembered shape at each pose leaves room for each grasp's descent,
        its fingertips sampled densely (a finger clipping a wing's edge by a few millimetres
        stops the descent as surely as one landing on it; 2 mm larger fingertips everywhere
        were tried: one point more lift, 0.4 more probes over 100 episodes), and by
        ``descent_margin`` more."""
        z0 = self.memory.approach_z
        probes = [VerticalProbe(Grasp(*map(float, a)), z0) for a in grasps]
        hit, _, _ = self.memory.model.descents(poses, probes, shrink=-self.descent_margin, dense=True, patches=False)
        return ~hit.T


class DAGRD(_SE2Policy):
    """DA-GRD pose-insensitive (PI): stop once one grasp covers tau_g of the belief."""

    name = "da-grd-pi"

    def begin(self, memory: VisualMemory, nominal: GraspOutcome) -> None:
        super().begin(memory, nominal)
        self.descent_margin = 0.0
        self.explored = np.zeros(memory.geometry.n_patches)
        self.history: list[Probe] = []
        self.at_xy = np.array([memory.stale_grasp.x, memory.stale_grasp.y])
        self.coverages: list[float] = []  # the best grasp's coverage at each decision
        self.landed_untouched = False  # a grasp landed and no touch has followed it yet

    @property
    def retries_landed_grasp(self) -> bool:
        return self.cfg.retry_landed_grasp

    def stalled(self) -> bool:
        k = self.cfg.stall_probes
        c = self.coverages
        return (k > 0 and len(c) > k and c[-1] >= self.cfg.stall_coverage
                and max(c[-k:]) < max(c[:-k]) + self.cfg.stall_gain)

    def should_stop(self, choice: GraspChoice) -> bool:
        return choice.coverage >= self.cfg.coverage.tau_g

    def decide(self, force_commit: bool = False) -> Decision:
        if self.belief.empty:
            return Decision(grasp=self.memory.stale_grasp, reason="belief empty: stale grasp")
        choice = self._choice()
        self.coverages.append(choice.coverage)
        info = {"choice": choice.to_dict()}
        if self.landed_untouched and self.cfg.probe_after_landing:
            info["touch_after_landing"] = True  # no commit before a touch
        elif self.should_stop(choice):
            return Decision(grasp=choice.grasp, coverage=choice.coverage, reason="stopping rule", info=info)
        elif self.stalled():
            return Decision(grasp=choice.grasp, coverage=choice.coverage, reason="stalled", info=info)
        if force_commit or self.probes_done >= self.budget:
            return Decision(grasp=choice.grasp, coverage=choice.coverage, reason="probe budget", info=info)
        poses, w = self.belief.poses, self.belief.weights
        cand = self.cfg.candidates
        probes: list[Probe] = horizontal_candidates(poses, w, self.memory, self.explored, cand)
        probes += vertical_candidates(poses, w, self.memory, cand, self.cfg.coverage)
        if not probes:
            return Decision(grasp=choice.grasp, coverage=choice.coverage, reason="no feasible probe", info=info)
        terms = score_candidates(poses, w, self.memory, probes, self.explored, self.history, self.at_xy,
                                 self.cfg.score, self.cfg.coverage, cand)
        k = int(np.argmax(terms.total))
        info.update(score=terms.row(k), candidates=len(probes),
                    swept_volume=swept_volume(probes[k], self.memory.finger))
        return Decision(probe=probes[k], coverage=choice.coverage, reason="best score", info=info)

    def observe(self, probe: Probe, outcome: ProbeOutcome) -> None:
        """After a descent lands, grasps must clear the shape by the margin the landing's own
        evidence allowed (``landed_margin``): the poses left to explain it put the remembered
        shape within that margin of the fingers, and, judged without it, the same descent read
        clear at them again and was repeated unchanged (9 landings in one lab episode)."""
        super().observe(probe, outcome)
        if isinstance(probe, VerticalProbe) and outcome.hit and self.cfg.landed_margin:
            self.descent_margin = self.belief.free_shrink
        self.landed_untouched = isinstance(probe, VerticalProbe) and probe.label == LANDED_GRASP
        self.history.append(probe)
        if outcome.hit and not self.belief.empty:
            self.explored = explored_update(self.belief.poses, self.belief.weights, self.memory, probe,
                                            self.explored)
        if isinstance(probe, HorizontalProbe):
            self.at_xy = np.asarray(probe.start) + outcome.travel * probe.direction
        else:
            self.at_xy = np.array([probe.grasp.x, probe.grasp.y])


class DAGRDPoseSensitive(DAGRD):
    """DA-GRD pose-sensitive (PS): stop once the pose itself has converged."""

    name = "da-grd-ps"

    def should_stop(self, choice: GraspChoice) -> bool:
        """The pose modulo a turn about a symmetry axis: a torus's own yaw never converges."""
        if self.belief.empty:
            return False
        _, s = weighted_pose_stats(self.memory.grasp_poses(self.belief.poses), self.belief.weights)
        return max(s[0], s[1]) < self.cfg.ps_std_xy and s[2] < self.cfg.ps_std_yaw


class _FixedScans(Policy):
    @property
    def budget(self) -> int:
        return self.cfg.lgws_scans

    def begin(self, memory: VisualMemory, nominal: GraspOutcome) -> None:
        super().begin(memory, nominal)
        c = self.cfg.candidates
        self.scans = lgws_scans(memory, self.cfg.lgws_scans, self.cfg.belief.support_xy, c.reach, c.workspace)

    def decide(self, force_commit: bool = False) -> Decision:
        if not force_commit and self.probes_done < len(self.scans):
            return Decision(probe=self.scans[self.probes_done], reason="fixed scan order")
        return Decision(grasp=self.final_grasp(), reason="all scans done")

    @abstractmethod
    def final_grasp(self) -> Grasp: ...


class LGWS(_FixedScans):
    """Fixed scans with an XY particle filter; the particle mean shifts the stale grasp."""

    name = "lgws"
    miss_floor = 0.02  # soft likelihood of a particle a miss contradicts
    hit_sigma = 0.005

    def begin(self, memory: VisualMemory, nominal: GraspOutcome) -> None:
        super().begin(memory, nominal)
        n = self.cfg.belief.n_particles
        m = int(np.ceil(np.log2(n)))
        from scipy.stats import qmc  # here, not at the top: scipy.stats takes 0.4 s to import in every process
        u = qmc.Sobol(2, scramble=True, seed=self.rng).random_base2(m)[:n] * 2 - 1
        self.xy = memory.origin_xy + u * self.cfg.belief.support_xy
        self.w = np.full(n, 1.0 / n)
        g = memory.stale_grasp
        descent = VerticalProbe(g, memory.approach_z, "nominal-descent")
        if nominal.descent.hit:
            hit, top, _ = memory.model.descents(self._poses(), [descent], patches=False)
            err = np.where(hit[:, 0], top[:, 0] - (descent.z_start - nominal.descent.travel), np.inf)
            self._weigh(np.exp(-0.5 * (err / self.hit_sigma) ** 2))
        else:
            probes = [descent, *closing_sweeps(g, memory.finger)]
            hit, _ = memory.model.hits(self._poses(), probes)
            if nominal.caught:
                self._weigh(np.where(~hit[:, 0] & hit[:, 1:].any(axis=1), 1.0, self.miss_floor))
            else:
                self._weigh(np.where(hit.any(axis=1), self.miss_floor, 1.0))

    def _poses(self) -> np.ndarray:
        return np.column_stack((self.xy, np.zeros(len(self.xy))))

    def _weigh(self, lik: np.ndarray):
        w = self.w * np.maximum(lik, 1e-12)
        self.w = w / w.sum()
        if 1.0 / np.sum(self.w ** 2) < len(self.w) / 2:
            idx = self.rng.choice(len(self.w), size=len(self.w), p=self.w)
            self.xy = self.xy[idx] + self.rng.normal(0, 0.002, (len(idx), 2))
            self.w = np.full(len(idx), 1.0 / len(idx))

    def observe(self, probe: Probe, outcome: ProbeOutcome) -> None:
        super().observe(probe, outcome)
        hit, travel, _ = self.memory.model.sweeps(self._poses(), [probe])
        if outcome.hit:
            err = np.where(hit[:, 0], travel[:, 0] - outcome.travel, np.inf)
            self._weigh(np.exp(-0.5 * (err / self.hit_sigma) ** 2) + 1e-3)
        else:
            self._weigh(np.where(hit[:, 0], self.miss_floor, 1.0))

    def final_grasp(self) -> Grasp:
        dx, dy = self.w @ self.xy - np.asarray(self.memory.origin_xy)
        g = self.memory.stale_grasp
        return Grasp(g.x + float(dx), g.y + float(dy), g.z, g.yaw, g.width)

    def particles(self):
        return self._poses(), self.w

    def belief_summary(self) -> dict | None:
        m = self.w @ self.xy
        s = np.sqrt(self.w @ (self.xy - m) ** 2)
        return {"n": len(self.w), "ess": round(float(1 / np.sum(self.w ** 2)), 2),
                "mean": [round(float(v), 5) for v in (*m, 0.0)],
                "std": [round(float(v), 5) for v in (*s, 0.0)]}


class LGWSAdapted(_FixedScans, _SE2Policy):
    """LGWS-A: the same fixed scans, DA-GRD's SE(2) belief, grasp from the estimated pose."""

    name = "lgws-a"

    def final_grasp(self) -> Grasp:
        if self.belief.empty:
            return self.memory.stale_grasp
        # The poses DA-GRD's coverage uses: a symmetric shape's hypotheses turned to one
        # representative, so that a torus's mean yaw is not the mean of arbitrary turns.
        mean, _ = weighted_pose_stats(self.memory.grasp_poses(self.belief.poses), self.belief.weights)
        return self.memory.task_grasp.in_world(mean, self.memory.table_z)


# What DA-GRD as built adds to the paper's algorithm, each with the setting that takes it out.
# The paper states no probe budget for DA-GRD; its one stated count is LGWS's 15 scans.
PAPER_BUDGET = 15
ADDITIONS: dict[str, tuple[str, dict]] = {
    "no-stall": ("the stall rule off", {"stall_probes": 0}),
    "no-gain": ("the expected-gain term off", {"score": {"lam_E": 0.0}}),
    "no-surehit": ("the sure-hit filter off: every descent is offered", {"candidates": {"max_vertical_hit": 1.0}}),
    "budget15": ("the paper's budget (15) for the 12-probe one", {"probe_budget": PAPER_BUDGET}),
    "no-retry": ("a committed grasp that lands on the object ends the episode", {"retry_landed_grasp": False}),
    "no-landed-margin": ("after a landing, descents judged clear without the occupied evidence's margin",
                         {"landed_margin": False}),
    "no-relax": ("a contact nothing explains set aside, the evidence's margins never widened",
                 {"belief": {"relax_step": 0.0}}),
    "no-doubt-closing": ("a nominal grasp that closed on nothing always read as free fingers' paths",
                         {"belief": {"closing_free_min": 0.0}}),
    "no-touch-after-landing": ("after a landing, the next grasp committed without a touch first",
                               {"probe_after_landing": False}),
}


def _merge(parts: list[dict]) -> dict:
    out: dict = {}
    for part in parts:
        for k, v in part.items():
            out[k] = {**out.get(k, {}), **v} if isinstance(v, dict) else v
    return out


PAPER = _merge([o for _, o in ADDITIONS.values()])


def _variant(base: type[Policy], name: str, overrides: dict, doc: str, **attrs) -> type[Policy]:
    """A policy class of its own per variant, named after it (da-grd-pi-no-stall -> DAGRDNoStall)."""
    suffix = name.split("-", 3)[-1] if name.count("-") >= 3 else name
    cls_name = base.__name__ + "".join(w.capitalize() for w in suffix.split("-"))
    return type(cls_name, (base,), {"name": name, "overrides": MappingProxyType(overrides), "__doc__": doc,
                                    "__module__": __name__, "__qualname__": cls_name, **attrs})


PAPER_SUPPORT_YAW = math.radians(45.0)  # the paper's support in yaw (its +-50 mm is any trial's least)


_WITHOUT = "; ".join(what for what, _ in ADDITIONS.values())
VARIANTS = [
    _variant(DAGRD, "da-grd-pi-paper", PAPER, f"DA-GRD-PI as the paper writes it: without the {len(ADDITIONS)} "
             f"additions of ours ({_WITHOUT}), and within its +-45 deg support in yaw.",
             support_yaw_cap=PAPER_SUPPORT_YAW),
    _variant(DAGRDPoseSensitive, "da-grd-ps-paper", PAPER, "DA-GRD-PS as the paper writes it (see da-grd-pi-paper).",
             support_yaw_cap=PAPER_SUPPORT_YAW),
    *(_variant(DAGRD, f"da-grd-pi-{key}", o, f"DA-GRD-PI with {what}.") for key, (what, o) in ADDITIONS.items()),
]
ABLATION = ("da-grd-pi", *(f"da-grd-pi-{key}" for key in ADDITIONS), "da-grd-pi-paper")
POLICIES: dict[str, type[Policy]] = {p.name: p for p in (StaleGrasp, LGWS, LGWSAdapted, DAGRD, DAGRDPoseSensitive,
                                                          *VARIANTS)}
MAIN_METHODS = ("ag", "lgws", "lgws-a", "da-grd-pi-paper", "da-grd-ps-paper", "da-grd-pi", "da-grd-ps")


def make_policy(name: str, cfg: PlannerConfig | None = None, rng: np.random.Generator | None = None) -> Policy:
    try:
        return POLICIES[name](cfg, rng)
    except KeyError:
        raise ValueError(f"method: unknown method {name!r}; choose one of {', '.join(POLICIES)}") from None
