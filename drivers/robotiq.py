"""Robotiq 2F-140 gripper: Modbus RTU over its USB/RS-485 adapter (pymodbus's client), or the
URCap's ASCII socket on the UR controller (TCP 63352). Both speak the same register model: an
action request with position, speed and force, and a status with activation, object detection
and a fault code; the 0..255 position counts are mapped to an opening (m) by a per-unit
calibration, because a real 2F-140 does not span 0..255 across its 140 mm stroke.
"""

from __future__ import annotations

import socket
import time
from abc import abstractmethod
from dataclasses import dataclass

from .interfaces import DeviceError, Gripper, GripperState

COMMAND_REGISTER = 0x03E8  # FC16: action request, position, speed, force
STATUS_REGISTER = 0x07D0  # FC04: status, fault, position echo, position, current
MAX_WIDTH_M = 0.140
SPEED_RANGE = (0.030, 0.250)  # m/s at counts 0 and 255 (2F-140 manual)
FORCE_RANGE = (10.0, 125.0)  # N at counts 0 and 255

# gFLT codes from the manual; 0x05-0x0A are minor (the command is refused), 0x0B-0x0F major.
FAULTS = {
    0x05: "action delayed: activation must complete first",
    0x07: "activation bit must be set before an action",
    0x08: "over temperature (>= 85 C): let it cool",
    0x09: "no communication for at least 1 s",
    0x0A: "under minimum operating voltage",
    0x0B: "automatic release in progress",
    0x0C: "internal fault",
    0x0D: "activation fault: check for interference",
    0x0E: "overcurrent triggered",
    0x0F: "automatic release completed",
}


class GripperFault(DeviceError):
    """The gripper reported a fault (``code`` is its gFLT value)."""

    def __init__(self, device: str, code: int):
        self.code = code
        super().__init__(f"{device}: fault 0x{code:02X}, {FAULTS.get(code, 'unknown fault code')}")


@dataclass(frozen=True)
class GripperCalibration:
    """Position counts at the fully open and fully closed stops of one unit (``dagrd calibrate
    gripper`` measures them); the opening is linear in between."""

    open_counts: int = 0
    closed_counts: int = 255
    max_width_m: float = MAX_WIDTH_M

    def __post_init__(self):
        if not 0 <= self.open_counts < self.closed_counts <= 255:
            raise ValueError(f"gripper calibration: need 0 <= open_counts < closed_counts <= 255, "
                             f"got {self.open_counts} and {self.closed_counts}")

    def width(self, counts: int) -> float:
        u = (counts - self.open_counts) / (self.closed_counts - self.open_counts)
        return float(min(max(1.0 - u, 0.0), 1.0) * self.max_width_m)

    def counts(self, width_m: float) -> int:
        u = 1.0 - width_m / self.max_width_m
        return int(round(self.open_counts + u * (self.closed_counts - self.open_counts)))


@dataclass(frozen=True)
class Command:
    act: bool
    go: bool
    position: int
    speed: int
    force: int
    auto_release: bool = False


@dataclass(frozen=True)
class Status:
    activated: bool  # gACT
    going: bool  # gGTO
    activation: int  # gSTA: 0 reset, 1 activating, 3 done
    object: int  # gOBJ: 0 moving, 1 contact opening, 2 contact closing, 3 at the requested position
    fault: int  # gFLT
    position_request: int  # echo of rPR
    position: int  # gPO
    current: int  # gCU (x 10 mA)


def _byte(name: str, v: int) -> int:
    if not 0 <= v <= 255:
        raise ValueError(f"{name}: {v} is not a byte (0..255)")
    return v


def encode_command(c: Command) -> list[int]:
    """The three FC16 registers at 0x03E8 (bytes 0..5, high byte first in each register)."""
    action = int(c.act) | int(c.go) << 3 | int(c.auto_release) << 4
    return [action << 8, _byte("position", c.position), _byte("speed", c.speed) << 8 | _byte("force", c.force)]


def decode_command(regs) -> Command:
    a = regs[0] >> 8
    return Command(bool(a & 1), bool(a >> 3 & 1), regs[1] & 0xFF, regs[2] >> 8, regs[2] & 0xFF, bool(a >> 4 & 1))


