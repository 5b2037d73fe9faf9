"""The AnyGrasp adapter against a stand-in with the SDK's public interface (the real SDK needs a
licence and cannot be installed here)."""

import math
import sys
import types

import numpy as np
import pytest


class _Grasp:
    def __init__(self, t, r, width, score):
        self.translation, self.rotation_matrix, self.width, self.score = t, r, width, score


class _Group(list):
    def nms(self):
        return self

    def sort_by_score(self):
        return _Group(sorted(self, key=lambda g: -g.score))


def _fake_sdk(grasps_cam):
    mod = types.ModuleType("gsnet")

    class AnyGrasp:
        def __init__(self, cfgs):
            assert cfgs.top_down_grasp and cfgs.max_gripper_width <= 0.1
            self.loaded = False

        def load_net(self):
            self.loaded = True

        def get_grasp(self, points, colors, lims):
            assert self.loaded and points.dtype == np.float32 and len(lims) == 6
            return _Group(grasps_cam), None

    mod.AnyGrasp = AnyGrasp
    return mod


def test_missing_sdk_is_a_clear_error(monkeypatch):
    from trials.grounders.anygrasp import AnyGraspProposer

    monkeypatch.setitem(sys.modules, "gsnet", None)
    with pytest.raises(RuntimeError, match="AnyGrasp SDK .* is not importable"):
        AnyGraspProposer("ckpt.tar")


def test_top_down_grasps_in_the_region_come_out_in_the_world(monkeypatch):
    from trials.grounders.anygrasp import _R_WORLD_CAM, AnyGraspProposer

    pts = np.array([[0.5, 0.0, 0.02], [0.52, 0.0, 0.02], [0.6, 0.1, 0.02]])
    region = np.array([True, True, False])
    t_wc = np.array([pts[:, 0].mean(), pts[:, 1].mean(), 1.0])
    down = np.column_stack(([0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]))  # approach -z, closing +y (world)
    side = np.column_stack(([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]))  # approach +x: not top-down
    to_cam = lambda p: _R_WORLD_CAM @ (np.asarray(p) - t_wc)
    grasps = [_Grasp(to_cam([0.51, 0.0, 0.015]), _R_WORLD_CAM @ down, 0.03, 0.9),
              _Grasp(to_cam([0.51, 0.0, 0.015]), _R_WORLD_CAM @ side, 0.03, 0.95),
              _Grasp(to_cam([0.6, 0.1, 0.015]), _R_WORLD_CAM @ down, 0.03, 0.8)]
    monkeypatch.setitem(sys.modules, "gsnet", _fake_sdk(grasps))
    out = AnyGraspProposer("ckpt.tar").propose(pts, region, 0.0)
    assert len(out) == 1
    g = out[0].grasp
    assert g.x == pytest.approx(0.51) and g.y == pytest.approx(0.0) and g.z == pytest.approx(0.015)
    assert abs(math.sin(g.yaw)) == pytest.approx(1.0) and g.width == pytest.approx(0.054)  # closing along y
