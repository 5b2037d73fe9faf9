"""The motion limits every real motion is checked against: the one source of their defaults
(the arm's caps and workspace come from ``drivers.ur5.UR5Limits``; lab.toml's [limits] from here)."""

from __future__ import annotations

from dataclasses import dataclass

from drivers.ur5 import UR5_REACH_M, UR5Limits, reach_radius

_ARM = UR5Limits()


@dataclass(frozen=True)
class MotionLimits:
    """TCP box ``(xmin, xmax, ymin, ymax, zmin, zmax)`` (m, world: z above the table) and the
    speeds, accelerations and forces of the executor's motions."""

    workspace: tuple[float, float, float, float, float, float] = _ARM.workspace
    max_speed: float = _ARM.max_speed  # m/s, any motion
    max_accel: float = _ARM.max_accel  # m/s^2
    transit_speed: float = 0.25  # m/s, moves in free space above clear_height
    probe_speed: float = 0.05  # m/s, sweeps that stop on the first FSR contact
    descend_speed: float = 0.03  # m/s, vertical probes and grasp descents
    accel: float = 0.5
    stop_decel: float = 2.0
    clear_height: float = 0.12  # above the table, for every transit
    lift_height: float = 0.05
    hold_s: float = 0.5
    grasp_force: float = 60.0  # N
    grasp_speed: float = 0.05  # m/s
    reach: float = UR5_REACH_M  # the farthest wrist 1 may be from the shoulder (m)

    def reach_radius(self, z: float, flange_to_tip: float) -> float:
        """How far from the base axis a straight-down tool tip may go at height ``z``."""
        return reach_radius(z, flange_to_tip, self.reach)

    def arm_limits(self, table_z: float = 0.0) -> UR5Limits:
        """What the arm's driver checks every command against (base frame: z not above the table)."""
        x0, x1, y0, y1, z0, z1 = self.workspace
        return UR5Limits((x0, x1, y0, y1, z0 + table_z, z1 + table_z), self.max_speed, self.max_accel)
