"""The cameras' measurement of a perturbation: the scene captured again after it, registered to
the remembered one. For the evaluator only: the planner never sees it."""

from __future__ import annotations

import numpy as np

from dagrd.memory import VisualMemory
from dagrd.perception import segment_object
from dagrd.registration import register_se2

from trials.episodes.capture import on_known_table


def measure_perturbation(cameras, memory: VisualMemory, workspace, seed: int) -> dict:
    """The displacement the static cameras see: the scene captured again after the perturbation,
    its object cloud registered to the remembered one in SE(2) about O. For the evaluator only."""
    frames = [cam.capture() for cam in cameras]
    seg = on_known_table(segment_object(frames, workspace, np.random.default_rng([seed, 11])), memory.table_z)
    before = memory.capture_points + [memory.origin_xy[0], memory.origin_xy[1], memory.table_z]
    return register_se2(before, seg.points, memory.origin_xy)
