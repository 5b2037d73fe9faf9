"""The evaluator's rules on constructed episodes: strict task success first and the symmetric
figure only where a perturbation can reach the symmetry, lift within the final grasp's
window, intervals, paired comparisons, and the cameras' measurement of the perturbation."""

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import binomtest

from dagrd.config import CoverageConfig
from dagrd.coverage import best_grasp
from dagrd.policies import LGWSAdapted, make_policy
from dagrd.registration import register_se2
from dagrd.types import Grasp
from trials.results.evaluate import (LIFT_RISE_M, bootstrap_mean, lift_success, lift_window_rise, paired,
                             registration_error, score_episode, scored_fold, wilson)
from trials.results.report import summarize, tables_md

from conftest import memory_for


def _turned(g: Grasp, axis, a: float) -> Grasp:
    c, s = math.cos(a), math.sin(a)
    x, y = g.x - axis[0], g.y - axis[1]
    return Grasp(axis[0] + c * x - s * y, axis[1] + s * x + c * y, g.z, g.yaw + a, g.width)


def test_only_symmetries_a_perturbation_can_reach_are_scored_modulo():
    assert scored_fold(0) == 0 and scored_fold(4) == 4  # torus, cube: +-45 deg reaches a quarter turn
    assert scored_fold(2) == 1 and scored_fold(3) == 1 and scored_fold(1) == 1  # phone's half turn: never confused


def test_task_success_is_strict_and_the_symmetric_figure_stands_beside_it():
    axis, tg = (0.5, 0.0), Grasp(0.53, 0.0, 0.02, 0.0, 0.06)
    g = _turned(tg, axis, math.pi / 2)  # the cube's task grasp a quarter turn on: the same grasp of the cube
    cube = score_episode(g, tg, lift=True, axis_xy=axis, fold=4)
    assert cube["task_success"] is False and cube["task_success_symmetric"] is True
    phone = score_episode(_turned(tg, axis, math.pi), tg, lift=True, axis_xy=axis, fold=2)
    assert phone["task_success"] is False and "task_success_symmetric" not in phone
    assert score_episode(tg, tg, lift=False, axis_xy=axis, fold=4)["task_success_symmetric"] is False
    near = Grasp(tg.x + 0.009, tg.y, tg.z, math.radians(9.0), tg.width)
    assert score_episode(near, tg, lift=True, axis_xy=axis, fold=1)["task_success"] is True
    far = Grasp(tg.x + 0.011, tg.y, tg.z, 0.0, tg.width)
    assert score_episode(far, tg, lift=True, axis_xy=axis, fold=1)["task_success"] is False


def test_lift_counts_the_final_grasps_lift_and_hold_window_only():
    rest = 0.03
    heights = [(t, rest) for t in np.arange(0.0, 5.0, 0.05)]
    heights += [(5.0 + t, rest + min(0.045, 0.05 * t)) for t in np.arange(0.0, 1.5, 0.05)]  # lifted and held
    heights += [(7.0 + t, rest + 0.09) for t in np.arange(0.0, 1.0, 0.05)]  # snagged on a finger after release
    assert lift_window_rise(heights, (5.0, 6.5), rest) == pytest.approx(0.045)
    assert lift_success(True, lift_window_rise(heights, (5.0, 6.5), rest))
    assert lift_window_rise(heights, (0.0, 4.9), rest) == 0.0  # a lift that never rose
    assert lift_window_rise(heights, None, rest) == 0.0  # no lift tried: the 9 cm snag is not a lift
    assert not lift_success(False, 0.05) and not lift_success(True, LIFT_RISE_M - 1e-4)


