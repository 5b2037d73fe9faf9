"""Every tunable of the method in one place (SI units; defaults follow the paper where it says)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, is_dataclass, replace

CONTACT_MODELS = ("xy", "xyz")


@dataclass(frozen=True)
class BeliefConfig:
    """Weighted SE(2) belief and its updates."""

    n_particles: int = 256
    support_xy: float = 0.050  # +- translation of the support per axis (m)
    support_yaw: float = math.radians(45.0)  # +- yaw of the support (rad)
    eps_c: float = 0.004  # contact-matching tolerance, added to the sensor's own radius (m)
    contact_model: str = "xy"  # "xy": project contacts to the table (paper); "xyz": heights too
    # Gaussian width of the contact likelihood that weights consistent hypotheses; 0 keeps
    # the match hard (uniform weights inside eps_c).
    contact_sigma: float = 0.002
    tol_z: float = 0.006  # height tolerance of the xyz contact model (m)
    free_shrink: float = 0.003  # free space is shrunk by this much before it rejects anything (m)
    successors_per_particle: int = 6  # successor proposals per particle on a hit
    uniform_fraction: float = 0.2  # share of proposals drawn from the whole support
    slide: float = 0.003  # probe-induced push along the probe (m)
    pivot: float = math.radians(2.0)  # probe-induced pivot about the contact (rad)
    refill_rounds: int = 4  # proposal rounds to refill the particle set after rejections
    # Not in the paper: a contact no pose in the support can explain with the whole history says
    # the history is wrong somewhere (a remembered shape wider than the object, a touch that
    # moved it): the margins of every piece of evidence (free_shrink, eps_c) are widened by
    # relax_step, up to relax_max, until one pose explains it all; 0 keeps the contact set aside.
    relax_step: float = 0.003
    relax_max: float = 0.009
    # Not in the paper: a nominal grasp that closed on nothing says its fingers' paths were free,
    # unless under this share of the support's poses leaves them free: then the closing likely
    # touched the object and pushed it aside, and only the descent's free space is kept
    # (0: the paper's reading, always free).
    closing_free_min: float = 0.01

    def __post_init__(self):
        if self.contact_model not in CONTACT_MODELS:
            raise ValueError(f"contact_model: {self.contact_model!r} is not one of {CONTACT_MODELS}")
        if self.n_particles < 8:
            raise ValueError(f"n_particles: need at least 8, got {self.n_particles}")
        for name in ("relax_step", "relax_max"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: a margin's widening cannot be negative, got {getattr(self, name)}")
        if not 0.0 <= self.closing_free_min <= 1.0:
            raise ValueError(f"closing_free_min: a share of the support, 0 to 1, got {self.closing_free_min}")


@dataclass(frozen=True)
class ScoreWeights:
    """Score(q) = lam_M M(q) + lam_N N(q) + lam_G G_miss(q) - lam_t t(q) - lam_r R_repeat(q)."""

    lam_M: float = 1.0  # miss-exclusion mass (fraction of belief a miss would reject)
    lam_N: float = 0.3  # surface novelty (expected unexplored patch mass touched)
    lam_G: float = 1.0  # counterfactual coverage gain after a miss
    lam_t: float = 0.01  # per second of estimated motion time
    lam_r: float = 0.5  # per earlier probe that this one nearly repeats
    # Not in the paper: + lam_E E(q), the coverage gain expected over the probe's outcomes (a
    # miss, or a hit read within one reading_bin of travel or height); G_miss values a miss only.
    lam_E: float = 4.0  # chosen on PI episodes 0-19 of every object (1, 2, 4, 8), checked on 20-39
    reading_bin: float = 0.006  # m


@dataclass(frozen=True)
class CoverageConfig:
    """Grasp compatibility S(a, G_i), clustering and the local search."""

    pos_tol: float = 0.010
    yaw_tol: float = math.radians(10.0)
    z_tol: float = 0.010
    width_tol: float = 0.020
    tau_c: float = 0.50  # cluster mass needed to start the local search
    tau_g: float = 0.70  # coverage needed to execute (PI)
    search_xy: float = 0.030
    search_yaw: float = math.radians(35.0)
    coarse_xy: float = 0.006
    coarse_yaw: float = math.radians(6.0)
    step_xy: float = 0.002
    step_yaw: float = math.radians(2.0)
    max_grasp_set: int = 256  # representative induced grasps (keeps cost linear in N)


@dataclass(frozen=True)
class CandidateConfig:
    """Probe candidates and their motion-time estimate."""

    n_directions: int = 8
    quantiles: tuple[float, ...] = (0.35, 0.50, 0.65)
    max_horizontal: int = 30
    max_vertical: int = 30
    max_vertical_hit: float = 0.7  # descents the belief expects to hit more surely are not offered
    clearance: float = 0.025  # sweep starts/ends this far outside the belief's object extent
    min_length: float = 0.04
    # Reachable xy box (xmin, xmax, ymin, ymax) in the world; None = unbounded.
    workspace: tuple[float, float, float, float] | None = None
    # Reachable distance of a probe from the robot's base axis (world origin); None = unbounded.
    reach: float | None = None
    sweep_speed: float = 0.05  # m/s while sensing
    transit_speed: float = 0.25  # m/s between probes
    overhead_s: float = 2.0  # descend, retreat and settle per probe


@dataclass(frozen=True)
class PlannerConfig:
    belief: BeliefConfig = field(default_factory=BeliefConfig)
    score: ScoreWeights = field(default_factory=ScoreWeights)
    coverage: CoverageConfig = field(default_factory=CoverageConfig)
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    probe_budget: int = 12  # after this many probes the best grasp is executed anyway
    # Stall rule (not in the paper; 0 turns it off): commit the best grasp when its coverage is at
    # least stall_coverage but has not risen by stall_gain over the last stall_probes probes.
    stall_probes: int = 3
    stall_gain: float = 0.05
    stall_coverage: float = 0.3
    lgws_scans: int = 15
    # Not in the paper: a committed grasp whose fingers land on the object (the descent's wrist
    # contact) is a vertical probe's hit, and DA-GRD plans on within its budget instead of ending.
    retry_landed_grasp: bool = True
    # Not in the paper: once a descent has landed, a grasp is clear at a pose only if its fingers
    # miss the remembered shape by the occupied evidence's margin (the belief's free_shrink).
    landed_margin: bool = True
    # Not in the paper: after a committed grasp lands, the next decision touches before it
    # commits again (unless the budget is spent): a landing says the belief is off, not by how much.
    probe_after_landing: bool = True
    ps_std_xy: float = 0.004  # PS stops when the belief's std is below these
    ps_std_yaw: float = math.radians(5.0)

    def with_overrides(self, **sections) -> "PlannerConfig":
        """``cfg.with_overrides(belief={"contact_model": "xyz"}, probe_budget=8)``."""
        out = self
        for name, value in sections.items():
            current = getattr(out, name)
            if is_dataclass(current) and isinstance(value, dict):
                known = {f.name for f in fields(current)}
                bad = set(value) - known
                if bad:
                    raise ValueError(f"{name}: unknown option(s) {sorted(bad)}")
                value = replace(current, **value)
            out = replace(out, **{name: value})
        return out
