"""The twin as the plant behind byte-level emulations of the lab's devices.

The twin runs on its own thread at ``speedup`` x real time. The FSR pads' counts become the
emulated Arduino's lines on a pty, the wrist wrench the emulated FT300's frames on another, the
gripper is pymodbus's RTU server driving the twin's fingers, and the arm is the UR controller
emulator on the wire (RTDE, dashboard and script port on a loopback address of its own) moving
the twin's arm. The real drivers (``ArduinoFSR``, ``FT300``, ``RobotiqGripper`` and the UR5
through the installed ur_rtde, which must run in another process: ``IsolatedUR5``) talk to these
exactly as they talk to the lab, so a trial run here exercises the real code path from bytes to
the episode log. The cameras are the twin's own (a RealSense cannot be emulated at the USB
level).
"""

from __future__ import annotations

import collections
import math
import threading
import time

from drivers.emulated.robotiq import ModbusGripperServer
from drivers.emulated.ur_controller import URController
from drivers.emulated.ur_servers import EmulatedController, unused_loopback
from drivers.emulated.sensors import ArduinoEmulator, FT300Emulator
from drivers.interfaces import Camera, RGBDFrame, SafetyState
from drivers.robotiq import FORCE_RANGE, SPEED_RANGE, Command, GripperCalibration, Status, encode_command

from .world import TwinWorld

EMULATED_GRIPPER_UNIT = GripperCalibration(3, 228)  # counts of the emulated 2F-140 at open and closed
_UNREAD = object()
ANSWER_WITHIN_S = 0.02  # the emulated gripper's reply time at most (the driver gives up after 0.3 s)


class TwinArmPlant:
    """The controller emulator's plant: the twin's arm, under the lab's lock. The twin steps on
    its own thread, so ``advance`` has nothing to do; a protective stop of the twin's (its force
    limit) is the plant's ``fault``."""

    stalled = False  # the twin's arm has no jammed joints

    def __init__(self, lab: "EmulatedLab"):
        self.lab, self.arm = lab, lab.world.arm

    def move_linear(self, pose, speed: float, accel: float) -> None:
        with self.lab.lock:
            self.arm.move_linear(pose, speed, accel, wait=False)
            self.lab.forget("arm")  # what was read before this command must not answer after it

    def stop(self, decel: float) -> None:
        with self.lab.lock:
            self.arm.stop(decel)
            self.lab.forget("arm")

    def halt(self) -> None:
        self.stop(10.0)

    def advance(self, dt: float) -> None:
        """Nothing: the twin's thread moves the arm."""

    def moving(self) -> bool:
        return self.lab.read("arm moving", self.arm.is_moving)

    def speed(self) -> float:
        return 0.0  # not read back from the twin (only logged with a stop)

    def pose(self) -> list[float]:
        return self.lab.read("arm pose", self.arm.tcp_pose)

    def q(self) -> list[float]:
        return self.lab.read("arm q", self.arm.joint_positions)

    @property
    def fault(self) -> str | None:
        return self.lab.read("arm fault", lambda: "force limit" if self.arm.safety_state() is SafetyState.PROTECTIVE_STOP
                             else None)

    def clear_fault(self) -> None:
        with self.lab.lock:
            self.arm.clear_protective_stop()
            self.lab.forget("arm")


class TwinGripperPlant:
    """The emulated gripper's plant: the twin's fingers, reported in this unit's counts. A
    command is queued and reaches the fingers as soon as the twin is free (at once, unless an
    operator's placement or a capture holds it), so a Modbus request is answered on time."""

    def __init__(self, lab: "EmulatedLab", unit: GripperCalibration = EMULATED_GRIPPER_UNIT):
        self.lab, self.g, self.unit = lab, lab.world.gripper, unit
        self.fault = 0  # a gFLT code to report (fault-injection tests)
        self._cmd = Command(False, False, 0, 0, 0)
        self._t_cmd = 0.0
        self._queue: collections.deque[Command] = collections.deque()

    def command(self, c: Command) -> None:
        self._queue.append(c)
        if self.lab.lock.acquire(timeout=ANSWER_WITHIN_S):
            try:
                self.apply_queued()
            finally:
                self.lab.lock.release()

    def apply_queued(self) -> None:
        """Hand the queued commands to the twin's fingers, in order (the caller holds the lab's lock)."""
        while self._queue:
            self._apply(self._queue.popleft())

    def _apply(self, c: Command) -> None:
        g = self.g
        if c.act and c.go:
            width = min(max(self.unit.width(c.position), 0.0), g.max_opening)
            lo, hi = SPEED_RANGE
            speed = min(lo + c.speed / 255 * (hi - lo), g.max_speed)
            flo, fhi = FORCE_RANGE
            g.command(width, speed, min(flo + c.force / 255 * (fhi - flo), g.max_force))
        elif c.act and not self._cmd.act:  # activation: the fingers open fully
            g.command(g.max_opening, g.max_speed, 20.0)
        self._cmd, self._t_cmd = c, self.lab.world.sim.t

    def command_registers(self) -> list[int]:
        return encode_command(self._queue[-1] if self._queue else self._cmd)

    def status(self) -> Status:
        return self.lab.read("gripper status", self._status, ANSWER_WITHIN_S)

    def _status(self) -> Status:
        self.apply_queued()
        c, g = self._cmd, self.g
        started = self.lab.world.sim.t - self._t_cmd > 0.04
        settled = started and g.settled()
        s = g.state()
        obj = 0 if not (c.go and settled) else (2 if s.object_detected else 3)
        activation = 3 if c.act and (c.go or settled) else (1 if c.act else 0)
        pos = self.unit.counts(min(max(s.width_m, 0.0), self.unit.max_width_m))
        return Status(activation == 3, c.go, activation, obj, self.fault, c.position, pos, 0)


