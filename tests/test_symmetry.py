"""A shape the view shows to be unchanged by turning is recognised, and hypotheses that differ
only by such a turn agree on the grasp; scoring a torus grasp forgives the turn and nothing else."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dagrd.config import CoverageConfig
from dagrd.coverage import best_grasp
from dagrd.symmetry import SymmetryAxis, detect_symmetry, turn_to_reference
from dagrd.types import Grasp
from trials.results.evaluate import grasp_error_modulo_turn

from conftest import memory_for


def _cloud(kind: str, centre, size: float, rng: np.random.Generator) -> np.ndarray:
    """Top-surface points of a ring, a disc, a square or a bar, with 1 mm of noise."""
    n = 4000
    if kind in ("ring", "disc"):
        r = np.sqrt(rng.uniform((0.6 * size) ** 2 if kind == "ring" else 0.0, size ** 2, n))
        a = rng.uniform(-math.pi, math.pi, n)
        xy = np.column_stack((r * np.cos(a), r * np.sin(a)))
    elif kind == "square":
        xy = rng.uniform(-size, size, (n, 2))
    else:
        xy = rng.uniform(-1, 1, (n, 2)) * [size, 0.3 * size]
    xy += centre
    z = np.full(n, 0.02) + rng.normal(0, 0.001, n)
    return np.column_stack((xy + rng.normal(0, 0.001, (n, 2)), z))


@settings(max_examples=25, deadline=None)
@given(st.sampled_from(["ring", "disc"]), st.floats(-0.01, 0.01), st.floats(-0.01, 0.01), st.floats(0.02, 0.08),
       st.integers(0, 2 ** 31))
def test_rings_and_discs_are_symmetric_about_their_centre(kind, cx, cy, size, seed):
    axis = detect_symmetry(_cloud(kind, (cx, cy), size, np.random.default_rng(seed)))
    assert axis is not None
    assert math.hypot(axis.centre[0] - cx, axis.centre[1] - cy) < 0.002
    assert abs(axis.radius - size) < 0.003


@settings(max_examples=25, deadline=None)
@given(st.floats(-0.01, 0.01), st.floats(-0.01, 0.01), st.floats(0.02, 0.06), st.integers(0, 2 ** 31))
def test_a_square_is_symmetric_under_a_quarter_turn_and_a_bar_is_not(cx, cy, size, seed):
    rng = np.random.default_rng(seed)
    square = detect_symmetry(_cloud("square", (cx, cy), size, rng))
    assert square is not None and abs(square.period - math.pi / 2) < 1e-12
    assert math.hypot(square.centre[0] - cx, square.centre[1] - cy) < 0.002
    assert detect_symmetry(_cloud("bar", (cx, cy), size, rng)) is None


def test_the_synthetic_torus_alone_is_symmetric():
    for name in ("box", "l-shape", "hammer-t"):
        assert memory_for(name).symmetry is None
    assert memory_for("torus").symmetry is not None


@settings(max_examples=50, deadline=None)
@given(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-3.1, 3.1), st.floats(-0.01, 0.01),
       st.floats(-0.01, 0.01))
def test_a_turn_about_the_axis_keeps_the_axis_and_faces_the_grasp_to_the_reference(x, y, yaw, cx, cy):
    axis = SymmetryAxis((cx, cy), 0.06)
    g_xy, ref = (0.045, 0.01), (0.6, 0.1)
    pose = np.array([[0.5 + x, y, yaw]])
    turned = turn_to_reference(pose, axis, g_xy, ref)[0]

    def world(p, q):
        c, s = math.cos(p[2]), math.sin(p[2])
        return np.array([p[0] + c * q[0] - s * q[1], p[1] + s * q[0] + c * q[1]])

    a0, a1 = world(pose[0], (cx, cy)), world(turned, (cx, cy))
    assert np.allclose(a0, a1, atol=1e-9)  # the same axis: the same object
    g = world(turned, g_xy) - a1
    to_ref = np.asarray(ref) - a1
    assert abs(g[0] * to_ref[1] - g[1] * to_ref[0]) < 1e-9 and g @ to_ref > 0  # on the ray


@settings(max_examples=50, deadline=None)
@given(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-3.1, 3.1), st.integers(-3, 3))
def test_quarter_turned_twins_get_one_representative(x, y, yaw, k):
    axis = SymmetryAxis((0.002, -0.001), 0.03, math.pi / 2)
    a = axis.centre
    pose = np.array([0.5 + x, y, yaw])
    c, s = math.cos(yaw), math.sin(yaw)
    pivot = pose[:2] + [c * a[0] - s * a[1], s * a[0] + c * a[1]]  # the axis in the world
    t = k * math.pi / 2
    ct, st_ = math.cos(t), math.sin(t)
    rel = pose[:2] - pivot
    twin = np.array([pivot[0] + ct * rel[0] - st_ * rel[1], pivot[1] + st_ * rel[0] + ct * rel[1], yaw + t])
    reps = turn_to_reference(np.stack([pose, twin]), axis, (0.0, 0.0), (0.5, 0.0))
    assert np.allclose(reps[0], reps[1], atol=1e-9)
    assert abs(reps[0][2]) <= math.pi / 4 + 1e-9


def test_hypotheses_differing_by_a_turn_agree_on_a_grasp_once_turned():
    mem = memory_for("torus")
    rng = np.random.default_rng(0)
    n = 256
    poses = mem.nominal_pose + np.column_stack((rng.normal(0, 0.002, n), rng.normal(0, 0.002, n),
                                                rng.uniform(-math.radians(45), math.radians(45), n)))
    w = np.full(n, 1.0 / n)
    cfg = CoverageConfig()
    raw = best_grasp(poses, w, mem.task_grasp, mem.table_z, cfg)
    turned = best_grasp(mem.grasp_poses(poses), w, mem.task_grasp, mem.table_z, cfg)
    assert raw.coverage < 0.5 and turned.coverage > 0.9
    # Spread in position is not forgiven: the same turned belief 3 cm wide covers far less.
    wide = poses + np.column_stack((rng.uniform(-0.03, 0.03, n), rng.uniform(-0.03, 0.03, n), np.zeros(n)))
    assert best_grasp(mem.grasp_poses(wide), w, mem.task_grasp, mem.table_z, cfg).coverage < 0.5


@settings(max_examples=50, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-0.02, 0.02), st.floats(-0.3, 0.3))
def test_torus_task_error_forgives_the_turn_only(turn, radial, dyaw):
    axis = (0.5, 0.0)
    tg = Grasp(0.548, 0.0, 0.01, 0.0, 0.07)
    c, s = math.cos(turn), math.sin(turn)
    r = 0.048 + radial
    g = Grasp(axis[0] + c * r, axis[1] + s * r, 0.01, turn + dyaw, 0.07)
    pos, yaw = grasp_error_modulo_turn(g, tg, axis, 0)
    lined_up = (abs(radial), abs(math.remainder(dyaw, math.pi)))  # the turn that lines the positions up
    assert pos >= abs(radial) - 1e-9  # no turn brings tg nearer than its circle
    assert (pos / 0.01) ** 2 + (yaw / math.radians(10)) ** 2 <= (lined_up[0] / 0.01) ** 2 + (lined_up[1] / math.radians(10)) ** 2 + 1e-9
    strict = grasp_error_modulo_turn(g, tg, axis, 1)
    assert (pos / 0.01) ** 2 + (yaw / math.radians(10)) ** 2 <= (strict[0] / 0.01) ** 2 + (strict[1] / math.radians(10)) ** 2 + 1e-9


def test_near_the_axis_every_turn_symmetry_never_scores_below_strict():
    """A bottle's neck grasp 3 mm off the axis, executed 2 mm off the task grasp with its yaw:
    strictly a task success; lining the positions up would turn the yaw 90 deg away."""
    axis = (0.5, 0.0)
    tg = Grasp(0.503, 0.0, 0.19, 0.0, 0.05)
    g = Grasp(0.5, 0.003, 0.19, 0.0, 0.05)
    strict = grasp_error_modulo_turn(g, tg, axis, 1)
    pos, yaw = grasp_error_modulo_turn(g, tg, axis, 0)
    assert strict[0] < 0.01 and strict[1] < 1e-9
    assert pos <= strict[0] + 1e-9 and yaw < math.radians(10)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 3), st.floats(-0.004, 0.004), st.floats(-0.3, 0.3))
def test_cube_task_error_forgives_quarter_turns_only(k, dx, dyaw):
    axis = (0.5, 0.0)
    tg = Grasp(0.505, 0.002, 0.012, 0.0, 0.085)
    t = k * math.pi / 2
    c, s = math.cos(t), math.sin(t)
    x, y = tg.x - axis[0], tg.y - axis[1]
    g = Grasp(axis[0] + c * x - s * y + dx, axis[1] + s * x + c * y, 0.012, t + dyaw, 0.085)
    pos, yaw = grasp_error_modulo_turn(g, tg, axis, 4)
    assert abs(pos - abs(dx)) < 1e-9 and abs(yaw - abs(math.remainder(dyaw, math.pi))) < 1e-9
    # An eighth of a turn is no symmetry of a cube.
    assert grasp_error_modulo_turn(Grasp(tg.x, tg.y, tg.z, math.pi / 4, tg.width), tg, axis, 4)[1] > 0.7
