"""Adapter for Graspnet's AnyGrasp SDK (the paper's grasp proposer), used when importable and
licensed. The SDK (module ``gsnet``, its licence files and checkpoint) cannot be installed from
a package registry, so this is exercised here only against a stand-in with the SDK's public
interface (``AnyGrasp(cfgs)``, ``load_net()``, ``get_grasp(points, colors, lims)`` returning a
grasp group with ``nms()``, ``sort_by_score()``, and grasps with ``translation``,
``rotation_matrix``, ``width``, ``score``).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from dagrd.grasp_proposal import GraspProposer, ScoredGrasp
from dagrd.types import FingerGeometry, Grasp
from drivers.errors import InputError

# A virtual camera 1 m above the object looking straight down (x right, y down, z forward).
_R_WORLD_CAM = np.diag([1.0, -1.0, -1.0])


class AnyGraspProposer(GraspProposer):
    def __init__(self, checkpoint: str, *, finger: FingerGeometry | None = None, max_tilt_deg: float = 30.0,
                 clearance: float = 0.012):
        try:
            from gsnet import AnyGrasp
        except ImportError as e:
            raise RuntimeError("grasp proposer 'anygrasp': the AnyGrasp SDK (module gsnet, with lib_cxx and a "
                               "licence from Graspnet) is not importable; use the built-in antipodal proposer") from e
        self.finger = finger or FingerGeometry()
        cfgs = SimpleNamespace(checkpoint_path=checkpoint, max_gripper_width=0.1, gripper_height=0.03,
                               top_down_grasp=True, debug=False)
        self.net = AnyGrasp(cfgs)
        try:
            self.net.load_net()
        except Exception as e:  # the SDK raises its own errors for licence and checkpoint problems
            raise RuntimeError(f"grasp proposer 'anygrasp': the SDK would not load ({e}); check the licence "
                               f"folder and the checkpoint {checkpoint!r}") from e
        self.cos_tilt = math.cos(math.radians(max_tilt_deg))
        self.clearance = clearance

    def propose(self, points: np.ndarray, region: np.ndarray, table_z: float) -> list[ScoredGrasp]:
        centre = points[:, :2].mean(axis=0)
        t_wc = np.array([centre[0], centre[1], table_z + 1.0])
        cam = (points - t_wc) @ _R_WORLD_CAM  # world -> virtual camera (R is its own inverse)
        lo, hi = cam.min(axis=0) - 0.02, cam.max(axis=0) + 0.02
        lims = [lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]]
        colors = np.full_like(cam, 0.5, dtype=np.float32)
        gg, _ = self.net.get_grasp(cam.astype(np.float32), colors, lims)
        if len(gg) == 0:
            raise InputError("grasp proposal (anygrasp): the SDK found no grasp on the object")
        gg = gg.nms().sort_by_score()
        reg = points[region, :2]
        out = []
        for g in gg:
            rot = _R_WORLD_CAM @ np.asarray(g.rotation_matrix)
            if rot[:, 0] @ np.array([0.0, 0.0, -1.0]) < self.cos_tilt:
                continue  # not a top-down grasp
            p = _R_WORLD_CAM @ np.asarray(g.translation) + t_wc
            if np.min(np.hypot(*(reg - p[:2]).T)) > 0.015:
                continue  # outside the grounded region
            yaw = math.atan2(rot[1, 1], rot[0, 1])
            width = min(float(g.width) + 2 * self.clearance, self.finger.max_opening)
            z = max(float(p[2]), table_z + 0.003)
            out.append(ScoredGrasp(Grasp(float(p[0]), float(p[1]), z, yaw, width), float(g.score), float(g.width)))
        if not out:
            raise InputError("grasp proposal (anygrasp): no top-down grasp in the grounded region")
        return out