def encode_status(s: Status) -> list[int]:
    b0 = int(s.activated) | int(s.going) << 3 | (s.activation & 3) << 4 | (s.object & 3) << 6
    return [b0 << 8, _byte("fault", s.fault) << 8 | _byte("position echo", s.position_request),
            _byte("position", s.position) << 8 | _byte("current", s.current)]


def decode_status(regs) -> Status:
    if len(regs) != 3 or any(not 0 <= r <= 0xFFFF for r in regs):
        raise ValueError(f"gripper status: need three 16-bit registers, got {list(regs)}")
    b0 = regs[0] >> 8
    return Status(bool(b0 & 1), bool(b0 >> 3 & 1), b0 >> 4 & 3, b0 >> 6 & 3, regs[1] >> 8, regs[1] & 0xFF,
                  regs[2] >> 8, regs[2] & 0xFF)


def _scale(name: str, value: float, lo: float, hi: float) -> int:
    if not 0 < value <= hi:
        raise DeviceError(f"gripper: {name} {value} outside (0, {hi}]")
    return int(round((min(max(value, lo), hi) - lo) / (hi - lo) * 255))


class _Robotiq(Gripper):
    """Activation, moves and status on top of a transport that writes a command and reads a status."""

    def __init__(self, calibration: GripperCalibration | None, timeout_s: float, poll_s: float = 0.01):
        self.calibration = calibration or GripperCalibration()
        self.timeout_s = timeout_s
        self.poll_s = poll_s

    @abstractmethod
    def _write(self, c: Command) -> None: ...

    @abstractmethod
    def _status(self) -> Status: ...

    def _check(self, s: Status) -> Status:
        if s.fault:
            raise GripperFault(self.name, s.fault)
        return s

    def status(self) -> Status:
        self._require_connected()
        return self._status()

    def activate(self, timeout_s: float = 10.0) -> None:
        """Per the manual: clear rACT, set it, and wait for gSTA = 3 (the fingers travel a full stroke)."""
        self._require_connected()
        self._write(Command(False, False, 0, 0, 0))
        self._write(Command(True, False, 0, 0, 0))
        deadline = time.monotonic() + timeout_s
        while True:
            s = self._status()
            if s.fault and s.fault not in (0x05, 0x07):  # transient while the reset takes effect
                raise GripperFault(self.name, s.fault)
            if s.activated and s.activation == 3:
                return
            if time.monotonic() > deadline:
                raise DeviceError(f"{self.name}: activation did not complete within {timeout_s} s (gSTA={s.activation})")
            time.sleep(self.poll_s)

    def move(self, width_m: float, speed: float = 0.1, force: float = 50.0) -> GripperState:
        """Go to ``width_m`` and return when the fingers stop (at the position or on an object)."""
        self._require_connected()
        if not 0.0 <= width_m <= self.calibration.max_width_m:
            raise DeviceError(f"{self.name}: width {width_m} m outside [0, {self.calibration.max_width_m}]")
        return self._state(self.move_counts(self.calibration.counts(width_m), speed, force))

    def move_counts(self, position: int, speed: float = 0.1, force: float = 50.0) -> Status:
        """Go to a raw position (0..255) and return the status when the fingers stop; the
        gripper calibration uses this to find the counts at the stops."""
        self._require_connected()
        position = _byte("position", position)
        s = self._status()
        if not (s.activated and s.activation == 3):
            raise DeviceError(f"{self.name}: not activated (call activate() first)")
        self._write(Command(True, True, position, _scale("speed", speed, *SPEED_RANGE), _scale("force", force, *FORCE_RANGE)))
        deadline = time.monotonic() + self.timeout_s
        while True:
            s = self._check(self._status())
            if s.going and s.position_request == position and s.object != 0:
                return s
            if time.monotonic() > deadline:
                raise DeviceError(f"{self.name}: move to position {position} did not finish within {self.timeout_s} s")
            time.sleep(self.poll_s)

    def state(self) -> GripperState:
        self._require_connected()
        return self._state(self._status())

    def _state(self, s: Status) -> GripperState:
        return GripperState(self.calibration.width(s.position), s.object in (1, 2),
                            FAULTS.get(s.fault, f"fault 0x{s.fault:02X}") if s.fault else None)


