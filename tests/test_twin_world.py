"""The twin as trial code sees it: objects, probes through the executor, grasps, cameras."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dagrd.perception import frame_points
from dagrd.types import Grasp, HorizontalProbe, VerticalProbe
from sim_twin.arm import _rotvec
from sim_twin.objects import OBJECT_NAMES, get_object, object_from_mesh
from sim_twin.world import TwinWorld, sample_perturbation
from trials.episodes.executor import BACK_OFF, DeviceExecutor, MotionOutsideLimits
from trials.limits import MotionLimits

NOMINAL = (0.5, 0.0, 0.0)


def world_and_executor(name, contact_position="pad", nominal=NOMINAL):
    w = TwinWorld(get_object(name), nominal)
    for dev in w.devices():
        dev.connect()
    w.gripper.activate()
    return w, DeviceExecutor(w.arm, w.gripper, w.fsr, w.wrench, contact_position=contact_position)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_each_object_settles_and_its_known_grasp_lifts_it(name):
    w, ex = world_and_executor(name)
    assert w.evaluator.on_table()
    x, y, _ = w.evaluator.object_pose()
    assert math.hypot(x - NOMINAL[0], y - NOMINAL[1]) < 0.002
    g = get_object(name).grasp
    h0 = w.evaluator.object_height()
    heights = []
    lift = ex.limits.lift_height

    def watch():  # the object's height while the gripper holds it up
        heights.append(w.evaluator.object_height() - h0)

    w.sim.every(0.05, watch)
    out = ex.execute_grasp(Grasp(NOMINAL[0] + g.x, NOMINAL[1] + g.y, g.z, g.yaw, g.width))
    assert not out.descent.hit and out.caught and out.lifted, out
    assert max(heights) > 0.9 * lift
    assert w.evaluator.on_table()  # set back down


def test_sweep_across_the_object_stops_at_its_surface():
    w, ex = world_and_executor("cube", contact_position="exact")
    probe = HorizontalProbe((0.3, 0.005), 0.0, 0.4, 0.012)
    out = ex.execute_probe(probe)
    assert out.hit and out.source in ("fsr0", "fsr1")  # whichever finger led
    c = out.contact.points[0]
    assert out.contact.radius_xy == 0.0
    assert abs(c[0] - (0.5 - 0.025)) < 0.003 and abs(c[1] - 0.005) < 0.0135
    # travel is the sensing finger's: its centre stops half a finger short of the face
    assert abs(out.travel - (0.5 - 0.025 - 0.006 - 0.3)) < 0.004
    x, y, _ = w.evaluator.object_pose()
    assert math.hypot(x - 0.5, y) < 0.004  # pushed at most a few mm


def test_after_a_lateral_contact_the_pad_backs_off_before_rising():
    """Rising straight from a contact drags the pad up the object's side (a millimetre or so
    of push on the game controller per contact); the executor backs off along the sweep first."""
    w, ex = world_and_executor("cube")
    seen = {}
    rise = ex._retreat

    def watched_retreat():
        seen["tcp"], seen["before"] = ex.arm.tcp_pose(), np.array(w.evaluator.object_pose())
        rise()
        seen["after"] = np.array(w.evaluator.object_pose())

    ex._retreat = watched_retreat
    out = ex.execute_probe(HorizontalProbe((0.3, 0.005), 0.0, 0.4, 0.012))
    assert out.hit
    lead = ex.finger.thickness / 2 + w.gripper.state().width_m / 2
    stop_x = 0.3 + out.travel - lead  # the TCP when the contact was felt
    assert seen["tcp"][0] < stop_x - 0.5 * BACK_OFF  # the stop itself runs on a few mm past it
    moved = seen["after"] - seen["before"]
    assert math.hypot(moved[0], moved[1]) < 3e-4 and abs(moved[2]) < math.radians(0.2)


def test_pad_centre_contacts_report_the_pad_not_the_point():
    _, ex = world_and_executor("cube", contact_position="pad")
    out = ex.execute_probe(HorizontalProbe((0.3, 0.012), 0.0, 0.4, 0.012))
    assert out.hit
    c = out.contact.points[0]
    assert abs(c[1] - 0.012) < 1e-3 and out.contact.radius_xy == pytest.approx(0.0135)
    assert abs(c[0] - 0.475) < 0.005


def test_sweep_beside_the_object_is_a_miss():
    _, ex = world_and_executor("cube")
    out = ex.execute_probe(HorizontalProbe((0.3, 0.025 + 0.0135 + 0.01), 0.0, 0.4, 0.012))
    assert not out.hit and out.travel == pytest.approx(0.4)


def test_descent_onto_the_top_is_a_vertical_hit_at_its_height():
    _, ex = world_and_executor("hammer")
    out = ex.execute_probe(VerticalProbe(Grasp(0.595, 0.0, 0.006, 0.0, 0.02), 0.1))
    assert out.hit and out.source == "ft" and len(out.contact.points) == 2  # either fingertip
    assert out.contact.points[0, 0] - out.contact.points[1, 0] == pytest.approx(0.02 + 0.012, abs=1e-3)
    assert abs(out.contact.z_low - 0.032) < 0.004  # the head is 32 mm tall


def test_perturbation_is_hidden_applied_and_settled():
    w, _ = world_and_executor("hammer")
    d = sample_perturbation(np.random.default_rng(3))
    w.perturb(*d)
    x, y, yaw = w.evaluator.object_pose()
    assert math.hypot(x - NOMINAL[0] - d[0], y - d[1]) < 0.003 and abs(yaw - d[2]) < math.radians(1)
    assert w.evaluator.on_table()
    # The devices expose no pose: only the evaluator does.
    for dev in (w.arm, w.gripper, w.fsr, w.wrench, *w.cameras):
        assert not any("object_pose" in a for a in dir(dev))


def test_motions_outside_the_workspace_are_refused_before_moving():
    w, _ = world_and_executor("cube")
    ex = DeviceExecutor(w.arm, w.gripper, w.fsr, w.wrench,
                        limits=MotionLimits(workspace=(0.3, 0.7, -0.2, 0.2, 0.0, 0.4)))
    before = w.arm.tcp_pose()
    with pytest.raises(MotionOutsideLimits, match="outside the workspace"):
        ex.execute_probe(HorizontalProbe((0.1, 0.0), 0.0, 0.3, 0.012))
    assert np.allclose(w.arm.tcp_pose()[:3], before[:3], atol=0.002)


def test_cameras_see_the_object_where_it_is():
    w, _ = world_and_executor("cube")
    for cam in w.cameras:
        f = cam.capture()
        pw, _ = frame_points(f)
        top = pw[pw[:, 2] > 0.045]
        assert len(top) > 50
        assert np.all(np.abs(top[:, 0] - 0.5) < 0.03) and np.all(np.abs(top[:, 1]) < 0.03)
        assert np.median(top[:, 2]) == pytest.approx(0.05, abs=0.002)
        assert f.color.shape == (*f.depth_m.shape, 3) and f.color.dtype == np.uint8


def test_lab_meshes_load_with_clear_errors(tmp_path):
    import trimesh

    path = tmp_path / "mug.stl"
    trimesh.creation.cylinder(radius=0.04, height=0.09).export(path)
    obj = object_from_mesh(path, mass=0.3)
    assert obj.part_names == ("body",) and obj.grasp.width <= 0.14
    w = TwinWorld(obj, NOMINAL)
    assert w.evaluator.on_table()
    with pytest.raises(ValueError, match="no such mesh file"):
        object_from_mesh(tmp_path / "none.stl", mass=0.3)
    with pytest.raises(ValueError, match=r"90 m across .*1-40 cm across; if the file is in mm, try --mesh-scale 1\b"):
        object_from_mesh(path, mass=0.3, scale=1000)
    with pytest.raises(ValueError, match=r"9e-05 m across .*if the file is in m but scaled as mm, try --mesh-scale 1\b"):
        object_from_mesh(path, mass=0.3, scale=0.001)
    bad = tmp_path / "x.txt"
    bad.write_text("nope")
    with pytest.raises(ValueError, match="not a mesh file"):
        object_from_mesh(bad, mass=0.3)


def test_a_part_annotation_next_to_a_mesh_names_its_parts(tmp_path):
    import trimesh

    from trials.episodes.capture import twin_part_regions

    mesh = trimesh.util.concatenate([trimesh.creation.box((200, 25, 25)),  # a hammer in mm
                                     trimesh.creation.box((30, 100, 30)).apply_translation((100, 0, 2.5))])
    path = tmp_path / "mallet.stl"
    mesh.export(path)
    (tmp_path / "mallet.parts.toml").write_text(
        '[[part]]\nname = "handle"\ncentre = [-20, 0, 0]\nhalf_extents = [80, 12.5, 12.5]\n\n'
        '[[part]]\nname = "head"\ncentre = [100, 0, 2.5]\nhalf_extents = [15, 50, 15]\n')
    obj = object_from_mesh(path, mass=0.4, scale=0.001)
    assert obj.part_names == ("handle", "head") and obj.instruction == "grasp the mallet by the handle"
    head = [r for r in twin_part_regions(obj, (0.5, 0.0, 0.0), 0.0) if r.name == "head"][0]
    assert head.half_extents == pytest.approx((0.015, 0.05, 0.015))
    (tmp_path / "mallet.parts.toml").write_text('[[part]]\nname = "handle"\ncentre = [0, 0]\n')
    with pytest.raises(ValueError, match="part 1 \\(handle\\): field 'centre' must be three numbers"):
        object_from_mesh(path, mass=0.4, scale=0.001)


@pytest.mark.parametrize("scale, hint", [(10.0, "check the file's units and --mesh-scale"), (0.05, "--mesh-scale")])
def test_an_implausible_mesh_is_refused_before_anything_is_written(tmp_path, capsys, scale, hint):
    import trimesh

    from trials.cli import main

    path = tmp_path / "cup.stl"
    trimesh.creation.cylinder(radius=0.04, height=0.09).export(path)
    out = tmp_path / "run"
    assert main(["trial", "--object-mesh", str(path), "--mesh-scale", str(scale), "--episodes", "1",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "cup.stl" in err and "m across after scale" in err and hint in err and err.count("\n") == 1
    assert not out.exists()


_unit = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.tuples(_unit, _unit, _unit, _unit).filter(lambda q: 1e-3 < sum(x * x for x in q)),
       st.sampled_from([1.0, 1e-9, math.pi - 1e-7]))
def test_the_tcp_rotation_vector_is_scipys(q, shrink):
    """The TCP pose's rotation vector (MuJoCo's quaternion, not scipy's Rotation, at the emulated
    controller's 500 Hz) is scipy's, also near the identity and near a half turn (where either
    sign of the axis is the same rotation)."""
    r = Rotation.from_quat(q)
    angle = r.magnitude()
    if shrink != 1.0:
        r = Rotation.from_rotvec(r.as_rotvec() / max(angle, 1e-12) * shrink)
    mine = np.array(_rotvec(r.as_matrix()))
    assert np.linalg.norm(mine) <= math.pi + 1e-9
    assert np.allclose(Rotation.from_rotvec(mine).as_matrix(), r.as_matrix(), atol=1e-9)
    if r.magnitude() < math.pi - 1e-3:
        assert np.allclose(mine, r.as_rotvec(), atol=1e-9)
