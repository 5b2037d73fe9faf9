"""The twin's 2F-140: position control of both fingers with a force limit, and the hardware's
object detection (the fingers stalled short of the commanded opening)."""

from __future__ import annotations

import numpy as np

from drivers.interfaces import DeviceError, Gripper, GripperReading, GripperState, Tapped

from .sim import SimulatedDevice, TwinSim

CONTROL_DT = 0.008
STALL_SPEED = 0.002  # m/s: slower than this counts as stopped
DETECT_GAP = 0.002  # stopped this far short of the target means an object is held


class TwinGripper(Tapped, SimulatedDevice, Gripper):
    name = "twin gripper"

    def __init__(self, sim: TwinSim, *, max_speed: float = 0.15, max_force: float = 125.0,
                 timeout_s: float = 4.0, vendor_ranges: tuple | None = None, force_gain: float = 1.0):
        """``vendor_ranges``: ((speed lo, hi) m/s, (force lo, hi) N) the hardware saturates a
        command into, as its 0..255 speed and force registers do (lab realism); without them a
        command outside (0, max] is refused. ``force_gain``: the grip force applied per newton
        commanded (a unit's own, lab realism)."""
        self.sim = sim
        self.max_opening = sim.cfg.max_opening
        self.vendor_ranges, self.force_gain = vendor_ranges, force_gain
        if vendor_ranges is not None:
            max_speed, max_force = vendor_ranges[0][1], vendor_ranges[1][1]
        self.max_speed, self.max_force, self.timeout_s = max_speed, max_force, timeout_s
        m = sim.model
        self._act = [m.actuator(f"finger_{s}").id for s in "ab"]
        self._qadr = [m.joint(f"finger_{s}").qposadr[0] for s in "ab"]
        self._vadr = [m.joint(f"finger_{s}").dofadr[0] for s in "ab"]
        self._active = False
        self._target = 0.0  # per-finger closing travel
        self._speed = max_speed
        sim.every(CONTROL_DT, self._tick, idle_in_coast=True)

    def activate(self) -> None:
        self._require_connected()
        self._active = True
        self.move(self.max_opening)

    def command(self, width_m: float, speed: float, force: float) -> None:
        """Set the target opening, speed and force limit and return at once (the emulated
        gripper's Modbus server drives the twin through this); ``move`` waits as well."""
        if not 0.0 <= width_m <= self.max_opening:
            raise DeviceError(f"{self.name}: width {width_m} m outside [0, {self.max_opening}]")
        if not (speed > 0 and force > 0):
            raise DeviceError(f"{self.name}: speed {speed} m/s and force {force} N must be positive")
        if self.vendor_ranges is not None:
            (s0, s1), (f0, f1) = self.vendor_ranges
            speed, force = min(max(speed, s0), s1), min(max(force, f0), f1)
        elif not (speed <= self.max_speed and force <= self.max_force):
            raise DeviceError(f"{self.name}: speed {speed} m/s or force {force} N outside "
                              f"(0, {self.max_speed}] / (0, {self.max_force}]")
        self._active = True
        self._target = (self.max_opening - width_m) / 2
        self._speed = speed
        force *= self.force_gain
        self.sim.model.actuator_forcerange[self._act] = [-force, force]

    def settled(self) -> bool:
        """The fingers have stopped: at the commanded opening, or stalled on something."""
        ramped = all(abs(self.sim.data.ctrl[a] - self._target) < 1e-9 for a in self._act)
        slow = bool(np.all(np.abs(self.sim.data.qvel[self._vadr]) < STALL_SPEED))
        return slow and (ramped or self._stalled())

    def _travel(self) -> np.ndarray:
        return self.sim.data.qpos[self._qadr]

    def _tick(self) -> None:
        ctrl = self.sim.data.ctrl
        step = self._speed / 2 * CONTROL_DT
        for a in self._act:
            ctrl[a] = ctrl[a] + min(max(self._target - ctrl[a], -step), step)

    def move(self, width_m: float, speed: float = 0.1, force: float = 50.0) -> GripperState:
        self._require_connected()
        if not self._active:
            raise DeviceError(f"{self.name}: not activated (call activate() first)")
        self.command(width_m, speed, force)
        t_end = self.sim.t + self.timeout_s
        still = 0
        while self.sim.t < t_end:
            self.sim.advance(CONTROL_DT)
            if self._taps:  # the fingers' opening at every control tick of the move
                self.state()
            slow = np.all(np.abs(self.sim.data.qvel[self._vadr]) < STALL_SPEED)
            still = still + 1 if slow else 0
            if still >= 5 and self.settled():
                break
        return self.state()

    def _stalled(self) -> bool:
        return bool(np.any(self.sim.data.ctrl[self._act] - self._travel() > DETECT_GAP))

    def state(self) -> GripperState:
        self._require_connected()
        width = self.max_opening - float(self._travel().sum())
        short = float(np.max(self._target - self._travel()))
        slow = bool(np.all(np.abs(self.sim.data.qvel[self._vadr]) < STALL_SPEED))
        state = GripperState(width, bool(slow and short > DETECT_GAP), None)
        if self._taps:
            self._tap(GripperReading(self.sim.t, state.width_m, state.object_detected))
        return state