class RobotiqGripper(_Robotiq):
    """The 2F-140 on Modbus RTU (115200 8N1, slave 9). A reply that fails its CRC is discarded by
    pymodbus and the request is retried up to ``retries`` times before the error is raised."""

    def __init__(self, port: str, *, slave_id: int = 9, baudrate: int = 115200, calibration: GripperCalibration | None = None,
                 timeout_s: float = 5.0, request_timeout_s: float = 0.3, retries: int = 3):
        super().__init__(calibration, timeout_s)
        self.port, self.slave_id, self.baudrate = port, slave_id, baudrate
        self.name = f"Robotiq gripper on {port}"
        self.request_timeout_s, self.retries = request_timeout_s, retries
        self.failed_requests = 0  # requests that needed a retry (CRC errors, no reply)
        self._client = None

    def connect(self) -> None:
        from pymodbus.client import ModbusSerialClient
        from pymodbus.framer import FramerType

        client = ModbusSerialClient(self.port, framer=FramerType.RTU, baudrate=self.baudrate,
                                    timeout=self.request_timeout_s, retries=0)
        if not client.connect():
            raise DeviceError(f"{self.name}: cannot open the port")
        self._client = client

    @property
    def connected(self) -> bool:
        return self._client is not None

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def _request(self, what: str, call):
        from pymodbus.exceptions import ModbusException

        last = None
        for _ in range(self.retries + 1):
            try:
                r = call()
            except ModbusException as e:
                last = e
            else:
                if not r.isError():
                    return r
                last = r
            self.failed_requests += 1
        raise DeviceError(f"{self.name}: {what} failed after {self.retries + 1} tries ({last})")

    def _write(self, c: Command) -> None:
        self._request("writing the command registers",
                      lambda: self._client.write_registers(COMMAND_REGISTER, encode_command(c), device_id=self.slave_id))

    def _status(self) -> Status:
        r = self._request("reading the status registers",
                          lambda: self._client.read_input_registers(STATUS_REGISTER, count=3, device_id=self.slave_id))
        return decode_status(r.registers)


SOCKET_VARS = ("ACT", "GTO", "STA", "OBJ", "FLT", "PRE", "POS", "COU")


class RobotiqSocketGripper(_Robotiq):
    """The same gripper through the Robotiq URCap's socket on the UR controller (TCP 63352):
    ``SET ACT 1 GTO 1 POS 100 SPE 255 FOR 80`` answered by ``ack``, ``GET POS`` by ``POS 100``."""

    def __init__(self, host: str, port: int = 63352, *, calibration: GripperCalibration | None = None,
                 timeout_s: float = 5.0, request_timeout_s: float = 1.0):
        super().__init__(calibration, timeout_s)
        self.host, self.port = host, port
        self.name = f"Robotiq gripper (URCap) at {host}:{port}"
        self.request_timeout_s = request_timeout_s
        self._sock: socket.socket | None = None
        self._rx = b""

    def connect(self) -> None:
        try:
            self._sock = socket.create_connection((self.host, self.port), timeout=self.request_timeout_s)
        except OSError as e:
            raise DeviceError(f"{self.name}: cannot connect ({e})") from e

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _ask(self, line: str) -> str:
        try:
            self._sock.sendall(line.encode() + b"\n")
            while b"\n" not in self._rx:
                chunk = self._sock.recv(1024)
                if not chunk:
                    raise OSError("connection closed by the controller")
                self._rx += chunk
        except OSError as e:
            self.close()
            raise DeviceError(f"{self.name}: {line!r} failed ({e})") from e
        reply, self._rx = self._rx.split(b"\n", 1)
        return reply.decode(errors="replace").strip()

    def _write(self, c: Command) -> None:
        line = f"SET ACT {int(c.act)} GTO {int(c.go)} POS {c.position} SPE {c.speed} FOR {c.force}"
        if (reply := self._ask(line)) != "ack":
            raise DeviceError(f"{self.name}: {line!r} answered {reply!r}, expected 'ack'")

    def _get(self, var: str) -> int:
        reply = self._ask(f"GET {var}")
        name, _, value = reply.partition(" ")
        if name != var or not value.strip().isdigit():
            raise DeviceError(f"{self.name}: GET {var} answered {reply!r}")
        return int(value)

    def _status(self) -> Status:
        v = {k: self._get(k) for k in SOCKET_VARS}
        return Status(bool(v["ACT"]), bool(v["GTO"]), v["STA"], v["OBJ"], v["FLT"], v["PRE"], v["POS"], v["COU"])
