import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dagrd.config import BeliefConfig
from dagrd.probe_model import closing_sweeps
from dagrd.shapes import SHAPES
from dagrd.types import Grasp, HorizontalProbe, VerticalProbe

from conftest import memory_for, oracle_for

names = st.sampled_from(sorted(SHAPES))
CFG = BeliefConfig()


def sweep_through(memory, heading, offset, z=None):
    """A sweep across the nominal object along ``heading`` at lateral ``offset``."""
    d = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-d[1], d[0]])
    c = memory.nominal_pose[:2]
    start = c - 0.25 * d + offset * n
    z = memory.table_z + 0.01 if z is None else z
    return HorizontalProbe((float(start[0]), float(start[1])), heading, 0.5, z)


@settings(max_examples=80, deadline=None)
@given(names, st.floats(0, 2 * math.pi), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05),
       st.floats(-0.8, 0.8))
def test_true_first_contact_is_consistent_with_the_remembered_geometry(name, heading, offset, dx, dyaw):
    """What the true shape does to a sweep, the remembered (partial, noisy) geometry allows,
    within the belief's own slack: a finger narrower by ``free_shrink`` touches nothing before
    the contact (less ``eps_c``), one wider by it touches something by then (plus the margin)."""
    m = memory_for(name)
    pose = m.nominal_pose + np.array([dx, 0.0, dyaw])
    probe = sweep_through(m, heading, offset)
    truth = oracle_for(name, pose).execute_probe(probe)
    _, sure, _ = m.model.sweeps(pose[None], [probe], shrink=CFG.free_shrink)
    _, maybe, _ = m.model.sweeps(pose[None], [probe], shrink=-CFG.free_shrink)
    tol = CFG.eps_c + CFG.free_shrink
    if truth.hit:
        assert sure[0, 0] >= truth.travel - tol
        assert maybe[0, 0] <= truth.travel + tol + CFG.free_shrink
    else:
        assert np.isinf(sure[0, 0])


@settings(max_examples=40, deadline=None)
@given(names, st.floats(0, 2 * math.pi), st.floats(-0.8, 0.8))
def test_sweep_far_from_the_object_misses(name, heading, dyaw):
    m = memory_for(name)
    pose = m.nominal_pose + np.array([0, 0, dyaw])
    probe = sweep_through(m, heading, m.geometry.radius + 0.03)
    hit, travel, patch = m.model.sweeps(pose[None], [probe])
    assert not hit[0, 0] and np.isinf(travel[0, 0]) and patch[0, 0] == -1


def test_batched_predictions_equal_one_pose_at_a_time():
    m = memory_for("hammer-t")
    rng = np.random.default_rng(3)
    poses = m.nominal_pose + rng.uniform(-1, 1, (5000, 3)) * [0.05, 0.05, 0.8]
    probes = [sweep_through(m, h, o) for h in (0.0, 1.0, 2.5) for o in (-0.02, 0.0, 0.03)]
    hit, travel, patch = m.model.sweeps(poses, probes)
    for i in rng.choice(len(poses), 25, replace=False):
        h1, t1, p1 = m.model.sweeps(poses[i:i + 1], probes)
        assert np.array_equal(h1[0], hit[i]) and np.array_equal(p1[0], patch[i])
        assert np.allclose(t1[0], travel[i])


def test_descent_above_the_object_hits_its_top():
    m = memory_for("box")
    g = Grasp(m.origin_xy[0], m.origin_xy[1], m.table_z + 0.015, 0.0, 0.02)  # fingers on the top face
    hit, top, _ = m.model.descents(m.nominal_pose[None], [VerticalProbe(g, g.z + 0.1)])
    assert hit[0, 0] and abs(top[0, 0] - (m.table_z + 0.04)) < 0.003
    wide = Grasp(g.x, g.y, g.z, math.pi / 2, 0.09)  # the task grasp straddles the box
    hit, _, _ = m.model.descents(m.nominal_pose[None], [VerticalProbe(wide, g.z + 0.1)])
    assert not hit[0, 0]


