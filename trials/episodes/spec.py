"""What a trial is (``TrialSpec``), checked before anything is written: the object, the method,
the perturbation, the grounder, the twin's realism; and what follows from it alone (the object,
its grounder, the planner's limits)."""

from __future__ import annotations

import functools
import math
import re
import zlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from dagrd.config import PlannerConfig
from dagrd.grounding import ImageBoxPart, PartNameGrounder, match_part
from dagrd.policies import POLICIES
from drivers.errors import InputError
from sim_twin.objects import OBJECT_NAMES, get_object, lab_object_hint, object_from_mesh

from trials.episodes.executor import transit_height
from trials.episodes.twin_setup import calibrated, profile
from trials.limits import MotionLimits

NOMINAL = (0.5, 0.0, 0.0)  # the object's nominal pose in the twin (x, y, yaw)
PERTURBATIONS = ("random", "wide", "none", "free")
DRAWN = ("random", "wide")  # perturbations drawn from the seed (the others: none, or the operator's)
# --perturbation wide: beyond the paper's support (+-50 mm per axis, +-45 deg), as a person moves
# an object: up to +-80 mm per axis, kept within reach, and any yaw; the belief's support with it.
WIDE_XY = 0.08
WIDE_YAW = math.pi


@dataclass(frozen=True)
class TrialSpec:
    object: str | None
    method: str
    episodes: int = 10
    seed: int = 0
    perturbation: str = "random"
    contact_model: str = "xy"
    contact_position: str = "pad"
    instruction: str | None = None
    mesh: str | None = None
    mesh_mass: float | None = None  # None: the parts file's mass_kg, else 0.2 kg
    mesh_scale: float = 1.0
    part_boxes: tuple[str, ...] = ()  # "NAME:CAMERA:u0,v0,u1,v1" boxes drawn on the captured images
    grounder: str = "parts"  # parts: annotated parts or --part-box; owlv2: the open-vocabulary detector
    grounder_model: str | None = None  # owlv2: a save_pretrained directory (default: the local cache)
    realism: str = "nominal"  # the twin's realism profile: nominal, lab (built in)
    realism_file: str | None = None  # a lab's own profile (TOML), instead of a built-in one
    realism_factors: tuple[str, ...] = ()  # only these factors of the profile (default: all of it)
    calibration: str | None = None  # a lab's calibration files for the twin's FSR and FT units

    def run_key(self) -> dict:
        """What must match for a resumed run to be the same run."""
        return {k: v for k, v in asdict(self).items() if k != "episodes"}

    def draw_key(self, episode: int) -> tuple[int, int, int]:
        """What seeds an episode's draws (its perturbation, realism, sensor and camera noise,
        the capture's samples): the seed, the object and the episode. Every (object, episode)
        is drawn on its own, and only the methods share it (that is the pairing): seeded by
        (seed, episode) alone, every object of an episode index met the same perturbation, and
        pooled intervals that count them as independent were too narrow."""
        name = self.object or Path(self.mesh or "").stem
        return self.seed, zlib.crc32(name.encode()), episode

    def episode_seed(self, episode: int) -> int:
        """``draw_key`` as one integer, for the streams seeded by an int (the twin's sensors
        and cameras take it and the next few)."""
        return int(np.random.SeedSequence(self.draw_key(episode)).generate_state(1)[0])

    def capture_key(self, episode: int) -> tuple:
        """What an episode's capture depends on (not the method, nor what happens after it)."""
        skip = ("episodes", "method", "perturbation", "contact_model", "contact_position")
        return (*(v for k, v in asdict(self).items() if k not in skip), episode)


def parse_part_box(text: str) -> ImageBoxPart:
    """``NAME:CAMERA:u0,v0,u1,v1`` -> a part drawn on captured image CAMERA (0 or 1)."""
    try:
        name, cam, box = text.rsplit(":", 2)
        u0, v0, u1, v1 = (int(b) for b in box.split(","))
        cam_i = int(cam)
    except ValueError:
        raise InputError(f"--part-box: {text!r} is not NAME:CAMERA:u0,v0,u1,v1") from None
    if not name or u1 < u0 or v1 < v0 or cam_i < 0:
        raise InputError(f"--part-box: {text!r} needs a name, a camera index >= 0 and u0 <= u1, v0 <= v1")
    return ImageBoxPart(name, cam_i, (u0, v0, u1, v1))


def twin_object(spec: TrialSpec):
    """The twin's object: a named one or a mesh."""
    if spec.mesh:
        return object_from_mesh(spec.mesh, mass=spec.mesh_mass, scale=spec.mesh_scale, instruction=spec.instruction)
    return get_object(spec.object)


@dataclass(frozen=True)
class LabelObject:
    """What the robot needs of an object it has no model of: a name for the log and an
    instruction (by default the first drawn part's); its parts are the --part-box boxes."""

    name: str
    instruction: str


