# long: the 2F-140's register protocol once, and its two wires (Modbus RTU, the URCap socket) beside it
"""Robotiq 2F-140 gripper: Modbus RTU over its USB/RS-485 adapter (pymodbus's client), or the
URCap's ASCII socket on the UR controller (TCP 63352). Both speak the same register model: an
action request with position, speed and force, and a status with activation, object detection
and a fault code; the 0..255 position counts are mapped to an opening (m) by a per-unit
calibration, because a real 2F-140 does not span 0..255 across its 140 mm stroke.
"""

from __future__ import annotations

import logging
import socket
import threading
from abc import abstractmethod
from dataclasses import dataclass

from .clock import SYSTEM_CLOCK, Clock
from .interfaces import DeviceError, Gripper, GripperReading, GripperState, Tapped

COMMAND_REGISTER = 0x03E8  # FC16: action request, position, speed, force
STATUS_REGISTER = 0x07D0  # FC04: status, fault, position echo, position, current
MAX_WIDTH_M = 0.140
FC_READ_INPUT_REGISTERS, FC_WRITE_REGISTERS = 4, 16  # the Modbus function codes the driver uses
SPEED_RANGE = (0.030, 0.250)  # m/s at counts 0 and 255 (2F-140 manual)
FORCE_RANGE = (10.0, 125.0)  # N at counts 0 and 255

# gFLT codes and their classes, from the 2F-85/140 manual: priority faults refuse an action
# (activation first), minor ones leave the gripper working, major ones need a reactivation
# (the rising edge of rACT clears them).
PRIORITY_FAULTS = (0x05, 0x07)
MINOR_FAULTS = (0x08, 0x09)
MAJOR_FAULTS = tuple(range(0x0A, 0x10))
COMM_TIMEOUT_FAULT = 0x09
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


def fault_class(code: int) -> str:
    return "priority" if code in PRIORITY_FAULTS else "minor" if code in MINOR_FAULTS else \
        "major" if code in MAJOR_FAULTS else "unknown"


class GripperFault(DeviceError):
    """The gripper reported a fault (``code`` is its gFLT value, ``kind`` its class)."""

    def __init__(self, device: str, code: int):
        self.code, self.kind = code, fault_class(code)
        hint = " (it holds until the gripper is reactivated, which activate() does)" if self.kind == "major" else ""
        super().__init__(f"{device}: {self.kind} fault 0x{code:02X}, {FAULTS.get(code, 'unknown fault code')}{hint}")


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
    controller_fault: int = 0  # kFLT: the high nibble of byte 2 (a Robotiq universal controller's own)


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
    if not (0 <= s.fault <= 15 and 0 <= s.controller_fault <= 15):
        raise ValueError(f"gripper status: gFLT {s.fault} and kFLT {s.controller_fault} are nibbles (0..15)")
    return [b0 << 8, (s.controller_fault << 4 | s.fault) << 8 | _byte("position echo", s.position_request),
            _byte("position", s.position) << 8 | _byte("current", s.current)]


def decode_status(regs) -> Status:
    if len(regs) != 3 or any(not 0 <= r <= 0xFFFF for r in regs):
        raise ValueError(f"gripper status: need three 16-bit registers, got {list(regs)}")
    b0, b2 = regs[0] >> 8, regs[1] >> 8
    return Status(bool(b0 & 1), bool(b0 >> 3 & 1), b0 >> 4 & 3, b0 >> 6 & 3, b2 & 0x0F, regs[1] & 0xFF,
                  regs[2] >> 8, regs[2] & 0xFF, b2 >> 4)


def _scale(name: str, value: float, lo: float, hi: float) -> int:
    if not 0 < value <= hi:
        raise DeviceError(f"gripper: {name} {value} outside (0, {hi}]")
    return int(round((min(max(value, lo), hi) - lo) / (hi - lo) * 255))