def test_closing_sweeps_meet_in_the_middle():
    m = memory_for("box")
    g = m.stale_grasp
    a, b = closing_sweeps(g, m.finger)
    assert math.isclose(a.length, g.width / 2) and math.isclose(b.length, g.width / 2)
    assert np.allclose(a.end + m.finger.thickness / 2 * a.direction, [g.x, g.y])
    hit, _ = m.model.hits(m.nominal_pose[None], [a, b])
    assert hit.all()  # the box is between the fingers at the nominal pose


def test_contact_residual_is_small_on_the_surface_and_inf_far_away():
    m = memory_for("torus")
    pose = m.nominal_pose[None]
    on_rim = np.array([[m.origin_xy[0] + 0.06, m.origin_xy[1], 0.015]])
    far = np.array([[m.origin_xy[0] + 0.2, m.origin_xy[1], 0.015]])
    assert m.model.match_contact(pose, on_rim, 0.006, None)[0] < 0.004
    assert np.isinf(m.model.match_contact(pose, far, 0.006, None)[0])
    # In xyz, a contact above the ring's top (30 mm) cannot be explained.
    high = on_rim.copy()
    high[0, 2] = 0.08
    assert np.isinf(m.model.match_contact(pose, high, 0.006, (0.074, 0.086))[0])


@settings(max_examples=60, deadline=None)
@given(names, st.integers(0, 2**31 - 1), st.sampled_from([1, 2, 40, 230]), st.floats(0.002, 0.02),
       st.floats(0.0, 0.01), st.booleans())
def test_contact_excess_is_the_kd_tree_match_exactly(name, seed, k, radius_xy, eps, heights):
    """The bounded search gives the same numbers as querying every candidate, for contacts on,
    near and far from the surface, in both contact models."""
    m = memory_for(name)
    rng = np.random.default_rng(seed)
    poses = m.nominal_pose + rng.uniform(-1, 1, (300, 3)) * [0.04, 0.04, 0.6]
    surface = m.model.geometry.points[rng.integers(0, len(m.model.geometry.points), k)]
    c, s_ = math.cos(m.nominal_pose[2]), math.sin(m.nominal_pose[2])
    world = np.column_stack((m.nominal_pose[0] + c * surface[:, 0] - s_ * surface[:, 1],
                             m.nominal_pose[1] + s_ * surface[:, 0] + c * surface[:, 1],
                             m.table_z + surface[:, 2]))
    points = world + rng.normal(0, 0.01, (k, 3)) * [1, 1, 0.5]
    z_range = (m.table_z, m.table_z + 0.02) if heights else None
    radius = radius_xy + eps
    want = np.maximum(m.model.match_contact(poses, points, radius, z_range) - radius_xy, 0.0)
    got = m.model.contact_excess(poses, points, radius_xy, radius, z_range)
    assert np.array_equal(got, want)


def test_contact_excess_meets_every_case_a_palm_contact_has():
    """Zero (a candidate on the surface), a positive excess and no match, all in one batch."""
    m = memory_for("torus")
    rng = np.random.default_rng(3)
    poses = m.nominal_pose + rng.uniform(-1, 1, (400, 3)) * [0.05, 0.05, 0.8]
    pts = m.model.geometry.points[::40]
    c, s_ = math.cos(m.nominal_pose[2]), math.sin(m.nominal_pose[2])
    world = np.column_stack((m.nominal_pose[0] + c * pts[:, 0] - s_ * pts[:, 1],
                             m.nominal_pose[1] + s_ * pts[:, 0] + c * pts[:, 1], np.full(len(pts), m.table_z)))
    got = m.model.contact_excess(poses, world[:3], 0.004, 0.008, None)
    want = np.maximum(m.model.match_contact(poses, world[:3], 0.008, None) - 0.004, 0.0)
    assert np.array_equal(got, want)
    assert (got == 0).any() and ((got > 0) & np.isfinite(got)).any() and np.isinf(got).any()
