"""Objects for the twin, built from named primitive parts (one free body each).

A part is a box or a cylinder in the object frame O (origin at the footprint centroid on the
table, z up); the part names are what grounding will match instructions against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Part:
    name: str
    kind: str  # "box" (half sizes) or "cylinder" (radius, half height)
    size: tuple[float, ...]
    pos: tuple[float, float, float]  # part centre in O
    yaw: float = 0.0

    def __post_init__(self):
        want = {"box": 3, "cylinder": 2}
        if self.kind not in want:
            raise ValueError(f"part {self.name!r}: kind {self.kind!r} is not box or cylinder")
        if len(self.size) != want[self.kind] or min(self.size) <= 0:
            raise ValueError(f"part {self.name!r}: a {self.kind} needs {want[self.kind]} positive sizes")

    def volume(self) -> float:
        if self.kind == "box":
            return 8 * float(np.prod(self.size))
        return float(np.pi * self.size[0] ** 2 * 2 * self.size[1])


@dataclass(frozen=True)
class TwinObject:
    name: str
    parts: tuple[Part, ...]
    mass: float
    friction: float = 0.9

    def xml(self, x: float, y: float, yaw: float, table_z: float) -> tuple[str, str]:
        """The free body and its home-key qpos, placed with O at ``(x, y, yaw)``."""
        vol = sum(p.volume() for p in self.parts)
        geoms = []
        for p in self.parts:
            size = " ".join(f"{v:.5f}" for v in p.size)
            q = f"{np.cos(p.yaw / 2):.9f} 0 0 {np.sin(p.yaw / 2):.9f}"
            geoms.append(f'<geom name="{self.name}/{p.name}" type="{p.kind}" size="{size}" '
                         f'pos="{p.pos[0]:.5f} {p.pos[1]:.5f} {p.pos[2]:.5f}" quat="{q}" '
                         f'mass="{self.mass * p.volume() / vol:.5f}" friction="{self.friction} 0.01 0.001" '
                         f'condim="4" rgba="0.2 0.45 0.8 1"/>')
        z = table_z + 0.0005
        body = (f'<body name="{self.name}" pos="{x:.5f} {y:.5f} {z:.5f}" '
                f'quat="{np.cos(yaw / 2):.9f} 0 0 {np.sin(yaw / 2):.9f}">'
                f'<freejoint name="{self.name}"/>{"".join(geoms)}</body>')
        qpos = f"{x:.5f} {y:.5f} {z:.5f} {np.cos(yaw / 2):.9f} 0 0 {np.sin(yaw / 2):.9f}"
        return body, qpos
