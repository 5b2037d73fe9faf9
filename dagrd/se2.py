"""Planar rigid transforms, vectorised over many poses at once.

A pose is ``(x, y, yaw)`` of the object frame O in the world. Arrays of poses have shape
``(N, 3)``; every function here broadcasts over that leading axis so the belief never loops
over particles in Python.
"""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def wrap_half_turn(a):
    """Wrap to [-pi/2, pi/2): a parallel-jaw grasp at yaw + pi is the same grasp."""
    return (np.asarray(a) + np.pi / 2.0) % np.pi - np.pi / 2.0


def compose(a, b) -> tuple[float, float, float]:
    """One pose composed with another, ``a * b`` (b expressed in a's frame); yaw unwrapped."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def inverse(a) -> tuple[float, float, float]:
    """The pose that undoes ``a``: ``compose(inverse(a), a)`` is the identity."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-(c * a[0] + s * a[1]), s * a[0] - c * a[1], -a[2])


def to_object_frame(poses: np.ndarray, pts_world: np.ndarray) -> np.ndarray:
    """World xy points -> each pose's object frame. ``(N,3), (K,2) -> (N,K,2)``."""
    poses = np.atleast_2d(poses)
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    dx = pts_world[None, :, 0] - poses[:, 0:1]
    dy = pts_world[None, :, 1] - poses[:, 1:2]
    return np.stack((c * dx + s * dy, -s * dx + c * dy), axis=-1)


def to_world_frame(poses: np.ndarray, pts_obj: np.ndarray) -> np.ndarray:
    """Object-frame xy points -> world under each pose. ``(N,3), (M,2) -> (N,M,2)``."""
    poses = np.atleast_2d(poses)
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    px, py = pts_obj[None, :, 0], pts_obj[None, :, 1]
    return np.stack((c * px - s * py + poses[:, 0:1], s * px + c * py + poses[:, 1:2]), axis=-1)


def weighted_pose_stats(poses: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean pose (circular mean for yaw) and per-axis std (circular std for yaw)."""
    w = w / w.sum()
    mx, my = w @ poses[:, 0], w @ poses[:, 1]
    cz, sz = w @ np.cos(poses[:, 2]), w @ np.sin(poses[:, 2])
    r = float(np.clip(np.hypot(cz, sz), 1e-12, 1.0))
    sx = float(np.sqrt(max(w @ (poses[:, 0] - mx) ** 2, 0.0)))
    sy = float(np.sqrt(max(w @ (poses[:, 1] - my) ** 2, 0.0)))
    return (
        np.array([mx, my, np.arctan2(sz, cz)]),
        np.array([sx, sy, np.sqrt(-2.0 * np.log(r))]),
    )
