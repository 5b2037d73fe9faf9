"""The lab-like mesh set: written as a lab would bring its objects (STL + parts.toml), loaded
through the mesh path, segmented whole, its symmetry found from the mesh, and lifted by the
stale grasp when nothing moved and by DA-GRD-PI after a hidden perturbation."""


import numpy as np
import pytest
import trimesh

from sim_twin.lab_objects import LAB_OBJECT_NAMES, LAB_OBJECTS, write_lab_objects
from sim_twin.objects import mesh_yaw_symmetry, object_from_mesh
from test_frontend import coverage_at_random_poses
from trials.cli import main
from trials.episodes.spec import TrialSpec
from trials.episodes.twin_world import run_twin_episode as run_episode

# One worker for the module: each object's convex decomposition (V-HACD, about a second of CPU)
# is cached per process, and with the tests spread over the workers each of them decomposed every
# object again (the module alone: 54 s of CPU on three workers, 41 s with it on one).
pytestmark = pytest.mark.xdist_group("lab-objects")


@pytest.fixture(scope="module")
def lab_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("lab-objects")
    write_lab_objects(out)
    return out


def test_the_set_covers_the_lab_kinds_and_writes_meshes_with_their_parts(lab_dir):
    assert len(LAB_OBJECTS) >= 8
    kinds = " ".join(o.kind for o in LAB_OBJECTS)
    for kind in ("tall", "flat", "hollow", "handled", "symmetric", "L-shaped", "T-shaped"):
        assert kind in kinds
    for o in LAB_OBJECTS:
        obj = object_from_mesh(lab_dir / f"{o.name}.stl")
        assert obj.instruction == o.instruction and obj.mass == o.mass_kg
        assert obj.part_names == tuple(p.name for p in o.parts)
        assert np.allclose(trimesh.load(lab_dir / f"{o.name}.stl").extents, o.mesh().extents, atol=1e-6)


def test_symmetry_comes_from_the_mesh():
    turned = {n: mesh_yaw_symmetry(o.mesh()) for n, o in zip(LAB_OBJECT_NAMES, LAB_OBJECTS)}
    assert turned["can"] == turned["bottle"] == turned["pot"] == 0
    assert turned["mug"] == turned["drill"] == turned["remote"] == 1
    assert mesh_yaw_symmetry(trimesh.creation.box((0.05, 0.05, 0.03))) == 4
    assert mesh_yaw_symmetry(trimesh.creation.box((0.08, 0.04, 0.03))) == 2
    hexagon = trimesh.creation.cylinder(radius=0.04, height=0.03, sections=6)
    assert mesh_yaw_symmetry(hexagon) == 6


@pytest.mark.parametrize("name", LAB_OBJECT_NAMES)
def test_segmentation_keeps_every_part_of_a_mesh_object(lab_dir, name):
    obj = object_from_mesh(lab_dir / f"{name}.stl")
    rng = np.random.default_rng([11, LAB_OBJECT_NAMES.index(name)])
    for seed, pose, cover in coverage_at_random_poses(obj, rng, 3, 0.03):
        assert cover and min(cover.values()) >= 0.9, f"{name} seed {seed} at {np.round(pose, 3)}: {cover}"


@pytest.mark.parametrize("name", LAB_OBJECT_NAMES)
def test_the_stale_grasp_lifts_each_object_when_nothing_moved(lab_dir, name):
    rec = run_episode(TrialSpec(name, "ag", 1, seed=0, perturbation="none", mesh=str(lab_dir / f"{name}.stl")), 0)
    assert rec["outcome"] == "task_success", rec.get("abort_reason")
    assert rec["lift_rise_m"] >= 0.04


@pytest.mark.parametrize("name", ["bottle", "drill", "spray-bottle"])
def test_tall_objects_are_recovered_with_the_whole_hand(lab_dir, name):
    """Taller than the fingers: grasps high on them, sweeps with the palm above their top; the
    first perturbed episode of seed 0 that needs probes is recovered and lifted."""
    spec = TrialSpec(name, "da-grd-pi", 2, seed=0, mesh=str(lab_dir / f"{name}.stl"))
    rec = run_episode(spec, 1)
    assert rec["outcome"] != "aborted", rec.get("abort_reason")
    assert rec["probes"] >= 1 and rec["lift_success"]
    top = max(p.centre[2] + p.half_extents[2] for p in next(o for o in LAB_OBJECTS if o.name == name).parts)
    sweeps = [s["action"] for s in rec["steps"] if s["kind"] == "probe" and s["action"]["kind"] == "horizontal"]
    assert all(a["z"] + 0.078 > top for a in sweeps)  # the palm passed above the object


def test_dagrd_objects_writes_the_set_and_says_how_to_run_it(tmp_path, capsys):
    assert main(["objects", "--out", str(tmp_path / "objs")]) == 0
    out = capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "objs").glob("*.stl")) == sorted(f"{n}.stl" for n in LAB_OBJECT_NAMES)
    assert "dagrd trial --backend sim --object-mesh" in out and "grasp the bottle by the neck" in out


def test_a_box_named_for_another_part_gives_the_trial_its_instruction(lab_dir):
    """The mug's own instruction names its rim; a box drawn on its handle, with no --instruction,
    grasps it by the handle (the trial line `dagrd capture` prints ran into "names no known
    part"). A box on the rim, or an instruction given, leaves the instruction alone."""
    from trials.episodes.spec import validate, with_box_instruction

    mug = dict(object="mug", method="da-grd-pi", mesh=str(lab_dir / "mug.stl"))
    spec = with_box_instruction(TrialSpec(**mug, part_boxes=("handle:0:10,10,40,40",)))
    assert spec.instruction == "grasp the mug by the handle"
    validate(spec)
    assert with_box_instruction(TrialSpec(**mug, part_boxes=("rim:0:10,10,40,40",))).instruction is None
    given = TrialSpec(**mug, instruction="grasp the mug by the rim", part_boxes=("handle:0:10,10,40,40",))
    assert with_box_instruction(given).instruction == "grasp the mug by the rim"
