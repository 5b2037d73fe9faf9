"""The visual front end on twin captures of every object, and on synthetic frames."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from dagrd.grounding import ImageBoxPart, PartNameGrounder, match_part
from hypothesis import given, settings
from hypothesis import strategies as st

from dagrd.perception import camera_offset, fit_table_plane, largest_cluster, segment_object, sparse_points
from sim_twin.objects import OBJECT_NAMES, get_object
from sim_twin.world import TwinWorld
from trials.episodes.capture import capture, twin_grounder, twin_part_regions
from trials.episodes.executor import DeviceExecutor

NOMINAL = (0.5, 0.0, 0.0)
WORKSPACE = (0.3, 0.7, -0.25, 0.25)


def twin_capture(name):
    obj = get_object(name)
    w = TwinWorld(obj, NOMINAL)
    for dev in w.devices():
        dev.connect()
    w.gripper.activate()
    return w, obj, capture(w.cameras, obj.instruction, twin_grounder(obj, NOMINAL, 0.0), workspace=WORKSPACE)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_capture_segments_grounds_and_proposes_a_grasp_that_lifts(name):
    w, obj, cap = twin_capture(name)
    pts = cap.segmentation.points
    parts = twin_part_regions(obj, NOMINAL, 0.0)
    on_object = np.zeros(len(pts), bool)
    for p in parts:
        on_object |= p.contains(pts, margin=0.004)  # depth noise is 1 mm
    assert len(pts) > 500 and on_object.mean() > 0.99
    # The grounded region is the named part.
    named = [p for p in parts if p.name == cap.region.part][0]
    assert cap.region.part in obj.instruction
    assert named.contains(pts[cap.region.mask], margin=0.004).mean() > 0.98
    # The stale grasp lies on that part and lifts the object when nothing has moved.
    g = cap.memory.stale_grasp
    assert named.contains(np.array([[g.x, g.y, named.centre[2]]]), margin=0.01)[0]
    out = DeviceExecutor(w.arm, w.gripper, w.fsr, w.wrench).execute_grasp(g)
    assert not out.descent.hit and out.caught and out.lifted


def test_memory_frame_and_task_grasp_are_consistent():
    _, _, cap = twin_capture("hammer")
    m = cap.memory
    assert abs(m.geometry.points[:, 2].min()) < 0.006  # O sits on the table
    g_w = cap.proposals[0].grasp
    assert np.allclose([m.stale_grasp.x, m.stale_grasp.y, m.stale_grasp.z], [g_w.x, g_w.y, g_w.z])


def test_an_instruction_naming_no_part_lists_the_known_parts():
    with pytest.raises(ValueError, match="names no known part; known parts: handle, head"):
        match_part("grasp the hammer by the claw", ["handle", "head"])
    assert match_part("pick up the binoculars by the left barrel", ["left barrel", "right barrel", "bridge"]) == "left barrel"


def test_an_image_box_grounds_the_pixels_inside_it():
    w, obj, cap = twin_capture("hammer")
    seg = cap.segmentation
    v, u = seg.pixels[seg.frame_index == 0].T
    box = (int(u.min()), int(v.min()), int(np.median(u)), int(v.max()))
    region = PartNameGrounder([ImageBoxPart("left half", 0, box)]).ground("the left half please", seg)
    sel = seg.pixels[region.mask]
    assert region.mask.sum() > 10 and np.all(sel[:, 1] <= box[2]) and np.all(seg.frame_index[region.mask] == 0)


def _synthetic_frame(depth):
    K = np.array([[200.0, 0, 31.5], [0, 200.0, 23.5], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down from z = 1
    T[2, 3] = 1.0
    return SimpleNamespace(depth_m=depth, K=K, T_world_camera=T)


def test_table_plane_and_largest_cluster_on_synthetic_depth():
    depth = np.full((48, 64), 1.0)  # the table at z = 0
    depth[10:20, 10:20] = 0.95  # a 5 cm block
    depth[30:33, 50:53] = 0.98  # a small crumb
    seg = segment_object([_synthetic_frame(depth)], (-1, 1, -1, 1), np.random.default_rng(0))
    assert abs(seg.table.offset) < 1e-6 and seg.table.normal[2] > 0.999
    assert len(seg.points) == 100 and np.allclose(seg.points[:, 2], 0.05)
    with pytest.raises(ValueError, match="nothing stands on the table"):
        segment_object([_synthetic_frame(np.full((48, 64), 1.0))], (-1, 1, -1, 1), np.random.default_rng(0))


@settings(max_examples=40, deadline=None)
@given(pitch=st.floats(0.001, 0.005), rows=st.integers(1, 12), tilt=st.floats(0.0, 1.2),
       lone=st.integers(0, 6), seed=st.integers(0, 2**16))
def test_sparse_points_are_the_lone_ones_and_never_a_surface_or_a_sliver(pitch, rows, tilt, lone, seed):
    """A grid of pixel footprints, tilted up to 69 degrees, keeps every point (one row, a
    one-pixel sliver, all but its two end pixels); points farther than 3 footprints from
    everything are flagged, each of them."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(20), np.arange(rows))
    grid = np.column_stack((u.ravel() * pitch, v.ravel() * pitch * math.cos(tilt), v.ravel() * pitch * math.sin(tilt)))
    far = []
    while len(far) < lone:
        p = rng.uniform(-0.1, 0.1, 3)
        if all(np.linalg.norm(np.vstack((grid, *far)) - p, axis=1) > 3 * pitch):
            far.append(p[None])
    pts = np.vstack((grid, *far))
    flagged = sparse_points(pts, np.full(len(pts), 2.5 * pitch), 3)
    ends = [0, len(grid) - 1] if rows == 1 else []
    assert not np.delete(flagged[:len(grid)], ends).any() and flagged[len(grid):].all()


