"""The twin demo: capture, hide a perturbation, one sweep and one grasp, and what was sensed.

It exercises the whole device path the trials will use (cameras, contact-stop sweep through the
executor, grasp with lift and hold check) on one of the paper's objects.
"""

from __future__ import annotations

import math
import time

import numpy as np

from dagrd.perception import frame_points
from dagrd.types import Grasp, HorizontalProbe
from sim_twin.objects import get_object
from sim_twin.viewer import attach_viewer
from sim_twin.world import TwinWorld, sample_perturbation
from trials.episodes.executor import DeviceExecutor

NOMINAL = (0.5, 0.0, 0.0)


def run_twin_demo(object_name: str, *, seed: int = 0, perturbation: str = "random",
                  contact_position: str = "pad", viewer: bool = False, out=print) -> dict:
    obj = get_object(object_name)
    world = TwinWorld(obj, NOMINAL, seed=seed)
    if viewer:
        attach_viewer(world.sim)
    for dev in world.devices():
        dev.connect()
    world.gripper.activate()
    ex = DeviceExecutor(world.arm, world.gripper, world.fsr, world.wrench, contact_position=contact_position)
    t0, s0 = time.perf_counter(), world.sim.t
    out(f"twin demo: {obj.name} (parts: {', '.join(obj.part_names)}), instruction {obj.instruction!r}")
    for cam in world.cameras:
        f = cam.capture()
        pw, _ = frame_points(f)
        out(f"  camera {cam.spec.name}: {f.depth_m.shape[1]}x{f.depth_m.shape[0]} depth, "
            f"{int((pw[:, 2] > world.sim.cfg.table_z + 0.004).sum())} pixels above the table")
    d = sample_perturbation(np.random.default_rng(seed)) if perturbation == "random" else (0.0, 0.0, 0.0)
    world.perturb(*d)
    out(f"  hidden perturbation applied (the evaluator knows it: dx {d[0] * 1000:+.1f} mm, "
        f"dy {d[1] * 1000:+.1f} mm, dyaw {math.degrees(d[2]):+.1f} deg)")
    sweep = HorizontalProbe((NOMINAL[0] - 0.22, NOMINAL[1]), 0.0, 0.44, world.sim.cfg.table_z + 0.012,
                            "demo sweep along +x")
    res = ex.execute_probe(sweep)
    if res.hit:
        c = res.contact.points[0]
        out(f"  sweep along +x through the nominal centre: HIT after {res.travel * 1000:.1f} mm on {res.source}; "
            f"contact reported at ({c[0]:.4f}, {c[1]:.4f}, {c[2]:.4f}) m ({contact_position} model, "
            f"+-{res.contact.radius_xy * 1000:.1f} mm)")
    else:
        out(f"  sweep along +x through the nominal centre: no contact over {res.travel * 1000:.0f} mm")
    g = obj.grasp
    stale = Grasp(NOMINAL[0] + g.x, NOMINAL[1] + g.y, world.sim.cfg.table_z + g.z, g.yaw, g.width)
    gr = ex.execute_grasp(stale)
    if gr.descent.hit:
        out(f"  stale grasp: the fingers landed on something {gr.descent.travel * 1000:.1f} mm into the descent")
    else:
        out(f"  stale grasp: closed to {gr.extra['closed_width_m'] * 1000:.1f} mm, "
            f"{'caught' if gr.caught else 'closed on nothing'}, "
            f"{'held through the 5 cm lift' if gr.lifted else 'not held after the lift'}")
    sim_s, wall_s = world.sim.t - s0, time.perf_counter() - t0
    out(f"  simulated {sim_s:.1f} s in {wall_s:.1f} s wall ({sim_s / wall_s:.1f}x real time)")
    return {"sweep": res, "grasp": gr, "perturbation": d, "sim_s": sim_s, "wall_s": wall_s}
