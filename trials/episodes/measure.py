"""The cameras' measurement of a perturbation: the scene captured again after it, registered to
the remembered one. For the evaluator only: the planner never sees it."""

from __future__ import annotations

import numpy as np

from dagrd.memory import VisualMemory
from dagrd.perception import segment_object
from dagrd.registration import register_se2

from trials.episodes.capture import on_known_table


def measure_perturbation(cameras, memory: VisualMemory, workspace, seed: int, *, about_yaw: float = 0.0) -> dict:
    """The displacement the static cameras see: the scene captured again after the perturbation,
    its object cloud registered to the remembered one in SE(2) about O. For the evaluator only.
    The registration starts from turns within 45 degrees of ``about_yaw``: the drawn turn of a
    wide perturbation, which the operator was told to make. (Started from every turn, it took
    the binoculars, the mouse, the phone and the stapler half a turn off in 10 of 50 wide
    episodes: their clouds fit almost as well turned over.)"""
    frames = [cam.capture() for cam in cameras]
    seg = on_known_table(segment_object(frames, workspace, np.random.default_rng([seed, 11])), memory.table_z)
    before = memory.capture_points + [memory.origin_xy[0], memory.origin_xy[1], memory.table_z]
    starts = tuple(about_yaw + np.radians(np.arange(-45.0, 46.0, 15.0)))
    return register_se2(before, seg.points, memory.origin_xy, yaw_starts=starts)