def _box_faces(lo, hi, pitch, faces, phase=0.0):
    """Points on the named faces of an axis-aligned box (top, +x, +y, -y), one per ``pitch``,
    the grid starting ``phase`` in from the corner."""
    out = []
    g = lambda a, b: np.arange(a + phase, b + 1e-9, pitch)
    for f in faces:
        if f == "top":
            x, y = np.meshgrid(g(lo[0], hi[0]), g(lo[1], hi[1]))
            out.append(np.column_stack((x.ravel(), y.ravel(), np.full(x.size, hi[2]))))
        elif f == "+x":
            y, z = np.meshgrid(g(lo[1], hi[1]), g(lo[2], hi[2]))
            out.append(np.column_stack((np.full(y.size, hi[0]), y.ravel(), z.ravel())))
        else:
            x, z = np.meshgrid(g(lo[0], hi[0]), g(lo[2], hi[2]))
            out.append(np.column_stack((x.ravel(), np.full(x.size, hi[1] if f == "+y" else lo[1]), z.ravel())))
    return np.vstack(out)


@settings(max_examples=25, deadline=None)
@given(dx=st.floats(-0.008, 0.008), dy=st.floats(-0.008, 0.008), noise=st.floats(0.0, 0.0005), seed=st.integers(0, 2**16))
def test_camera_offset_finds_the_shift_between_two_cameras_that_share_only_the_top_and_front(dx, dy, noise, seed):
    """Two cameras from the +x side: both see the top and the +x face, one the +y face, the other
    the -y face. The shift along the table between their clouds is found to 2 mm, along y too,
    which no shared face but the tops' outline fixes. (The rest: the row of a side face at the
    top's height reaches the true edge, where the other camera's last row on the top falls up to
    a pixel short; on these boxes y comes out 1.7 mm off at no shift.)"""
    rng = np.random.default_rng(seed)
    lo, hi = np.array([0.45, -0.03, 0.0]), np.array([0.53, 0.04, 0.05])
    left = _box_faces(lo, hi, 0.0024, ("top", "+x", "+y"))
    right = _box_faces(lo, hi, 0.0024, ("top", "+x", "-y"), phase=0.0011) + np.array([dx, dy, 0.0])
    left, right = (p + rng.normal(0, noise, p.shape) for p in (left, right))
    t = camera_offset(right, left)
    assert np.hypot(t[0] + dx, t[1] + dy) < 0.002, (t, dx, dy)


def test_ransac_ignores_an_object_and_finds_a_tilted_table():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.3, 0.3, (3000, 2))
    tilt = math.radians(3)
    table = np.column_stack((xy, 0.7 + xy[:, 0] * math.tan(tilt)))
    box = np.column_stack((rng.uniform(-0.03, 0.03, (800, 2)), rng.uniform(0.72, 0.76, 800)))
    plane = fit_table_plane(np.vstack((table, box)), rng)
    assert math.degrees(math.acos(plane.normal[2])) == pytest.approx(3, abs=0.2)
    assert np.abs(plane.height(table)).max() < 1e-6
    assert len(largest_cluster(box, 0.01)) == len(box)


