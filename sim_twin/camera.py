"""The twin's static RGB-D cameras, ray cast with ``mujoco.mj_multiRay`` (no OpenGL needed).

Pixels follow the pinhole model with intrinsics K; the camera frame is x right, y down,
z forward, as a RealSense reports it. Depth is metric z-depth with configurable Gaussian noise
and 0 where a ray hits nothing; under lab realism (``CameraRealism``) the frame reports a pose
off by a registration error, and depth has RealSense-like noise, holes and edge artefacts, and
the object's scan its own surface error. The robot is not drawn (its geoms are in another geom group):
the cameras are only used before the perturbation, with the arm out of the way.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from drivers.interfaces import Camera, RGBDFrame

from .sim import SimulatedDevice, TwinSim


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_world_camera`` for a camera at ``eye`` looking at ``target`` (x right, y down, z forward)."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, :3] = np.column_stack((x, y, z))
    t[:3, 3] = eye
    return t


@dataclass(frozen=True)
class CameraSpec:
    name: str
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    width: int = 320
    height: int = 240
    fov_y_deg: float = 42.0
    depth_noise_m: float = 0.001
    max_range_m: float = 2.0

    def intrinsics(self) -> np.ndarray:
        f = 0.5 * self.height / np.tan(np.radians(self.fov_y_deg) / 2)
        return np.array([[f, 0, (self.width - 1) / 2], [0, f, (self.height - 1) / 2], [0, 0, 1.0]])


# Two static cameras in front of the table, left and right, as in the paper's setup.
DEFAULT_CAMERAS = (
    CameraSpec("front_left", (0.95, 0.35, 0.45), (0.5, 0.0, 0.0)),
    CameraSpec("front_right", (0.95, -0.35, 0.45), (0.5, 0.0, 0.0)),
)
SCENE_GROUP = 0  # table and objects; the robot's geoms live in group 1


@dataclass(frozen=True)
class CameraRealism:
    """What a real camera adds to the ray cast (lab realism): ``camera`` a ``realism.CameraDraw``
    (registration error, depth noise growing with distance squared, holes, edge artefacts),
    ``shape`` a ``realism.ShapeDraw`` (the scan's surface error on the object and its edges
    receding), ``object_geoms`` which geoms are the object's."""

    camera: object | None = None
    shape: object | None = None
    object_geoms: np.ndarray | None = None


def _rotvec_matrix(r) -> np.ndarray:
    r = np.asarray(r, float)
    a = float(np.linalg.norm(r))
    if a < 1e-12:
        return np.eye(3)
    k = r / a
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * kx + (1 - math.cos(a)) * kx @ kx