def test_wilson_intervals_match_known_values():
    assert wilson(0, 10) == pytest.approx([0.0, 0.2775], abs=1e-4)
    assert wilson(10, 10) == pytest.approx([0.7225, 1.0], abs=1e-4)
    assert wilson(5, 10) == pytest.approx([0.2366, 0.7634], abs=1e-4)
    assert wilson(0, 0) is None


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 500).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_a_wilson_interval_holds_its_rate_and_narrows_with_more_episodes(kn):
    k, n = kn
    lo, hi = wilson(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0
    lo4, hi4 = wilson(4 * k, 4 * n)
    assert hi4 - lo4 < hi - lo + 1e-12


def test_bootstrap_interval_of_mean_probes_holds_the_mean():
    v = [0, 2, 3, 3, 4, 5, 6, 9]
    lo, hi = bootstrap_mean(v)
    assert lo < np.mean(v) < hi and 0 <= lo and hi <= 9
    assert bootstrap_mean([None, None]) is None


def _rec(method, obj, ep, task, lift=None, sym=None, probes=2):
    r = {"method": method, "object": obj, "episode": ep, "seed": 5, "task_success": task,
         "lift_success": task if lift is None else lift, "probes": probes, "outcome": "task_success" if task else "failure"}
    if sym is not None:
        r["task_success_symmetric"] = sym
    return r


def test_paired_comparison_counts_discordant_episodes_on_the_same_episodes_only():
    recs = [_rec("a", "cube", k, True) for k in range(10)] + [_rec("b", "cube", k, k in (0, 1)) for k in range(10)]
    recs += [_rec("b", "cube", 0, False) | {"object": "mug"}]  # no partner: not compared
    recs[0]["task_success"] = False  # b alone succeeds on episode 0
    c = paired(recs, "a", "b")
    assert c["episodes"] == 10 and (c["a_only"], c["b_only"]) == (8, 1)
    assert c["difference"] == pytest.approx(0.7) and c["p_mcnemar"] == pytest.approx(binomtest(8, 9).pvalue)
    lo, hi = c["difference_ci95"]
    assert lo <= 0.7 <= hi


def test_the_summary_puts_strict_first_with_intervals_and_the_symmetric_rate_where_it_applies():
    recs = [_rec("da-grd-pi", "cube", k, k < 3, lift=True, sym=k < 8) for k in range(10)]
    recs += [_rec("da-grd-pi", "hammer", k, k < 6, lift=True) for k in range(10)]
    recs += [_rec("lgws-a", o, k, False, lift=True) for o in ("cube", "hammer") for k in range(10)]
    s = summarize(recs)
    cube = next(r for r in s["results"] if (r["method"], r["object"]) == ("da-grd-pi", "cube"))
    hammer = next(r for r in s["results"] if (r["method"], r["object"]) == ("da-grd-pi", "hammer"))
    assert cube["task_rate"] == 0.3 and cube["task_rate_symmetric"] == 0.8
    assert cube["task_ci95"] == pytest.approx(wilson(3, 10)) and cube["lift_ci95"] == pytest.approx(wilson(10, 10))
    assert "task_rate_symmetric" not in hammer and cube["probes_ci95"] is not None
    pi = next(o for o in s["overall"] if o["method"] == "da-grd-pi")
    assert pi["task_rate"] == pytest.approx(0.45) and pi["task_rate_symmetric"] == pytest.approx(0.7)  # hammer strict
    assert pi["task_ci95"] == pytest.approx(wilson(9, 20))
    (c,) = [c for c in s["paired"] if c["metric"] == "task_success"]
    assert (c["a"], c["b"], c["a_only"], c["b_only"]) == ("da-grd-pi", "lgws-a", 9, 0)
    md = tables_md(s)
    assert "TCS % (strict)" in md and "**45.0 [25.8, 65.8]**" in md and "80.0 [49.0, 94.3]" in md


def _l_shape(rng, n=3000):
    """What the cameras see of an L of two boxes: their tops and outer walls, 1 mm noise."""
    def box(x0, x1, y0, y1, h, m):
        top = np.column_stack((rng.uniform(x0, x1, m), rng.uniform(y0, y1, m), np.full(m, h)))
        k = m // 4
        walls = [np.column_stack((np.full(k, x), rng.uniform(y0, y1, k), rng.uniform(0, h, k))) for x in (x0, x1)]
        walls += [np.column_stack((rng.uniform(x0, x1, k), np.full(k, y), rng.uniform(0, h, k))) for y in (y0, y1)]
        return np.vstack([top, *walls])
    pts = np.vstack((box(-0.06, 0.06, -0.015, 0.015, 0.03, n // 2), box(0.03, 0.06, 0.015, 0.07, 0.05, n // 3)))
    return pts + rng.normal(0, 0.001, pts.shape)


@settings(max_examples=25, deadline=None)
@given(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-math.radians(45), math.radians(45)), st.integers(0, 99))
def test_registration_recovers_a_planar_displacement(dx, dy, dyaw, seed):
    rng = np.random.default_rng(seed)
    pivot = np.array([0.5, 0.02])
    before = _l_shape(rng) + [pivot[0], pivot[1], 0.0]
    c, s = math.cos(dyaw), math.sin(dyaw)
    after = _l_shape(rng) @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) + [pivot[0] + dx, pivot[1] + dy, 0.0]
    m = register_se2(before, after, pivot)
    err = registration_error(m, {"dx_m": dx, "dy_m": dy, "dyaw_rad": dyaw}, 1)
    assert err["pos_m"] < 0.002 and err["yaw_rad"] < math.radians(1.0), m
    assert m["residual_m"] < 0.004


def test_registration_error_says_what_a_symmetry_leaves_unresolved():
    truth = {"dx_m": 0.01, "dy_m": 0.0, "dyaw_rad": 0.1}
    quarter = {"dx_m": 0.01, "dy_m": 0.0, "dyaw_rad": 0.1 + math.pi / 2}
    assert registration_error(quarter, truth, 4)["yaw_rad"] == pytest.approx(0.0, abs=1e-12)
    assert registration_error(quarter, truth, 1)["yaw_rad"] == pytest.approx(math.pi / 2)
    assert registration_error(quarter, truth, 0)["yaw_rad"] is None
    with pytest.raises(ValueError, match="too few points"):
        register_se2(np.zeros((3, 3)), np.zeros((50, 3)), (0, 0))


def test_lgws_a_grasps_from_the_symmetry_representative_dagrd_uses():
    """A torus belief whose hypotheses differ only by turns: LGWS-A's grasp from their mean
    pose must be the grasp DA-GRD's coverage picks, not the task grasp turned by the mean yaw."""
    mem = memory_for("torus")
    n = 256
    yaw = np.linspace(math.radians(10), math.radians(45), n)
    poses = np.column_stack((np.full(n, mem.nominal_pose[0]), np.full(n, mem.nominal_pose[1]), yaw))
    w = np.full(n, 1.0 / n)
    policy = make_policy("lgws-a")
    assert isinstance(policy, LGWSAdapted)
    policy.memory, policy.belief = mem, SimpleNamespace(poses=poses, weights=w, empty=False)
    g = policy.final_grasp()
    ref = best_grasp(mem.grasp_poses(poses), w, mem.task_grasp, mem.table_z, CoverageConfig()).grasp
    assert math.hypot(g.x - ref.x, g.y - ref.y) < 0.005


def test_the_paper_variants_take_out_exactly_the_additions():
    ours, paper = make_policy("da-grd-pi").cfg, make_policy("da-grd-pi-paper").cfg
    assert (ours.stall_probes, ours.score.lam_E, ours.candidates.max_vertical_hit, ours.probe_budget) == (3, 4.0, 0.7, 12)
    assert (paper.stall_probes, paper.score.lam_E, paper.candidates.max_vertical_hit, paper.probe_budget) == (0, 0.0, 1.0, 15)
    assert (ours.retry_landed_grasp, ours.landed_margin, ours.belief.relax_step, ours.belief.closing_free_min) == \
        (True, True, 0.003, 0.01)
    assert (paper.retry_landed_grasp, paper.landed_margin, paper.belief.relax_step, paper.belief.closing_free_min) == \
        (False, False, 0.0, 0.0)
    # otherwise the same belief and stopping threshold
    same = replace(paper.belief, relax_step=ours.belief.relax_step, closing_free_min=ours.belief.closing_free_min)
    assert paper.coverage == ours.coverage and same == ours.belief
    assert make_policy("da-grd-ps-paper").cfg.stall_probes == 0
    assert make_policy("da-grd-pi-no-gain").cfg.stall_probes == 3 and make_policy("da-grd-pi-no-gain").cfg.score.lam_E == 0
