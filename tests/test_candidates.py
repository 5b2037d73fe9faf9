import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dagrd.belief import Belief
from dagrd.candidates import clip_segment, horizontal_candidates, motion_time, vertical_candidates, weighted_quantile
from dagrd.config import CandidateConfig, CoverageConfig, PlannerConfig
from dagrd.coverage import compatible, induced_grasps

from conftest import memory_for

CFG = PlannerConfig()


@settings(max_examples=60)
@given(st.lists(st.floats(-1, 1), min_size=2, max_size=50), st.floats(0, 1), st.floats(0, 1))
def test_weighted_quantile_is_monotone_and_bounded(values, q1, q2):
    v = np.array(values)
    w = np.linspace(1, 2, len(v))
    a, b = weighted_quantile(v, w, [min(q1, q2), max(q1, q2)])
    assert v.min() - 1e-12 <= a <= b + 1e-12 <= v.max() + 2e-12


def test_weighted_quantile_follows_the_weights():
    v = np.array([0.0, 1.0])
    assert weighted_quantile(v, np.array([9.0, 1.0]), 0.5) < 0.5 < weighted_quantile(v, np.array([1.0, 9.0]), 0.5)


@settings(max_examples=80)
@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
def test_clipped_segments_lie_in_the_box_on_the_same_line(x0, y0, x1, y1):
    box = (-0.3, 0.4, -0.2, 0.5)
    p0, p1 = np.array([x0, y0]), np.array([x1, y1])
    seg = clip_segment(p0, p1, box)
    if seg is None:
        return
    for p in seg:
        assert box[0] - 1e-9 <= p[0] <= box[1] + 1e-9 and box[2] - 1e-9 <= p[1] <= box[3] + 1e-9
        cross = (p1 - p0)[0] * (p - p0)[1] - (p1 - p0)[1] * (p - p0)[0]
        assert abs(cross) < 1e-9


def _belief(name="hammer-t", seed=0):
    m = memory_for(name)
    b = Belief(m.model, m.nominal_pose, CFG.belief, np.random.default_rng(seed))
    b.initialise()
    return m, b


def test_eight_directions_three_quantile_lines_each():
    m, b = _belief()
    probes = horizontal_candidates(b.poses, b.weights, m, np.zeros(m.geometry.n_patches), CFG.candidates)
    lines = [p for p in probes if p.label.startswith("line")]
    assert len(lines) == 24 and len(probes) <= 30
    headings = sorted({round(math.degrees(p.heading)) for p in lines})
    assert headings == [0, 45, 90, 135, 180, 225, 270, 315]
    for h in headings:
        group = [p for p in lines if round(math.degrees(p.heading)) == h]
        n = group[0].normal
        lat = sorted(float(np.asarray(p.start) @ n) for p in group)
        want = weighted_quantile(b.poses[:, :2] @ n, b.weights, [0.35, 0.5, 0.65])
        assert np.allclose(lat, want, atol=1e-9)
        # Each line starts and ends beyond every hypothesis's object.
        d = group[0].direction
        along = b.poses[:, :2] @ d
        assert all(np.asarray(p.start) @ d < along.min() - m.geometry.radius for p in group)
        assert all(p.end @ d > along.max() + m.geometry.radius for p in group)
    assert any(p.label.startswith("route") for p in probes)


def test_candidates_stay_inside_the_workspace():
    m, b = _belief()
    ox, oy = m.origin_xy
    ws = (ox - 0.12, ox + 0.12, oy - 0.1, oy + 0.1)
    cand = CandidateConfig(workspace=ws)
    probes = horizontal_candidates(b.poses, b.weights, m, np.zeros(m.geometry.n_patches), cand)
    assert probes
    for p in probes:
        for q in (np.asarray(p.start), p.end):
            assert ws[0] - 1e-9 <= q[0] <= ws[1] + 1e-9 and ws[2] - 1e-9 <= q[1] <= ws[3] + 1e-9
        assert p.length >= cand.min_length
    for v in vertical_candidates(b.poses, b.weights, m, cand, CFG.coverage):
        assert ws[0] <= v.grasp.x <= ws[1] and ws[2] <= v.grasp.y <= ws[3]


def test_vertical_candidates_are_distinct_induced_grasps():
    m, b = _belief()
    vs = vertical_candidates(b.poses, b.weights, m, CFG.candidates, CFG.coverage)
    assert 0 < len(vs) <= 30
    g = np.array([[v.grasp.x, v.grasp.y, v.grasp.z, v.grasp.yaw, v.grasp.width] for v in vs])
    c = compatible(g, g, CFG.coverage)
    assert not (c & ~np.eye(len(vs), dtype=bool)).any()
    induced = induced_grasps(b.poses, m.task_grasp, m.table_z)
    assert compatible(g, induced, CoverageConfig(pos_tol=1e-6, yaw_tol=1e-6)).any(axis=1).all()
    for v in vs:
        assert math.isclose(v.z_start - v.grasp.z, m.finger.approach_height)


def test_motion_time_grows_with_distance():
    m, b = _belief()
    p = horizontal_candidates(b.poses, b.weights, m, np.zeros(m.geometry.n_patches), CFG.candidates)[0]
    near = motion_time(p, np.asarray(p.start), CFG.candidates)
    far = motion_time(p, np.asarray(p.start) + [0.5, 0], CFG.candidates)
    assert near == p.length / CFG.candidates.sweep_speed + CFG.candidates.overhead_s
    assert far > near


def test_descents_the_belief_is_sure_will_hit_are_not_offered():
    """95 % of the belief at A, 5 % at B (A moved 30 mm across the handle): a descent at B's
    grasp lands on A's handle under 95 % of the belief and is dropped; A's is kept."""
    from dataclasses import replace

    mem = memory_for("hammer-t")
    rng = np.random.default_rng(4)
    a = mem.nominal_pose
    b = a + [0.0, 0.03, 0.0]
    poses = np.vstack([a + rng.normal(0, 0.0005, (243, 3)), b + rng.normal(0, 0.0005, (13, 3))])
    w = np.full(len(poses), 1.0 / len(poses))
    cfg, cov = CandidateConfig(), CoverageConfig()
    every = vertical_candidates(poses, w, mem, replace(cfg, max_vertical_hit=1.0), cov)
    kept = vertical_candidates(poses, w, mem, cfg, cov)
    hit, _, _ = mem.model.descents(poses, every)
    p_hit = w @ hit
    assert (p_hit > 0.9).any() and (p_hit < 0.1).any()
    assert [q.label for q in kept] == [q.label for q, p in zip(every, p_hit) if p <= cfg.max_vertical_hit]
