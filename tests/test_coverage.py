import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dagrd.config import CoverageConfig
from dagrd.coverage import best_grasp, best_induced_coverage, compatible, coverage, induced_grasps, representatives
from dagrd.types import Grasp

CFG = CoverageConfig()
G_OBJ = Grasp(-0.05, 0.0, 0.01, math.pi / 2, 0.07)


def test_belief_concentrated_at_the_truth_has_full_coverage():
    rng = np.random.default_rng(0)
    truth = np.array([0.5, 0.02, 0.3])
    poses = truth + rng.normal(0, 1, (256, 3)) * [0.001, 0.001, math.radians(0.5)]
    w = np.full(256, 1 / 256)
    choice = best_grasp(poses, w, G_OBJ, 0.0, CFG)
    assert choice.coverage > 0.99
    t = G_OBJ.in_world(truth, 0.0)
    assert math.hypot(choice.grasp.x - t.x, choice.grasp.y - t.y) < 0.004


def test_spread_belief_has_low_coverage():
    rng = np.random.default_rng(1)
    poses = np.array([0.5, 0.0, 0.0]) + rng.uniform(-1, 1, (256, 3)) * [0.05, 0.05, math.radians(45)]
    w = np.full(256, 1 / 256)
    choice = best_grasp(poses, w, G_OBJ, 0.0, CFG)
    assert choice.coverage < 0.15


@settings(max_examples=40)
@given(st.floats(-3, 3), st.floats(-0.1, 0.1))
def test_a_grasp_and_its_half_turn_are_the_same_grasp(yaw, x):
    g = np.array([[x, 0.0, 0.01, yaw, 0.07]])
    flipped = g.copy()
    flipped[0, 3] += math.pi
    assert compatible(g, flipped, CFG)[0, 0]
    off = g.copy()
    off[0, 3] += math.radians(12)
    assert not compatible(g, off, CFG)[0, 0]


@settings(max_examples=40)
@given(st.floats(0, 0.02), st.floats(0, 2 * math.pi))
def test_position_tolerance_is_a_disc(r, a):
    g = np.array([[0.0, 0.0, 0.01, 0.3, 0.07]])
    moved = g.copy()
    moved[0, :2] = r * math.cos(a), r * math.sin(a)
    assert compatible(g, moved, CFG)[0, 0] == (r <= CFG.pos_tol + 1e-12) or abs(r - CFG.pos_tol) < 1e-9


def test_local_refinement_finds_the_grasp_between_two_clusters():
    """Two clusters 14 mm apart: no sampled grasp covers both, their midpoint does."""
    poses = np.zeros((200, 3))
    poses[:100, 1] = -0.007
    poses[100:, 1] = 0.007
    g_obj = Grasp(0.0, 0.0, 0.01, 0.0, 0.07)
    w = np.full(200, 1 / 200)
    g = induced_grasps(poses, g_obj, 0.0)
    assert (compatible(g, g, CFG) @ w).max() <= 0.5 + 1e-9
    choice = best_grasp(poses, w, g_obj, 0.0, CoverageConfig(tau_c=0.4))
    assert choice.refined and choice.coverage > 0.99
    assert abs(choice.grasp.y) < 0.003


def test_no_refinement_below_the_cluster_threshold():
    poses = np.zeros((200, 3))
    poses[:, 0] = np.repeat([0.0, 0.05, 0.1, 0.15], 50)
    w = np.full(200, 1 / 200)
    choice = best_grasp(poses, w, Grasp(0, 0, 0.01, 0, 0.07), 0.0, CFG)
    assert not choice.refined and math.isclose(choice.coverage, 0.25)


def test_batched_best_coverage_matches_direct_coverage():
    rng = np.random.default_rng(2)
    poses = rng.uniform(-1, 1, (300, 3)) * [0.02, 0.02, 0.2]
    w = rng.uniform(0.1, 1, 300)
    w /= w.sum()
    g = induced_grasps(poses, G_OBJ, 0.0)
    rep = representatives(g, w, 300)
    masks = rng.uniform(size=(5, 300)) > 0.5
    batched = best_induced_coverage(g, rep, w[None] * masks, CFG)
    for k in range(5):
        wk = w * masks[k]
        direct = max(coverage(g[j], g, wk / wk.sum(), CFG)[0] for j in range(300))
        assert math.isclose(batched[k], direct, rel_tol=1e-5)


def test_a_grasp_covers_only_the_hypotheses_it_can_descend_in():
    """Half the belief puts an obstacle where the aligned grasp's finger would land; the clear
    coverage of the aligned grasp is only the other half, and a grasp shifted off the obstacle
    (still within tolerance of every hypothesis) wins."""
    rng = np.random.default_rng(3)
    truth = np.array([0.5, 0.0, 0.0])
    poses = truth + rng.normal(0, 1, (256, 3)) * [0.0005, 0.0005, math.radians(0.2)]
    w = np.full(256, 1 / 256)
    blocked = np.arange(256) % 2 == 0
    t = G_OBJ.in_world(truth, 0.0)

    def clear(a, p):
        # Under the "blocked" hypotheses a finger can only land more than 4 mm in +x of the task grasp.
        ok = a[:, 0] > t.x + 0.004
        idx = np.array([int(np.argmin(np.abs(poses - q).sum(1))) for q in p])
        return ok[:, None] | ~blocked[idx][None]

    plain = best_grasp(poses, w, G_OBJ, 0.0, CFG)
    safe = best_grasp(poses, w, G_OBJ, 0.0, CFG, clear=clear)
    assert plain.coverage > 0.99 and abs(plain.grasp.x - t.x) < 0.004
    assert safe.coverage > 0.99 and safe.grasp.x > t.x + 0.004
    assert abs(safe.grasp.x - t.x) <= CFG.pos_tol


def test_the_policy_sees_a_finger_landing_on_the_head():
    from conftest import memory_for
    from dagrd.policies import make_policy

    mem = memory_for("hammer-t")
    pol = make_policy("da-grd-pi")
    pol.memory = mem
    g = mem.stale_grasp
    on_handle = np.array([[g.x, g.y, g.z, g.yaw, g.width]])
    on_head = on_handle + [0.165, 0.0, 0.0, 0.0, 0.0]  # the head's centre is 0.175 m along +x
    pose = mem.nominal_pose[None]
    assert pol._clear(on_handle, pose)[0, 0] and not pol._clear(on_head, pose)[0, 0]
