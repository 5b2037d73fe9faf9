"""Calibration fixtures in the twin: static boxes on the table (a block to press the pads and
the wrist against) and a printed ChArUco board, which a camera sees as its texture."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from drivers.interfaces import RGBDFrame

from .camera import TwinCamera


@dataclass(frozen=True)
class Fixture:
    """A static box (no joint) resting on the table at ``(x, y, yaw)``; ``half`` its half sizes."""

    name: str
    half: tuple[float, float, float]
    rgba: tuple[float, float, float, float] = (0.55, 0.55, 0.5, 1.0)

    def xml(self, x: float, y: float, yaw: float, table_z: float) -> tuple[str, str, str]:
        hx, hy, hz = self.half
        body = (f'<body name="{self.name}" pos="{x} {y} {table_z + hz}" euler="0 0 {yaw}">'
                f'<geom name="{self.name}" type="box" size="{hx} {hy} {hz}" rgba="{" ".join(map(str, self.rgba))}" '
                f'friction="1 0.005 0.0001"/></body>')
        return "", body, ""


def place_fixture(sim, name: str, x: float, y: float, yaw: float) -> None:
    """Move a static fixture (its model pose) and recompute the kinematics."""
    m = sim.model
    b = m.body(name).id
    m.body_pos[b, :2] = (x, y)
    m.body_quat[b] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    mujoco.mj_forward(m, sim.data)


def board_top_pose(sim, name: str) -> np.ndarray:
    """``T_world_board`` of a board fixture printed on its top face, in OpenCV's ChArUco frame:
    origin at the board's first outer corner, x along the columns, y along the rows, z into the board."""
    m, d = sim.model, sim.data
    b = m.body(name).id
    g = m.geom(name).id
    hx, hy, hz = m.geom_size[g]
    r = d.xmat[b].reshape(3, 3)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2] = r[:, 0], -r[:, 1], -r[:, 2]
    t[:3, 3] = d.xpos[b] + r @ np.array([-hx, hy, hz])
    return t


class TexturedCamera(TwinCamera):
    """A twin camera that draws a grey image on the top face of some geoms (a printed board),
    sampled bilinearly from an image pre-blurred to about the pixel footprint."""

    def __init__(self, sim, spec, textures: dict[str, tuple[np.ndarray, float]], seed: int = 0):
        """``textures``: geom name -> (grey image 0..255, pixels per metre) printed on its top face."""
        super().__init__(sim, spec, seed)
        self.textures = {sim.model.geom(k).id: (np.asarray(img, float) / 255.0, ppm, k) for k, (img, ppm) in textures.items()}

    def capture(self) -> RGBDFrame:
        self._require_connected()
        s = self.spec
        geom, dist = self.cast()
        hit = (geom >= 0) & (dist > 0)
        color = self.shade(geom, dist)
        eye = self.T[:3, 3]
        for gid, (img, ppm, name) in self.textures.items():
            on = np.flatnonzero(geom == gid)
            if not len(on):
                continue
            p = eye + dist[on, None] * self._dirs[on]
            tb = board_top_pose(self.sim, name)
            local = (p - tb[:3, 3]) @ tb[:3, :3]
            top = np.abs(local[:, 2]) < 1e-4  # the printed face only, not the edges
            on, local = on[top], local[top]
            color[on] = _bilinear(img, local[:, 0] * ppm, local[:, 1] * ppm)[:, None]
        depth = np.where(hit, dist * self._z_per_len + self.rng.normal(0, s.depth_noise_m, len(dist)), 0.0)
        return RGBDFrame((np.clip(color, 0, 1).reshape(s.height, s.width, 3) * 255).astype(np.uint8),
                         depth.reshape(s.height, s.width).astype(np.float32), self.K.copy(), self.T.copy(), self.sim.t)


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    h, w = img.shape
    u = np.clip(u - 0.5, 0, w - 1.001)
    v = np.clip(v - 0.5, 0, h - 1.001)
    u0, v0 = u.astype(int), v.astype(int)
    fu, fv = u - u0, v - v0
    return ((1 - fu) * (1 - fv) * img[v0, u0] + fu * (1 - fv) * img[v0, u0 + 1]
            + (1 - fu) * fv * img[v0 + 1, u0] + fu * fv * img[v0 + 1, u0 + 1])
