import numpy as np
import pytest

from dagrd.geometry import RememberedGeometry, estimate_normals, voxel_downsample
from dagrd.shapes import SHAPES

from conftest import memory_for


def test_voxel_downsample_keeps_one_point_per_voxel():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 0.1, (5000, 3))
    out = voxel_downsample(pts, 0.02)
    assert len(out) <= 125
    keys = np.floor(out / 0.02)
    assert len(np.unique(keys, axis=0)) == len(out)


def test_box_normals_point_up_on_top_and_out_on_walls():
    box = SHAPES["box"]
    pts = box.partial_cloud(noise=0.0)
    n = estimate_normals(pts)
    top = (pts[:, 2] > 0.0395) & (np.abs(pts[:, 0]) < 0.034) & (np.abs(pts[:, 1]) < 0.019)
    assert top.sum() > 50 and np.all(n[top, 2] > 0.95)
    wall = np.abs(pts[:, 1] + 0.025) < 0.0015  # the -y face, seen by both cameras
    wall &= (pts[:, 2] > 0.01) & (pts[:, 2] < 0.03) & (np.abs(pts[:, 0]) < 0.03)
    assert wall.sum() > 10
    assert np.mean(n[wall, 1] < -0.9) > 0.9


def test_box_outline_lies_on_its_perimeter():
    geom = memory_for("box").geometry
    pts, lab = geom.outline(0.01)
    assert len(pts) > 20 and np.all(lab >= 0)
    dist_to_edge = np.minimum(np.abs(np.abs(pts[:, 0]) - 0.04), np.abs(np.abs(pts[:, 1]) - 0.025))
    assert np.all(dist_to_edge < 0.004)
    # Nothing interior and nothing outside the box.
    assert np.all(np.abs(pts[:, 0]) < 0.044) and np.all(np.abs(pts[:, 1]) < 0.029)


def test_outline_above_the_object_is_empty():
    geom = memory_for("hammer-t").geometry
    assert len(geom.outline(0.05)[0]) == 0
    # Between the handle top (30 mm) and the head top (40 mm) only the head remains.
    pts, _ = geom.outline(0.035)
    head_x = SHAPES["hammer-t"].prims[1].cx
    assert len(pts) > 10 and np.all(np.abs(pts[:, 0] - head_x) < 0.02)


def test_heightmap_does_not_grow_the_footprint():
    geom = memory_for("box").geometry
    hm = geom.heightmap
    inside = np.array([[0.0, 0.0], [0.035, 0.02], [-0.035, -0.02]])
    outside = np.array([[0.046, 0.0], [0.0, 0.031], [0.1, 0.1]])
    h_in, lab = hm.lookup(inside)
    h_out, _ = hm.lookup(outside)
    assert np.allclose(h_in, 0.04, atol=0.002) and np.all(lab >= 0)
    assert np.all(np.isneginf(h_out))


def test_patches_cover_the_cloud():
    geom = memory_for("l-shape").geometry
    assert geom.n_patches == 16
    cen, nrm = geom.patch_summary()
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    assert np.bincount(geom.patch).min() > 0


@pytest.mark.parametrize("bad,field", [(np.zeros((5, 3)), "M >= 8"), (np.zeros((10, 2)), "shape"),
                                       (np.full((10, 3), np.nan), "NaN")])
def test_bad_clouds_are_rejected_with_the_reason(bad, field):
    with pytest.raises(ValueError, match="points"):
        RememberedGeometry.from_points(bad)
