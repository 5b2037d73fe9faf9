"""The capture step of a trial: both cameras -> segmented cloud -> grounded part -> proposed
task grasp -> visual memory. The same code serves the twin and (with an annotation) the lab."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from dagrd.grasp_proposal import AntipodalProposer, GraspProposer, ScoredGrasp
from dagrd.grounding import BoxPart, GroundedRegion, Grounder, PartNameGrounder
from dagrd.memory import VisualMemory, memory_from_capture
from dagrd.perception import Plane, Segmentation, segment_object
from dagrd.types import FingerGeometry


@dataclass
class Capture:
    memory: VisualMemory
    segmentation: Segmentation
    region: GroundedRegion
    proposals: list[ScoredGrasp]
    cameras: list[dict]
    seconds: float

    def summary(self) -> dict:
        return {"points": int(len(self.segmentation.points)), "region": self.region.to_dict(),
                "stale_grasp": self.proposals[0].to_dict(), "cameras": self.cameras,
                "seconds": round(self.seconds, 3)}


def twin_part_regions(obj, pose, table_z: float) -> list[BoxPart]:
    """A twin object's parts as world boxes at the pose where it was placed for the capture."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    out = []
    if obj.part_boxes:  # an annotated mesh
        for name, centre, half, part_yaw in obj.part_boxes:
            w = (x + c * centre[0] - s * centre[1], y + s * centre[0] + c * centre[1], table_z + centre[2])
            out.append(BoxPart(name, w, tuple(half), yaw + part_yaw))
        return out
    for p in obj.parts:
        if p.kind == "box":
            half, centre, part_yaw = p.size, np.asarray(p.pos), p.yaw
        elif p.kind == "cylinder":
            r, h = p.size
            half = {"z": (r, r, h), "x": (h, r, r), "y": (r, h, r)}[p.axis]
            centre, part_yaw = np.asarray(p.pos), p.yaw
        else:
            v = np.concatenate([np.asarray(vv) for vv, _ in p.pieces])
            lo, hi = v.min(axis=0), v.max(axis=0)
            half, centre, part_yaw = tuple((hi - lo) / 2), (hi + lo) / 2, 0.0
        w = (x + c * centre[0] - s * centre[1], y + s * centre[0] + c * centre[1], table_z + centre[2])
        out.append(BoxPart(p.name, w, tuple(map(float, half)), yaw + part_yaw))
    return out


def on_known_table(seg: Segmentation, table_z: float) -> Segmentation:
    """The segmented cloud levelled onto the table height the robot knows (``limits.table_z_m``,
    found by touch): each point put at that height plus its own height above the cameras' table
    plane. The cameras' plane is off by their registration error (up to 8 mm under the lab
    realism profile), and a grasp 3 mm above the table (the phone's) then went into the table.
    Shifting the cloud by the plane's height at the world origin, as before, left a plane tilted
    0.4-0.6 deg 3-5 mm off under the object, 0.5 m away: seed 0's lab phone (9 mm) was
    remembered 3.4 mm tall in episode 19, and sweeps at 5 mm met only a fragment of it. The
    level cloud keeps each point's place along the table (a 0.6 deg tilt moves a 10 mm high
    point 0.1 mm)."""
    pts = seg.points.copy()
    pts[:, 2] = table_z + seg.table.height(seg.points)
    return replace(seg, points=pts, table=Plane(np.array([0.0, 0.0, 1.0]), float(table_z)))


def capture(cameras, instruction: str, grounder: Grounder, *, workspace, finger: FingerGeometry | None = None,
            proposer: GraspProposer | None = None, seed: int = 0, table_z: float | None = None) -> Capture:
    """``table_z``: the table height the robot knows; the capture's heights are put on it."""
    t0 = time.perf_counter()
    frames = [cam.capture() for cam in cameras]
    if isinstance(grounder, PartNameGrounder):
        grounder.check_image_boxes([f.depth_m.shape[::-1] for f in frames])
    seg = segment_object(frames, workspace, np.random.default_rng(seed))
    if table_z is not None:
        seg = on_known_table(seg, table_z)
    region = grounder.ground(instruction, seg, frames)
    table_z = seg.table.offset / seg.table.normal[2]
    proposals = (proposer or AntipodalProposer(finger)).propose(seg.points, region.mask, table_z)
    memory = memory_from_capture(seg.points, table_z, proposals[0].grasp, finger)
    cams = [{"K": np.round(f.K, 4).tolist(), "T_world_camera": np.round(f.T_world_camera, 5).tolist(),
             "size": list(f.depth_m.shape[::-1])} for f in frames]
    return Capture(memory, seg, region, proposals, cams, time.perf_counter() - t0)


def twin_grounder(obj, pose, table_z: float) -> PartNameGrounder:
    return PartNameGrounder(twin_part_regions(obj, pose, table_z))


def capture_memory(spec, episode: int, cameras, grounder, instruction: str, workspace, table_z: float,
                   captures: dict | None = None) -> tuple[VisualMemory, dict, dict]:
    """The episode's capture -> (visual memory, its summary for the record, what is saved beside
    the memory). ``captures``: earlier captures by ``TrialSpec.capture_key``; the methods of a
    benchmark episode see the same scene, so they share one (the memory holds only read-only caches)."""
    key = spec.capture_key(episode)
    shared = captures is not None and key in captures
    if shared:
        memory, summary, meta = captures[key]
    else:
        cap = capture(cameras, instruction, grounder, workspace=workspace, seed=spec.episode_seed(episode),
                      table_z=table_z)
        memory, summary = cap.memory, {**cap.summary(), "part_boxes": list(spec.part_boxes)}
        if getattr(grounder, "last_boxes", None):  # a detector's boxes per camera, with their scores
            summary["grounder_boxes"] = list(grounder.last_boxes)
        meta = {"cameras": cap.cameras, "instruction": instruction, "part": cap.region.part}
        if captures is not None:
            captures[key] = (memory, summary, meta)
    return memory, {**summary, "shared": shared}, meta  # shared: this method reused an earlier one's
