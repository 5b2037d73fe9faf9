"""``--perturbation wide``: beyond the paper's support (up to +-80 mm per axis, kept within
reach, any yaw), the belief's support with it; the paper's variants keep its +-45 deg."""

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np

from dagrd.config import PlannerConfig
from dagrd.policies import make_policy
from trials.cli import main
from trials.episodes.runner import drawn_perturbation, within_reach
from trials.episodes.spec import TrialSpec, planner_config
from trials.limits import MotionLimits
from trials.results.log import read_log


def test_a_wide_draw_goes_beyond_the_papers_support_and_every_method_meets_the_same_one():
    spec = TrialSpec("hammer", "da-grd-pi", seed=4, perturbation="wide")
    d = np.array([drawn_perturbation(spec, k) for k in range(60)])
    assert np.abs(d[:, :2]).max() <= 0.08 and np.abs(d[:, :2]).max() > 0.07
    assert np.abs(d[:, 2]).max() <= math.pi and (np.abs(d[:, 2]) > math.radians(90)).sum() >= 20
    assert drawn_perturbation(replace(spec, method="lgws-a"), 3) == tuple(d[3])
    nominal = np.array([drawn_perturbation(replace(spec, perturbation="random"), k) for k in range(60)])
    assert np.abs(nominal[:, :2]).max() <= 0.05 and np.abs(nominal[:, 2]).max() <= math.radians(45)


def test_a_move_that_would_leave_the_workspace_or_the_reach_is_shortened_and_keeps_its_turn():
    cfg = PlannerConfig().with_overrides(candidates={"workspace": (0.2, 0.8, -0.4, 0.4), "reach": 0.75})
    memory = SimpleNamespace(origin_xy=(0.6, 0.3), geometry=SimpleNamespace(radius=0.06))
    dx, dy, dyaw = within_reach((0.08, 0.08, 2.5), cfg, memory)
    assert dyaw == 2.5 and 0 < dx < 0.08 and math.isclose(dx, dy)
    x, y = 0.6 + dx, 0.3 + dy
    assert y + 0.06 <= 0.4 and math.hypot(x, y) + 0.06 <= 0.75
    assert within_reach((-0.05, -0.05, 1.0), cfg, memory) == (-0.05, -0.05, 1.0)  # inside: as drawn


def test_the_belief_covers_the_wide_support_and_the_papers_variants_keep_45_degrees():
    spec = TrialSpec("hammer", "da-grd-pi", perturbation="wide")
    cfg = planner_config(spec, MotionLimits())
    assert cfg.belief.support_xy == 0.08 and cfg.belief.support_yaw == math.pi
    assert make_policy("da-grd-pi", cfg).cfg.belief.support_yaw == math.pi
    assert make_policy("lgws-a", cfg).cfg.belief.support_yaw == math.pi
    for paper in ("da-grd-pi-paper", "da-grd-ps-paper"):
        b = make_policy(paper, cfg).cfg.belief
        assert b.support_yaw == math.radians(45) and b.support_xy == 0.08
    nominal = planner_config(replace(spec, perturbation="random"), MotionLimits()).belief
    assert nominal.support_xy == 0.05 and nominal.support_yaw == math.radians(45)


def test_a_wide_trial_recovers_a_turn_beyond_45_degrees_and_the_cameras_measure_it(tmp_path):
    """Both episodes turn the hammer by more than 60 degrees; the cameras measure both turns, the
    final belief of each still holds the true pose (a hypothesis within 10 mm and 6 degrees, the
    task grasp's tolerance), and the trial recovers a task grasp. (On seed 0 episode 1 commits
    after two probes on a belief that holds the truth in 3 of its 256 hypotheses, the nearest
    5.3 mm and 2.2 degrees off, with most of its mass elsewhere, and closes on nothing: one
    success of two is what is asserted.)"""
    out = tmp_path / "wide"
    assert main(["trial", "--object", "hammer", "--episodes", "2", "--perturbation", "wide", "--out", str(out),
                 "--quiet"]) == 0
    records = read_log(out)
    for r in records:
        p, m = r["perturbation"], r["perturbation_measured"]
        assert p["mode"] == "wide" and abs(p["dyaw_rad"]) > math.radians(60)  # seed 0: -66 and +81 deg
        assert m["error"]["pos_m"] < 0.002 and m["error"]["yaw_rad"] < math.radians(1)
        poses, truth = np.asarray(r["final_belief"]["poses"]), np.asarray(r["true_pose"])
        turn = np.abs((poses[:, 2] - truth[2] + math.pi) % (2 * math.pi) - math.pi)
        near = (np.linalg.norm(poses[:, :2] - truth[:2], axis=1) < 0.010) & (turn < math.radians(6))
        assert near.any(), (r["episode"], r["outcome"])
    assert sum(r["outcome"] == "task_success" for r in records) >= 1, [r["outcome"] for r in records]