class PausedCamera(Camera):
    """A twin camera whose capture pauses the plant (the ray casts read the model's state)."""

    def __init__(self, lab: "EmulatedLab", camera):
        self.lab, self.camera = lab, camera
        self.name = f"twin camera {camera.spec.name}"

    def connect(self) -> None:
        self.camera.connect()

    def close(self) -> None:
        self.camera.close()

    @property
    def connected(self) -> bool:
        return self.camera.connected

    def capture(self) -> RGBDFrame:
        return self.lab.do(self.camera.capture)


class EmulatedLab:
    """Start with ``EmulatedLab(world)``; ``close()`` stops every emulator and the twin's thread."""

    def __init__(self, world: TwinWorld, *, speedup: float = 4.0, host: str | None = None,
                 fsr_rate_hz: float = 250.0):
        self.world, self.speedup = world, speedup
        self.lock = threading.RLock()
        self._last: dict = {}  # each device reading's last value (``read``)
        self._press: tuple | None = None  # (sensor, channel, amplitude, start, seconds) of an operator's press
        for dev in (world.arm, world.gripper):
            dev.connect()
        self.fsr = ArduinoEmulator(self._fsr_counts, rate_hz=fsr_rate_hz)
        self.ft300 = FT300Emulator(self._wrench)
        self._gripper_plant = TwinGripperPlant(self)
        self.gripper = ModbusGripperServer(self._gripper_plant)
        self.host = host or unused_loopback()
        self.robot = EmulatedController(self.host, URController(TwinArmPlant(self)))
        self._quit = threading.Event()
        self._thread = threading.Thread(target=self._run, name="twin plant", daemon=True)
        self._thread.start()

    def press(self, sensor: str, channel: int = 0, amplitude: float = 400.0, seconds: float = 1.5) -> None:
        """An operator's press as the sensor sees it (a half-sine bump on one FSR channel's
        counts, or on the wrist's Fz in N), for rehearsing the calibrations that ask for one;
        it adds to the signal and moves nothing."""
        if sensor not in ("fsr", "ft"):
            raise ValueError(f"press: sensor {sensor!r} is fsr or ft")
        self._press = (sensor, int(channel), float(amplitude), time.monotonic(), float(seconds))

    def _bump(self, sensor: str) -> tuple[int, float]:
        p = self._press
        if p is None or p[0] != sensor:
            return 0, 0.0
        u = (time.monotonic() - p[3]) / p[4]
        return p[1], (p[2] * math.sin(math.pi * u) if 0.0 <= u <= 1.0 else 0.0)

    def read(self, key: str, fn, wait_s: float = 0.002):
        """``fn()`` on the twin, if its lock comes within ``wait_s``; else what it gave last. The
        emulated devices answer and stream on time whatever the twin is doing (an operator's
        placement, a capture: the twin stands still meanwhile), as the real ones do, with what they
        last measured; waiting for the lock made them miss their deadlines on a busy machine."""
        last = self._last.get(key, _UNREAD)
        if self.lock.acquire(timeout=-1 if last is _UNREAD else wait_s):
            try:
                self._last[key] = last = fn()
            finally:
                self.lock.release()
        return last

    def forget(self, prefix: str) -> None:
        """Drop the last readings of ``prefix``: the next read waits for the twin (after a command)."""
        for key in [k for k in self._last if k.startswith(prefix)]:
            del self._last[key]

    def _fsr_counts(self):
        counts = self.read("fsr", self.world.fsr.counts_now)
        k, add = self._bump("fsr")
        return counts if not add else tuple(min(1023, round(c + add)) if i == k else c for i, c in enumerate(counts))

    def _wrench(self):
        force, torque = self.read("ft", self.world.wrench.wrench_now)
        _, add = self._bump("ft")
        return (force if not add else (force[0], force[1], force[2] - add)), torque

    def _run(self) -> None:
        """Step the twin so that simulated time runs ``speedup`` x the wall clock; if it cannot
        keep up it runs as fast as it can (and the reference is reset rather than caught up)."""
        sim = self.world.sim
        wall0, sim0 = time.monotonic(), sim.t
        while not self._quit.is_set():
            target = sim0 + (time.monotonic() - wall0) * self.speedup
            with self.lock:
                if target - sim.t > 0.2 * self.speedup or sim.t > target + 1.0:
                    wall0, sim0 = time.monotonic(), sim.t  # behind, or jumped ahead (a settle)
                for _ in range(10):
                    if sim.t >= target:
                        break
                    sim.step()
                self._gripper_plant.apply_queued()
            # Always a real sleep: Python's locks are not fair, and a plant that re-took the lock at
            # once when behind would starve the emulators' threads (their streams would stall).
            time.sleep(0.002 if sim.t >= target else 0.0002)

    def cameras(self) -> list[PausedCamera]:
        return [PausedCamera(self, c) for c in self.world.cameras]

    def do(self, fn, *args, **kw):
        """Run ``fn`` on the twin with the plant paused (an operator's hand, a camera capture)."""
        with self.lock:
            return fn(*args, **kw)

    def close(self) -> None:
        self._quit.set()
        self._thread.join(2.0)
        for peer in (self.fsr, self.ft300, self.gripper, self.robot):
            peer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
