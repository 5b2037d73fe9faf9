"""The geometric demo: the recovery loop against a synthetic shape, no physics.

Every method sees the same perturbation for the same (seed, episode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dagrd.config import PlannerConfig
from dagrd.oracle import GeometricOracle, memory_from_shape
from dagrd.policies import make_policy
from dagrd.recovery import RecoveryResult, run_recovery
from dagrd.shapes import get_shape
from sim_twin.world import sample_perturbation


def demo_perturbation(seed: int, episode: int, support_xy: float = 0.05,
                      support_yaw: float = math.radians(45)) -> np.ndarray:
    """The twin's perturbation draw (``sim_twin.world.sample_perturbation``) on the demo's own
    stream, seeded by (seed, episode)."""
    return np.array(sample_perturbation(np.random.default_rng([seed, episode, 7]), support_xy, support_yaw))


@dataclass
class DemoEpisode:
    episode: int
    perturbation: np.ndarray
    result: RecoveryResult
    evaluation: dict


def run_demo(shape_name: str, method: str, episodes: int, seed: int, *, contact_report: str = "exact",
             cfg: PlannerConfig | None = None):
    """Yield one :class:`DemoEpisode` per episode."""
    shape = get_shape(shape_name)
    memory = memory_from_shape(shape, seed=seed)
    cfg = cfg or PlannerConfig()
    for ep in range(episodes):
        pert = demo_perturbation(seed, ep, cfg.belief.support_xy, cfg.belief.support_yaw)
        oracle = GeometricOracle(shape, memory.nominal_pose + pert, memory.table_z, memory.finger,
                                 contact_report=contact_report)
        policy = make_policy(method, cfg, np.random.default_rng([seed, ep, 11]))
        result = run_recovery(policy, oracle, memory)
        yield DemoEpisode(ep, pert, result, oracle.evaluate(result.final_grasp, result.lifted))
