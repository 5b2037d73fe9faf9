"""Device interfaces shared by the real drivers and the MuJoCo twin (SI units, world frame).

Trial code talks only to these, so the same probe and grasp code runs on the robot and in the
twin. Poses at this boundary are ur_rtde's ``[x, y, z, rx, ry, rz]`` (m, rotation vector).
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from drivers.errors import DagrdError


class DeviceError(DagrdError, RuntimeError):
    """A device failed; the message names the device."""


class NotConnectedError(DeviceError):
    """A command was sent to a device that is not connected."""


class ProtectiveStop(DeviceError):
    """The arm is in a protective stop: motion is blocked until it is cleared."""


class EmergencyStop(DeviceError):
    """The arm is emergency-stopped: an operator must release the e-stop."""


class ConnectionLost(DeviceError):
    """The link to a device dropped and could not be re-established."""


class SafetyStop(DeviceError):
    """The arm is in a safety state other than normal (safeguard stop, fault, violation,
    recovery or reduced mode): motion is refused until an operator clears it."""


class MotionOutsideLimits(DeviceError):
    """A commanded motion left the configured workspace or exceeded a speed limit."""


class StreamStalled(DeviceError):
    """A sensor stream delivered no valid sample for longer than its stall limit: a guarded
    motion on it must stop, since silence would read as "no contact"."""


class SafetyState(enum.Enum):
    NORMAL = "normal"
    REDUCED = "reduced"
    PROTECTIVE_STOP = "protective_stop"
    SAFEGUARD_STOP = "safeguard_stop"
    EMERGENCY_STOP = "emergency_stop"
    RECOVERY = "recovery"
    VIOLATION = "violation"
    FAULT = "fault"


class Device(ABC):
    """connect / close and the context manager every device shares."""

    name: str = "device"

    @abstractmethod
    def connect(self) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    @property
    @abstractmethod
    def connected(self) -> bool: ...

    def _require_connected(self) -> None:
        if not self.connected:
            raise NotConnectedError(f"{self.name}: not connected (call connect() first)")

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class NothingToOpen:
    """For a device with nothing to open (a dry run's gripper, a camera that plays one recording
    per capture): connecting and closing only mark it, so that its users see the usual states."""

    _up = False

    def connect(self) -> None:
        self._up = True

    def close(self) -> None:
        self._up = False

    @property
    def connected(self) -> bool:
        return self._up


class Tapped:
    """A device whose samples can be watched as they arrive, whoever reads them: the raw
    recordings and the live view see every sample, also those a probe discards. A tap runs on
    the thread that took the sample and must be quick (append to a list)."""

    _taps: tuple = ()

    def add_tap(self, fn) -> None:
        self._taps = (*self._taps, fn)

    def remove_tap(self, fn) -> None:
        self._taps = tuple(t for t in self._taps if t is not fn)

    def _tap(self, sample) -> None:
        for fn in self._taps:
            fn(sample)


class SampleStream:
    """What every sample stream (the FSR and FT300 drivers, their twins) offers besides
    ``read``: a monitored probe hands each sample to its detector as it comes."""

    def read_until(self, stop, timeout_s: float = 0.1):
        """Read samples in order, handing each to ``stop``, until it returns True: that sample
        is returned; None when a read times out. ``stop`` should look at nothing but the
        sample and whether the arm is still moving (the twin may hand over a stretch of
        samples before it brings its state up to the last one)."""
        while True:
            sample = self.read(timeout_s)
            if sample is None or stop(sample):
                return sample


class Arm(Device):
    name = "arm"

    @abstractmethod
    def tcp_pose(self) -> list[float]:
        """Current TCP pose ``[x, y, z, rx, ry, rz]``."""

    @abstractmethod
    def joint_positions(self) -> list[float]:
        """Actual joint angles (rad), base to wrist 3 (ur_rtde's getActualQ)."""

    @abstractmethod
    def move_linear(self, pose, speed: float, accel: float, *, wait: bool = True) -> None:
        """A straight-line Cartesian move; with ``wait=False`` it returns at once and
        ``stop()`` can interrupt it (the only kind of move a CB3 can stop)."""

    @abstractmethod
    def stop(self, decel: float = 2.0) -> None: ...

    @abstractmethod
    def is_moving(self) -> bool: ...

    @abstractmethod
    def safety_state(self) -> SafetyState: ...

    @abstractmethod
    def clear_protective_stop(self) -> None: ...


@dataclass(frozen=True)
class GripperState:
    width_m: float
    object_detected: bool
    fault: str | None = None


@dataclass(frozen=True)
class GripperReading:
    """One status of the gripper as its driver read it (``t`` host or sim time, s); the raw
    register values where the device has them."""

    t: float
    width_m: float
    object_detected: bool
    fault: str | None = None
    position_counts: int | None = None
    object_status: int | None = None  # gOBJ: 0 moving, 1 contact opening, 2 contact closing, 3 at position


class Gripper(Device):
    name = "gripper"

    @abstractmethod
    def activate(self) -> None: ...

    @abstractmethod
    def move(self, width_m: float, speed: float = 0.1, force: float = 50.0) -> GripperState:
        """Go to an opening (m) at a speed (m/s) with a force limit (N); returns when it stops."""

    @abstractmethod
    def state(self) -> GripperState: ...


@dataclass(frozen=True)
class FSRSample:
    seq: int
    t_device_s: float
    t_host_s: float  # when this host read it
    counts: tuple[int, ...]
    t_sampled_s: float | None = None  # when the board sampled it, on this host's clock (by the board's own)


@dataclass(frozen=True)
class Wrench:
    t: float
    force: tuple[float, float, float]  # N
    torque: tuple[float, float, float]  # N m


@dataclass
class RGBDFrame:
    color: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32 metres, 0 where unknown
    K: np.ndarray  # (3, 3) intrinsics
    T_world_camera: np.ndarray  # (4, 4), camera frame: x right, y down, z forward
    t: float


class Camera(Device):
    name = "camera"

    @abstractmethod
    def capture(self) -> RGBDFrame: ...