def test_dagrd_capture_writes_what_a_person_reads_part_boxes_from(tmp_path, capsys):
    import json

    import cv2

    from trials.cli import main

    out = tmp_path / "cap"
    assert main(["capture", "--object", "stapler", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    info = json.loads((out / "capture.json").read_text())
    assert info["points"] > 500 and len(info["cameras"]) == 2
    assert abs(info["table_height_m"]) < 0.001 and info["table_tilt_deg"] < 0.1  # the nominal twin's cameras: registered
    for c in info["cameras"]:
        k = c["camera"]
        color = cv2.imread(str(out / f"camera{k}-color.png"))
        depth = np.load(out / f"camera{k}-depth.npy")
        over = cv2.imread(str(out / f"camera{k}-overlay.png"))
        assert color.shape[:2] == depth.shape == (c["size"][1], c["size"][0])
        assert over.shape[0] % color.shape[0] == 0 and over.shape[1] % color.shape[1] == 0  # drawn at a whole scale
        u0, v0, u1, v1 = c["object_box"]
        assert 0 <= u0 < u1 < c["size"][0] and 0 <= v0 < v1 < c["size"][1] and depth[v0:v1 + 1, u0:u1 + 1].max() > 0
    import trimesh

    assert len(trimesh.load(out / "cloud.ply").vertices) == info["points"]
    hint = [line for line in printed.splitlines() if "--part-box" in line][0].strip()
    best = max(info["cameras"], key=lambda c: c["object_pixels"])
    box = ",".join(str(v) for v in best["object_box"])
    part = next(p for p in ("top", "body", "handle", "arm") if f"--part-box {p}:" in hint)  # the instruction's part
    assert hint.startswith("dagrd trial --backend sim --object stapler") and f"--part-box {part}:{best['camera']}:{box}" in hint
    assert f"camera{best['camera']}-overlay.png" in printed  # the overlay of the camera the line names
    # the line runs as printed (one episode of it here, into this test's directory)
    argv = hint.split()[1:]
    argv[argv.index("--out") + 1] = str(tmp_path / "run")
    capsys.readouterr()
    assert main([*argv, "--episodes", "1", "--quiet"]) == 0, capsys.readouterr().err
    assert main(["capture", "--object", "stapler", "--out", str(out)]) == 2  # never over an earlier capture


def part_pixel_coverage(world, obj, seg, min_height=0.007):
    """Per part: the share of its visible pixels (rays that hit the part's geoms, above the
    segmenter's height cut plus noise) that the segmentation kept. Mesh objects with annotated
    parts assign each pixel to the part box that holds its true hit point."""
    m = world.sim.model
    names = [m.geom(g).name for g in range(m.ngeom)]
    kept = set(zip(seg.frame_index.tolist(), seg.pixels[:, 0].tolist(), seg.pixels[:, 1].tolist()))
    pose = world.evaluator.object_pose()
    boxes = twin_part_regions(obj, pose, 0.0) if obj.part_boxes else []
    on_object = np.array([n.startswith(obj.name + "/") for n in names] + [False])  # index -1: no hit
    seen: dict[str, list[bool]] = {}
    for k, cam in enumerate(world.cameras):
        geom, dist = cam.cast()
        pts = cam.T[:3, 3] + cam._dirs * dist[:, None]
        idx = np.flatnonzero(on_object[geom] & (pts[:, 2] >= min_height))
        if boxes:  # the first box holding the hit point names the pixel's part
            inside = np.stack([b.contains(pts[idx], margin=0.002) for b in boxes])
            held = inside.any(0)
            idx, parts = idx[held], [boxes[j].name for j in inside[:, held].argmax(0)]
        else:
            parts = [names[g].split("/")[1] for g in geom[idx]]
        v, u = np.divmod(idx, cam.spec.width)
        for part, vi, ui in zip(parts, v.tolist(), u.tolist()):
            seen.setdefault(part, []).append((k, vi, ui) in kept)
    return {part: float(np.mean(flags)) for part, flags in seen.items()}


def coverage_at_random_poses(obj, rng, captures: int, spread: float):
    """Per capture: its pose and each part's kept share of visible pixels (``part_pixel_coverage``)."""
    for seed in range(captures):
        pose = (0.5 + rng.uniform(-spread, spread), rng.uniform(-spread, spread), rng.uniform(-math.pi, math.pi))
        w = TwinWorld(obj, pose, seed=seed)
        for cam in w.cameras:
            cam.connect()
        seg = segment_object([c.capture() for c in w.cameras], WORKSPACE, np.random.default_rng(seed))
        yield seed, pose, part_pixel_coverage(w, obj, seg)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_segmentation_keeps_every_part_of_the_object(name):
    """Each visible part survives segmentation (>= 90 % of its pixels) for captures at many
    poses and noise seeds; the hammer's head was lost in most quick-start captures."""
    obj = get_object(name)
    for seed, pose, cover in coverage_at_random_poses(obj, np.random.default_rng([7, OBJECT_NAMES.index(name)]), 6, 0.04):
        assert set(cover) == set(obj.part_names), f"{name} seed {seed}: parts seen {sorted(cover)}"
        assert min(cover.values()) >= 0.9, f"{name} seed {seed} at {np.round(pose, 3)}: {cover}"