def trial_object(spec: TrialSpec):
    """The object of a trial: a twin object or mesh when one is named (the emulated lab needs it
    as its plant), otherwise the label the robot's operator gave."""
    if spec.mesh or spec.object in OBJECT_NAMES:
        return twin_object(spec)
    part = parse_part_box(spec.part_boxes[0]).name if spec.part_boxes else "body"
    return LabelObject(spec.object, spec.instruction or f"grasp the {spec.object} by the {part}")


def with_box_instruction(spec: TrialSpec) -> TrialSpec:
    """Boxes drawn and no ``--instruction``: an object whose own instruction names none of the
    boxes' parts is grasped by the first box's part ("grasp the mug by the handle" from a box
    named handle, where the mug's own says the rim), so that the trial line ``dagrd capture``
    prints runs as printed."""
    if spec.instruction or not spec.part_boxes or spec.grounder != "parts":
        return spec
    try:
        names = [parse_part_box(b).name for b in spec.part_boxes]
        match_part(trial_object(spec).instruction, names)
        return spec
    except InputError:
        return spec  # validate() names what is wrong
    except ValueError:
        return replace(spec, instruction=f"grasp the {spec.object} by the {names[0]}")


def planner_config(spec: TrialSpec, limits: MotionLimits, memory=None) -> PlannerConfig:
    """The planner's limits from the motion limits: the workspace box and, given the visual
    memory, the arm's reach at the height its transits run at (taller objects, less reach)."""
    x0, x1, y0, y1 = limits.workspace[:4]
    margin = 0.03  # the TCP sits up to a finger and a clearance behind the probe's finger
    cand = {"workspace": (x0 + margin, x1 - margin, y0 + margin, y1 - margin)}
    if memory is not None:
        cand["reach"] = limits.reach_radius(transit_height(limits, memory.table_z, memory.height),
                                            memory.finger.flange_to_tip) - margin
    belief = {"contact_model": spec.contact_model}
    if spec.perturbation == "wide":
        belief.update(support_xy=WIDE_XY, support_yaw=WIDE_YAW)
    return PlannerConfig().with_overrides(belief=belief, candidates=cand)


@functools.lru_cache(maxsize=2)
def owlv2_grounder(model: str | None):
    """One detector per process and model: loading the weights takes seconds."""
    from trials.grounders.owlv2 import OwlV2Grounder

    return OwlV2Grounder(model)


def spec_grounder(spec: TrialSpec):
    """The grounder the options name (the detector, or the drawn boxes), or None: the world's own."""
    if spec.grounder == "owlv2":
        return owlv2_grounder(spec.grounder_model)
    if spec.part_boxes:
        return PartNameGrounder([parse_part_box(b) for b in spec.part_boxes])
    return None


def _part_matches(instruction: str, names: list[str]) -> None:
    try:
        match_part(instruction, names)
    except ValueError as e:
        raise InputError(str(e)) from None


def validate(spec: TrialSpec, *, any_label: bool = False) -> None:
    """``any_label``: the real robot, which needs no model of the object (any --object label)."""
    if spec.method not in POLICIES:
        raise InputError(f"--method: unknown method {spec.method!r}; choose one of {', '.join(POLICIES)}")
    if spec.grounder not in ("parts", "owlv2"):
        raise InputError(f"--grounder: {spec.grounder!r} is not parts or owlv2")
    if spec.grounder == "owlv2":
        if spec.part_boxes:
            raise InputError("--grounder owlv2: drawn --part-box boxes would not be used; give one or the other")
        owlv2_grounder(spec.grounder_model)  # the extra and the weights, before anything is written
    if any_label and spec.mesh is None:
        if not spec.object or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9 _.-]*", spec.object):
            raise InputError(f"--object: {spec.object!r} is not a label (letters, digits, space, _ . -)")
        if spec.object not in OBJECT_NAMES:
            if spec.grounder != "owlv2":  # the detector takes any part phrase
                names = [parse_part_box(b).name for b in spec.part_boxes]
                _part_matches(trial_object(spec).instruction, names or ["body"])
            return
    if spec.mesh is None and spec.object not in OBJECT_NAMES:
        raise InputError(f"--object: unknown object {spec.object!r}; choose one of {', '.join(OBJECT_NAMES)} "
                         f"(any label on --backend real), or give --object-mesh"
                         f"{lab_object_hint(spec.object, Path('objects'), mesh=True)}")
    if spec.perturbation not in PERTURBATIONS:
        raise InputError(f"--perturbation: {spec.perturbation!r} is not one of {', '.join(PERTURBATIONS)}")
    if spec.episodes < 1:
        raise InputError("--episodes: must be at least 1")
    obj = twin_object(spec)
    profile(spec.realism, spec.realism_file, tuple(spec.realism_factors))  # a bad profile fails here, by name
    if spec.calibration is not None:
        calibrated(spec.calibration)
    if spec.grounder == "owlv2":
        return
    names = [parse_part_box(b).name for b in spec.part_boxes] if spec.part_boxes else obj.part_names
    _part_matches(spec.instruction or obj.instruction, names)