@functools.lru_cache(maxsize=16)
def _rays(spec: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel: z-depth per unit ray length, and the ray's world direction. The same for every
    camera of a spec, so a bench builds them once a process, not once an episode."""
    K, T = spec.intrinsics(), look_at(spec.eye, spec.target)
    u, v = np.meshgrid(np.arange(spec.width), np.arange(spec.height))
    rays_cam = np.stack(((u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)), -1).reshape(-1, 3)
    z_per_len = 1.0 / np.linalg.norm(rays_cam, axis=1)
    dirs = (rays_cam * z_per_len[:, None]) @ T[:3, :3].T
    z_per_len.flags.writeable = dirs.flags.writeable = False
    return z_per_len, dirs


class TwinCamera(SimulatedDevice, Camera):
    def __init__(self, sim: TwinSim, spec: CameraSpec, seed: int = 0, realism: CameraRealism | None = None):
        self.sim, self.spec = sim, spec
        self.name = f"twin camera {spec.name}"
        self.rng = np.random.default_rng(seed)
        self.K = spec.intrinsics()
        self.T = look_at(spec.eye, spec.target)
        self.realism = realism or CameraRealism()
        self.T_reported = self.T.copy()  # what the frame says: the calibrated pose, off by the registration error
        cam = self.realism.camera
        if cam is not None:
            reg = cam.registration
            self.T_reported[:3, :3] = self.T[:3, :3] @ _rotvec_matrix(reg[3:])
            self.T_reported[:3, 3] = self.T[:3, 3] + np.asarray(reg[:3])
            self.rng = np.random.default_rng(cam.seed)
        self._z_per_len, self._dirs = _rays(spec)
        self._group = np.zeros(6, np.uint8)
        self._group[SCENE_GROUP] = 1

    @property
    def rays(self) -> np.ndarray:
        """Each pixel's ray direction in the world (row-major, unit length), as ``cast`` casts it."""
        return self._dirs

    def cast(self) -> tuple[np.ndarray, np.ndarray]:
        """Per pixel: the geom its ray hits (-1 for none) and the distance along the ray."""
        m, d, s = self.sim.model, self.sim.data, self.spec
        n = len(self._dirs)
        geom = np.full(n, -1, np.int32)
        dist = np.full(n, -1.0)
        mujoco.mj_multiRay(m, d, self.T[:3, 3].copy(), self._dirs.ravel().copy(), self._group, 1, -1,
                           geom, dist, None, n, s.max_range_m)
        return geom, dist

    def shade(self, geom: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """Flat geom colours darkened with distance, (n, 3) in 0..1."""
        hit = (geom >= 0) & (dist > 0)
        rgba = self.sim.model.geom_rgba[np.maximum(geom, 0), :3]
        shade = np.clip(1.1 - 0.25 * np.where(hit, dist, 0.0), 0.3, 1.0)[:, None]
        return np.where(hit[:, None], rgba * shade, 0.0)

    def capture(self) -> RGBDFrame:
        self._require_connected()
        s = self.spec
        n = len(self._dirs)
        geom, dist = self.cast()
        hit = (geom >= 0) & (dist > 0)
        depth = np.where(hit, dist * self._z_per_len, 0.0)
        if self.realism.camera is None and self.realism.shape is None:
            depth = np.where(hit, depth + self.rng.normal(0, s.depth_noise_m, n), 0.0)
        else:
            depth = self._real_depth(geom, dist, depth, hit)
        color = self.shade(geom, dist)
        return RGBDFrame((color.reshape(s.height, s.width, 3) * 255).astype(np.uint8),
                         depth.reshape(s.height, s.width).astype(np.float32), self.K.copy(), self.T_reported.copy(),
                         self.sim.t)

    def _real_depth(self, geom: np.ndarray, dist: np.ndarray, depth: np.ndarray, hit: np.ndarray) -> np.ndarray:
        """The ray-cast depth as a RealSense and a scan would give it (lab realism)."""
        s, r, rng = self.spec, self.realism, self.rng
        h, w = s.height, s.width
        obj = hit & np.isin(geom, r.object_geoms) if r.object_geoms is not None else np.zeros_like(hit)
        if r.shape is not None and obj.any():
            pts = self.T[:3, 3] + self._dirs[obj] * dist[obj, None]
            waves = np.asarray(r.shape.waves)
            field = np.sin(pts @ waves[:, :3].T + waves[:, 3]).sum(1) / math.sqrt(len(waves) / 2)
            depth[obj] += r.shape.amplitude_m * field
            img = obj.reshape(h, w)
            inner = img.copy()  # object pixels whose four neighbours are all the object's
            inner[1:] &= img[:-1]
            inner[:-1] &= img[1:]
            inner[:, 1:] &= img[:, :-1]
            inner[:, :-1] &= img[:, 1:]
            rim = (img & ~inner).ravel()
            depth[rim] += r.shape.edge_rounding_m
        cam = r.camera
        if cam is None:
            return np.where(hit, depth + rng.normal(0, s.depth_noise_m, len(depth)), 0.0)
        clean = np.where(hit, depth, 0.0).reshape(h, w)
        # The neighbour with the largest step, per pixel (a missing neighbour counts as far).
        pad = np.pad(clean, 1, constant_values=0.0)
        nbrs = np.stack((pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]))
        step = np.abs(np.where(nbrs > 0, nbrs, np.inf) - clean)
        k = step.argmax(0)
        big = np.take_along_axis(step, k[None], 0)[0]
        edge = (clean > 0) & (big > cam.edge_step_m)
        far = np.take_along_axis(nbrs, k[None], 0)[0]
        u = rng.random((h, w))
        holes = edge & (u < cam.edge_hole_probability)
        flying = edge & ~holes & (u < cam.edge_hole_probability + cam.flying_pixel_probability) & (far > 0)
        out = clean.copy()
        out[flying] += rng.random(int(flying.sum())) * (far[flying] - clean[flying])
        out = out.ravel()
        sigma = cam.depth_noise_at_0_8_m * (out / 0.8) ** 2
        out = out + rng.normal(0, 1, len(out)) * sigma
        out[(holes.ravel()) | (rng.random(len(out)) < cam.hole_fraction) | ~hit] = 0.0
        return out