class _Robotiq(Tapped, Gripper):
    """Activation, moves and status on top of a transport that writes a command and reads a
    status. Every transaction holds one lock, because a keep-alive thread reads the status
    every ``keepalive_s`` while connected: the gripper reports fault 0x09 after 1 s without
    communication."""

    def __init__(self, calibration: GripperCalibration | None, timeout_s: float, poll_s: float = 0.01,
                 keepalive_s: float = 0.25, clock: Clock = SYSTEM_CLOCK):
        self.calibration = calibration or GripperCalibration()
        self.timeout_s = timeout_s
        self.poll_s, self.keepalive_s = poll_s, keepalive_s
        self.clock = clock
        self.comm_timeouts = 0  # 0x09 reports seen (the keep-alive should keep this at 0)
        self._lock = threading.RLock()
        self._keepalive = None  # the keep-alive loop (a thread on the system clock)
        self._quit = threading.Event()

    @abstractmethod
    def _write(self, c: Command) -> None: ...

    @abstractmethod
    def _read_status(self) -> Status: ...

    def _status(self) -> Status:
        with self._lock:
            s = self._read_status()
        if s.fault == COMM_TIMEOUT_FAULT:
            self.comm_timeouts += 1
        if self._taps:
            st = self._state(s)
            self._tap(GripperReading(self.clock.monotonic(), st.width_m, st.object_detected, st.fault, s.position, s.object))
        return s

    def _start_keepalive(self) -> None:
        self._quit.clear()
        self._keepalive = self.clock.loop(f"{self.name} keep-alive", self._keep_alive, self._quit,
                                          period_s=self.keepalive_s)

    def _stop_keepalive(self) -> None:
        self._quit.set()
        if self._keepalive is not None:
            self._keepalive.join(2.0)
            self._keepalive = None

    def _keep_alive(self) -> bool:
        """One status read (the loop runs it every ``keepalive_s``); it goes on after an error."""
        try:
            self._status()
        except DeviceError:
            pass  # the next command reports it
        return True

    def _check(self, s: Status) -> Status:
        """Raise for faults that stop the gripper; 0x09 (a past gap in communication) is only counted."""
        if s.fault and s.fault != COMM_TIMEOUT_FAULT:
            raise GripperFault(self.name, s.fault)
        return s

    def status(self) -> Status:
        self._require_connected()
        return self._status()

    def activate(self, timeout_s: float = 10.0, *, reset: bool = False) -> None:
        """Per the manual: rACT=0, wait until the status shows gACT=0 and gSTA=0, rACT=1 (a rising
        edge, which clears a major fault), wait for gSTA=3. An already active gripper without a
        major fault is left alone unless ``reset``: the activation strokes the fingers fully and
        would drop a held object."""
        self._require_connected()
        s = self._status()
        if s.activated and s.activation == 3 and s.fault not in MAJOR_FAULTS and not reset:
            return
        self._write(Command(False, False, 0, 0, 0))
        self._wait("the reset (gACT=0, gSTA=0)", lambda st: not st.activated and st.activation == 0, timeout_s)
        self._write(Command(True, False, 0, 0, 0))
        s = self._wait("the activation (gSTA=3)", lambda st: st.activated and st.activation == 3, timeout_s)
        self._check(s)

    def _wait(self, what: str, done, timeout_s: float) -> Status:
        """Poll until ``done(status)``; faults are not raised meanwhile (a cleared fault is still
        reported for a moment), only if the wait runs out."""
        deadline = self.clock.monotonic() + timeout_s
        while True:
            s = self._status()
            if done(s):
                return s
            if self.clock.monotonic() > deadline:
                fault = f", fault 0x{s.fault:02X} {FAULTS.get(s.fault, '')}" if s.fault else ""
                raise DeviceError(f"{self.name}: {what} did not come within {timeout_s} s "
                                  f"(gACT={int(s.activated)}, gSTA={s.activation}{fault})")
            self.clock.sleep(self.poll_s)

    def move(self, width_m: float, speed: float = 0.1, force: float = 50.0) -> GripperState:
        """Go to ``width_m`` and return when the fingers stop (at the position or on an object)."""
        self._require_connected()
        if not 0.0 <= width_m <= self.calibration.max_width_m:
            raise DeviceError(f"{self.name}: width {width_m} m outside [0, {self.calibration.max_width_m}]")
        return self._state(self.move_counts(self.calibration.counts(width_m), speed, force))

    def move_counts(self, position: int, speed: float = 0.1, force: float = 50.0) -> Status:
        """Go to a raw position (0..255) and return the status when the fingers stop; the
        gripper calibration uses this to find the counts at the stops. The object status is
        read only once the gripper echoes this request (before that it is the last move's)."""
        self._require_connected()
        position = _byte("position", position)
        s = self._check(self._status())
        if not (s.activated and s.activation == 3):
            raise DeviceError(f"{self.name}: not activated (call activate() first)")
        self._write(Command(True, True, position, _scale("speed", speed, *SPEED_RANGE), _scale("force", force, *FORCE_RANGE)))
        deadline = self.clock.monotonic() + self.timeout_s
        while True:
            s = self._check(self._status())
            if s.going and s.position_request == position and s.object != 0:
                return s
            if self.clock.monotonic() > deadline:
                raise DeviceError(f"{self.name}: move to position {position} did not finish within {self.timeout_s} s")
            self.clock.sleep(self.poll_s)

    def state(self) -> GripperState:
        self._require_connected()
        return self._state(self._status())

    def _state(self, s: Status) -> GripperState:
        fault = s.fault if s.fault != COMM_TIMEOUT_FAULT else 0
        return GripperState(self.calibration.width(s.position), s.object in (1, 2),
                            FAULTS.get(fault, f"fault 0x{fault:02X}") if fault else None)


