"""Values passed between the planner, the recovery loop and an executor (SI units, world frame)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import ClassVar, Union

import numpy as np

from .se2 import wrap_angle


@dataclass(frozen=True)
class FingerGeometry:
    """The whole Robotiq 2F-140 hand as boxes, for every swept volume: two fingers from the
    fingertip up to ``finger_length``, then the palm box, then the coupling to the flange.

    The fingertip is the lowest point of a finger; the lateral FSR pad covers
    ``[tip, tip + pad_height]`` on the outer face. Numbers (m) from the kinematics of Robotiq's
    own 2F-140 model (``robotiq_arg2f_140_model_macro.xacro`` in ros-industrial's robotiq
    description, 140 mm stroke, 27 mm wide pads); at full opening the tip is 209.5 mm below the
    gripper's mounting face and the four-bar linkage's knee 78 mm above the tip, 27 mm outboard
    of the pad. Everything above ``finger_length`` (linkage, knuckles, housing) is the palm box:
    ``palm_along`` spans the open linkage (+-95 mm), ``palm_across`` the 75 mm housing. Closing
    fully, the tips travel 23.7 mm further from the flange (``tip_travel_closing``); the swept
    volumes use the open hand, the higher tip and the wider linkage.
    """

    thickness: float = 0.012  # along the closing axis
    pad_width: float = 0.027  # across the closing axis
    pad_height: float = 0.040
    max_opening: float = 0.140
    approach_height: float = 0.10  # pre-grasp fingertip height above the grasp height
    finger_length: float = 0.078  # fingertip to the palm box's lower face
    palm_along: float = 0.19  # along the closing axis
    palm_across: float = 0.075
    palm_height: float = 0.1315  # palm's lower face to the gripper's mounting face
    coupling: float = 0.0375  # mounting face to the flange: the FT300 (37.5 mm thick)
    tip_travel_closing: float = 0.0237

    @property
    def flange_to_tip(self) -> float:
        return self.coupling + self.palm_height + self.finger_length


@dataclass(frozen=True)
class Grasp:
    """Top-down parallel-jaw grasp: centre between the fingertips, closing-axis yaw, opening.

    ``z`` is the fingertip height. In the world frame it is a world height; in the object
    frame (``G_O*``) it is the height above the table top.
    """

    x: float
    y: float
    z: float
    yaw: float
    width: float

    def to_dict(self) -> dict:
        return asdict(self)

    def in_world(self, pose, table_z: float) -> "Grasp":
        """``T G_O*``: this object-frame grasp under object pose ``(x, y, yaw)``."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        return Grasp(
            pose[0] + c * self.x - s * self.y,
            pose[1] + s * self.x + c * self.y,
            self.z + table_z,
            float(wrap_angle(self.yaw + pose[2])),
            self.width,
        )

    def in_object(self, pose, table_z: float) -> "Grasp":
        """Inverse of :meth:`in_world`."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        dx, dy = self.x - pose[0], self.y - pose[1]
        return Grasp(
            c * dx + s * dy,
            -s * dx + c * dy,
            self.z - table_z,
            float(wrap_angle(self.yaw - pose[2])),
            self.width,
        )


@dataclass(frozen=True)
class HorizontalProbe:
    """One finger swept along a straight line at a fixed fingertip height until first contact."""

    start: tuple[float, float]
    heading: float  # sweep direction in the world xy plane (rad)
    length: float
    z: float  # world fingertip height
    label: str = ""
    kind: ClassVar[str] = "horizontal"

    @property
    def direction(self) -> np.ndarray:
        return np.array([math.cos(self.heading), math.sin(self.heading)])

    @property
    def normal(self) -> np.ndarray:
        return np.array([-math.sin(self.heading), math.cos(self.heading)])

    @property
    def end(self) -> np.ndarray:
        return np.asarray(self.start) + self.length * self.direction

    def to_dict(self) -> dict:
        return {"kind": self.kind, "start": list(self.start), "heading": self.heading,
                "length": self.length, "z": self.z, "label": self.label}


@dataclass(frozen=True)
class VerticalProbe:
    """Both open fingers descend along world -z from the pre-grasp height to the grasp height."""

    grasp: Grasp
    z_start: float
    label: str = ""
    kind: ClassVar[str] = "vertical"

    @property
    def length(self) -> float:
        return self.z_start - self.grasp.z

    def to_dict(self) -> dict:
        return {"kind": self.kind, "grasp": self.grasp.to_dict(), "z_start": self.z_start,
                "label": self.label}


Probe = Union[HorizontalProbe, VerticalProbe]
LANDED_GRASP = "landed grasp"  # the label of a committed grasp's descent that landed, observed as a vertical probe


@dataclass(frozen=True)
class ContactObservation:
    """Where a sensor says the contact was: one or more candidate points (world).

    A lateral FSR contact gives one point; a wrist-FT contact during a descent cannot tell
    which fingertip touched and gives one point per fingertip. ``radius_xy`` is the sensor's
    own xy uncertainty (0 for an exact contact point, about the pad size for a pad-centre
    report). A remembered point explains the contact when it is within ``radius_xy + eps_c``
    in xy and, under the ``xyz`` contact model, its height lies in ``[z_low, z_high]``
    (for a lateral contact ``z_high`` is infinite: the object is a solid column under its
    remembered surface). ``alternatives`` are other places the same reading could come from (a
    wrist-FT stop of a descent: the palm landing on a top ``finger_length`` above the tips); a
    pose explains the contact when it explains any one of them.
    """

    points: np.ndarray
    radius_xy: float
    z_low: float
    z_high: float
    alternatives: tuple["ContactObservation", ...] = ()

    def options(self) -> tuple["ContactObservation", ...]:
        return (self, *self.alternatives)

    def to_dict(self) -> dict:
        out = {"points": np.round(self.points, 5).tolist(), "radius_xy": self.radius_xy,
               "z_low": self.z_low, "z_high": None if math.isinf(self.z_high) else self.z_high}
        if self.alternatives:
            out["alternatives"] = [a.to_dict() for a in self.alternatives]
        return out


@dataclass(frozen=True)
class ProbeOutcome:
    """What executing a probe sensed. ``travel`` is how far the probe moved before stopping."""

    hit: bool
    travel: float
    contact: ContactObservation | None = None
    duration_s: float = 0.0
    source: str = ""

    def __post_init__(self):
        if self.hit and self.contact is None:
            raise ValueError("ProbeOutcome.contact: a hit needs a contact observation")

    def to_dict(self) -> dict:
        return {"hit": self.hit, "travel": self.travel, "duration_s": self.duration_s,
                "source": self.source,
                "contact": None if self.contact is None else self.contact.to_dict()}


@dataclass(frozen=True)
class GraspOutcome:
    """A grasp attempt: the descent (a vertical probe), then close, lift 5 cm and judge the hold.

    ``caught`` means the gripper stopped on something while closing; ``lifted`` means it still
    held it after the lift. Neither says whether it was the task grasp: only an evaluator with
    ground truth can.
    """

    descent: ProbeOutcome
    caught: bool
    lifted: bool
    duration_s: float = 0.0
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"descent": self.descent.to_dict(), "caught": self.caught, "lifted": self.lifted,
                "duration_s": self.duration_s, **self.extra}
