import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dagrd.se2 import to_object_frame, to_world_frame, weighted_pose_stats, wrap_angle, wrap_half_turn
from dagrd.types import Grasp

coord = st.floats(-1.0, 1.0, allow_nan=False)
ang = st.floats(-10.0, 10.0, allow_nan=False)


@given(coord, coord, ang, st.lists(st.tuples(coord, coord), min_size=1, max_size=8))
def test_world_object_round_trip(x, y, yaw, pts):
    pose = np.array([[x, y, yaw]])
    p = np.array(pts)
    back = to_object_frame(pose, to_world_frame(pose, p)[0])[0]
    np.testing.assert_allclose(back, p, atol=1e-9)


@given(coord, coord, ang)
def test_rotation_preserves_distances(x, y, yaw):
    pose = np.array([[x, y, yaw]])
    p = np.array([[0.1, 0.0], [0.0, 0.2]])
    w = to_world_frame(pose, p)[0]
    assert math.isclose(np.linalg.norm(w[0] - w[1]), np.linalg.norm(p[0] - p[1]), abs_tol=1e-12)


@given(coord, coord, ang, coord, coord, ang)
def test_grasp_world_object_round_trip(gx, gy, gyaw, x, y, yaw):
    g = Grasp(gx, gy, 0.02, gyaw, 0.08)
    back = g.in_world((x, y, yaw), 0.7).in_object((x, y, yaw), 0.7)
    assert math.isclose(back.x, gx, abs_tol=1e-9) and math.isclose(back.y, gy, abs_tol=1e-9)
    assert math.isclose(back.z, 0.02, abs_tol=1e-12)
    assert abs(wrap_angle(back.yaw - gyaw)) < 1e-9


@given(ang)
def test_wraps(a):
    assert -math.pi <= wrap_angle(a) < math.pi
    h = wrap_half_turn(a)
    assert -math.pi / 2 <= h < math.pi / 2
    assert abs(wrap_half_turn(a + math.pi) - h) < 1e-9 or abs(abs(wrap_half_turn(a + math.pi) - h) - math.pi) < 1e-9


@settings(max_examples=50)
@given(coord, coord, ang)
def test_pose_stats_of_identical_poses(x, y, yaw):
    poses = np.tile([x, y, yaw], (5, 1))
    mean, std = weighted_pose_stats(poses, np.ones(5))
    assert np.allclose(mean[:2], [x, y])
    assert abs(wrap_angle(mean[2] - yaw)) < 1e-6
    assert np.all(std < 1e-4)


def test_circular_mean_across_the_wrap():
    poses = np.array([[0, 0, math.pi - 0.1], [0, 0, -math.pi + 0.1]])
    mean, std = weighted_pose_stats(poses, np.ones(2))
    assert abs(abs(mean[2]) - math.pi) < 1e-9
    assert 0.05 < std[2] < 0.15


@settings(max_examples=200, deadline=None)
@given(st.tuples(*[st.floats(-1, 1)] * 2, st.floats(-4, 4)), st.tuples(*[st.floats(-1, 1)] * 2, st.floats(-4, 4)))
def test_compose_and_inverse_agree_with_the_vectorised_frames(a, b):
    from dagrd.se2 import compose, inverse, to_world_frame

    ident = compose(inverse(a), a)
    assert np.allclose(ident[:2], 0, atol=1e-12) and abs(ident[2]) < 1e-12
    p = compose(a, b)  # b's origin carried into the world by a, as to_world_frame carries points
    assert np.allclose(p[:2], to_world_frame(np.array([a]), np.array([b[:2]]))[0, 0], atol=1e-12)
    assert p[2] == pytest.approx(a[2] + b[2])