class RobotiqGripper(_Robotiq):
    """The 2F-140 on Modbus RTU (115200 8N1, slave 9). A reply that fails its CRC is discarded by
    pymodbus and the request is retried up to ``retries`` times before the error is raised.
    ``client(port, baudrate, timeout)`` builds the Modbus client (pymodbus's serial one unless
    given another: a fake-time test's link to a plant)."""

    def __init__(self, port: str, *, slave_id: int = 9, baudrate: int = 115200, calibration: GripperCalibration | None = None,
                 timeout_s: float = 5.0, request_timeout_s: float = 0.3, retries: int = 3, clock: Clock = SYSTEM_CLOCK,
                 client=None):
        super().__init__(calibration, timeout_s, clock=clock)
        self._make_client = client
        self.port, self.slave_id, self.baudrate = port, slave_id, baudrate
        self.name = f"Robotiq gripper on {port}"
        self.request_timeout_s, self.retries = request_timeout_s, retries
        self.requests = 0  # requests made (a retry is not another)
        self.failed_requests = 0  # tries that needed a retry (CRC errors, no reply)
        self._client = None

    def connect(self) -> None:
        client = (self._make_client or _serial_client)(self.port, self.baudrate, self.request_timeout_s)
        if not client.connect():
            raise DeviceError(f"{self.name}: cannot open the port")
        client.socket.reset_input_buffer()  # a reply left from an earlier session would answer our first request
        self._client = client
        self._start_keepalive()

    @property
    def connected(self) -> bool:
        return self._client is not None

    def close(self) -> None:
        self._stop_keepalive()
        with self._lock:
            if self._client is not None:
                self._client.close()
                self._client = None

    def _request(self, what: str, call, function_code: int, registers: int = 0):
        """One request, retried. RTU frames carry no transaction id: a reply that comes after its
        request timed out is read as the answer to the next one (seen on a busy machine: a
        write's reply, with no registers, taken for a status read: pymodbus discards only what is
        already waiting when it sends). A reply of another function code or size is therefore a
        failed try, like an exception or an error reply, and retried."""
        from pymodbus.exceptions import ModbusException

        last = None
        self.requests += 1
        for _ in range(self.retries + 1):
            try:
                r = call()
            except ModbusException as e:
                last = e
            else:
                if r.isError():
                    last = r
                elif (r.function_code, len(getattr(r, "registers", ()))) != (function_code, registers):
                    last = (f"a reply to another request: function {r.function_code}, "
                            f"{len(getattr(r, 'registers', ()))} registers")
                else:
                    return r
            self.failed_requests += 1
        raise DeviceError(f"{self.name}: {what} failed after {self.retries + 1} tries ({last})")

    def _write(self, c: Command) -> None:
        with self._lock:
            self._request("writing the command registers",
                          lambda: self._client.write_registers(COMMAND_REGISTER, encode_command(c), device_id=self.slave_id),
                          FC_WRITE_REGISTERS)

    def _read_status(self) -> Status:
        r = self._request("reading the status registers",
                          lambda: self._client.read_input_registers(STATUS_REGISTER, count=3, device_id=self.slave_id),
                          FC_READ_INPUT_REGISTERS, registers=3)
        return decode_status(r.registers)


def _serial_client(port: str, baudrate: int, timeout_s: float):
    from pymodbus.client import ModbusSerialClient
    from pymodbus.framer import FramerType

    class SerialClient(ModbusSerialClient):
        """pymodbus's serial client, except that a reply already waiting when its wait for data
        ends is taken. pymodbus 3.16 (``ModbusSerialClient._wait_for_data``) looks at the clock
        before it looks at the port: a host that slept past the timeout in that loop returns
        nothing, and the next send discards the reply that had come ("Cleanup recv buffer before
        send"), so a busy machine turned a gripper's prompt answer into a failed try."""

        def _wait_for_data(self) -> int:
            return super()._wait_for_data() or self._in_waiting()

    # pymodbus logs each timed-out try as an ERROR line on stderr (Python's last-resort handler);
    # the driver counts them and raises once with the device named instead.
    log = logging.getLogger("pymodbus")
    if not log.handlers:
        log.addHandler(logging.NullHandler())
    return SerialClient(port, framer=FramerType.RTU, baudrate=baudrate, timeout=timeout_s, retries=0)


# The URCap's variables are ACT GTO ATR ARD FOR SPE OBJ STA FLT POS PRE (ur_rtde's
# robotiq_gripper.cpp and Robotiq's own socket example); it has no current (gCU), so ``Status``
# reads 0 there. These are the ones a status needs.
SOCKET_VARS = ("ACT", "GTO", "STA", "OBJ", "FLT", "PRE", "POS")


class RobotiqSocketGripper(_Robotiq):
    """The same gripper through the Robotiq URCap's socket on the UR controller (TCP 63352):
    ``SET ACT 1 POS 100 SPE 255 FOR 80 GTO 1`` answered by ``ack``, ``GET POS`` by ``POS 100``.
    The pairs of a SET reach the gripper in order, so GTO comes last (after the request it
    starts), as ur_rtde's RobotiqGripper::move sends it."""

    def __init__(self, host: str, port: int = 63352, *, calibration: GripperCalibration | None = None,
                 timeout_s: float = 5.0, request_timeout_s: float = 1.0, clock: Clock = SYSTEM_CLOCK):
        super().__init__(calibration, timeout_s, clock=clock)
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
        self._rx = b""  # half a reply from a dropped connection must not answer the first request
        self._start_keepalive()

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def close(self) -> None:
        if threading.current_thread() is not self._keepalive:
            self._stop_keepalive()
        with self._lock:
            self._drop()

    def _drop(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _ask(self, line: str) -> str:
        if self._sock is None:
            raise DeviceError(f"{self.name}: the connection was lost; connect again")
        try:
            self._sock.sendall(line.encode() + b"\n")
            while b"\n" not in self._rx:
                chunk = self._sock.recv(1024)
                if not chunk:
                    raise OSError("connection closed by the controller")
                self._rx += chunk
        except OSError as e:
            self._drop()
            raise DeviceError(f"{self.name}: {line!r} failed ({e})") from e
        reply, self._rx = self._rx.split(b"\n", 1)
        return reply.decode(errors="replace").strip()

    def _write(self, c: Command) -> None:
        line = f"SET ACT {int(c.act)} POS {c.position} SPE {c.speed} FOR {c.force} GTO {int(c.go)}"
        with self._lock:
            reply = self._ask(line)
        if reply != "ack":
            raise DeviceError(f"{self.name}: {line!r} answered {reply!r}, expected 'ack'")

    def _get(self, var: str) -> int:
        reply = self._ask(f"GET {var}")
        name, _, value = reply.partition(" ")
        if name != var or not value.strip().isdigit():
            raise DeviceError(f"{self.name}: GET {var} answered {reply!r}")
        return int(value)

    def _read_status(self) -> Status:
        v = {k: self._get(k) for k in SOCKET_VARS}
        return Status(bool(v["ACT"]), bool(v["GTO"]), v["STA"], v["OBJ"], v["FLT"] & 0x0F, v["PRE"], v["POS"], 0,
                      v["FLT"] >> 4)
