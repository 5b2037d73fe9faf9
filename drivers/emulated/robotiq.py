"""An emulated 2F-140: a plant that reacts as the gripper does (per the 2F-85/140 manual), behind
a pymodbus RTU server holding the gripper's register map on a pty, or behind the URCap's ASCII
socket. Peer drivers written against real grippers (pyrobotiqgripper, pyrobotiqur, ur_rtde's
RobotiqGripper) drive these as they drive the hardware.

What the plant models:

* activation: rACT=0 resets the gripper (gACT=0, gSTA=0), a rising edge of rACT starts the
  activation (gSTA=1), which strokes the fingers, so a held object drops, and ends at gSTA=3;
  the edge clears a major fault, which the status still reports for ``fault_clear_s`` after it
  (as pyrobotiqgripper's activation loop, written against real grippers, allows for);
  a go-to request during the activation is delayed (0x05) and runs when it ends;
* a Modbus write takes effect within its transaction (the status an FC23 returns already shows
  it); through the URCap a SET reaches the gripper ``relay_s`` after its ``ack``, so until then
  PRE and OBJ are the previous request's (which is why ur_rtde waits for PRE);
* faults in the low nibble of status byte 2 (gFLT), the controller's own in the high nibble
  (kFLT): priority 0x05 (go-to during an activation) and 0x07 (go-to without rACT), minor 0x08
  (over temperature) and 0x09 (no communication for 1 s, reported in the next reply), and the
  major ones 0x0A-0x0F, which hold until the next activation.
"""

from __future__ import annotations

import asyncio
import socketserver
import threading
import time

from ..robotiq import (COMMAND_REGISTER, SPEED_RANGE, STATUS_REGISTER, Command, GripperCalibration, Status,
                       decode_command, encode_command, encode_status)
from ..priority import device_thread
from .pty import NullModem

MAJOR_FAULTS = range(0x0A, 0x10)
COMM_TIMEOUT_S = 1.0


class KinematicGripper:
    """Fingers as one position (counts) moving at the commanded speed in wall time. ``object_width_m``
    places an object between the fingers that stops them closing; ``fault`` forces a gFLT code
    and ``controller_fault`` a kFLT code."""

    def __init__(self, calibration: GripperCalibration | None = None, activation_s: float = 0.2,
                 speed_scale: float = 1.0, clock=time.monotonic, fault_clear_s: float = 0.05):
        self.unit = calibration or GripperCalibration(3, 228)  # a real unit does not span 0..255
        self.activation_s, self.speed_scale, self.clock = activation_s, speed_scale, clock
        self.fault_clear_s = fault_clear_s
        self.object_width_m: float | None = None
        self.fault = 0
        self.controller_fault = 0
        self.activations = 0  # full strokes made (each drops whatever was held)
        self._lock = threading.Lock()
        self._cmd = Command(False, False, 0, 0, 0)
        self._act_seen = False  # rACT as the gripper last acted on it
        self._fault_clear_at: float | None = None
        self._pos = float(self.unit.open_counts)
        self._sta, self._act_done_t = 0, None
        self._obj = 0
        self._t = clock()
        self._last_request = clock()
        self._comm_fault_pending = False

    # ----- what the Modbus/socket front ends call ---------------------------------------------
    def command(self, c: Command) -> None:
        with self._lock:
            self._touch()
            self._advance()
            self._apply(c, self.clock())

    def status(self) -> Status:
        with self._lock:
            self._touch()
            self._advance()
            c = self._cmd
            pos = int(round(min(max(self._pos, 0), 255)))
            fault = self.fault
            if self._comm_fault_pending and not fault:
                fault, self._comm_fault_pending = 0x09, False
            active = self._sta == 3 and c.act
            return Status(active, c.go, self._sta, self._obj if c.go else 0, fault, c.position, pos,
                          30 if self._obj == 2 else 0, self.controller_fault)

    def command_registers(self) -> list[int]:
        with self._lock:
            return encode_command(self._cmd)

    # ----- the gripper's own cycle ---------------------------------------------------------------
    def _touch(self) -> None:
        now = self.clock()
        if now - self._last_request > COMM_TIMEOUT_S and self._sta == 3:
            self._comm_fault_pending = True
        self._last_request = now

    def _apply(self, c: Command, at: float) -> None:
        if not c.act:
            self._act_seen = False
            self._sta, self._act_done_t = 0, None
        elif not self._act_seen:  # the rising edge
            self._act_seen = True
            self._sta, self._act_done_t = 1, at + self.activation_s
            if self.fault in MAJOR_FAULTS:
                self._fault_clear_at = at + self.fault_clear_s
            elif self.fault == 0x07:
                self.fault = 0
        if c.go and c.act and self._sta == 1:
            self.fault = 0x05
        elif c.go and not c.act:
            self.fault = 0x07
        elif self.fault in (0x05, 0x07) and self._sta == 3:
            self.fault = 0
        self._cmd = c
        self._obj = 0

    def _advance(self) -> None:
        now = self.clock()
        dt, self._t = now - self._t, now
        if self._fault_clear_at is not None and now >= self._fault_clear_at:
            self.fault, self._fault_clear_at = 0, None
        if self._sta == 1 and now >= self._act_done_t:
            self._sta, self._pos = 3, float(self.unit.open_counts)
            self.activations += 1
            if self.fault == 0x05:
                self.fault = 0
        c = self._cmd
        if self._sta != 3 or not c.go or self.fault:
            return
        lo, hi = SPEED_RANGE
        speed_mps = (lo + c.speed / 255 * (hi - lo)) * self.speed_scale
        counts_per_m = (self.unit.closed_counts - self.unit.open_counts) / self.unit.max_width_m
        step = speed_mps * counts_per_m * dt
        target = float(c.position)
        stop = None
        if self.object_width_m is not None:  # the fingers close onto it from outside
            block = self.unit.counts(self.object_width_m)
            if self._pos <= block <= target:
                stop = float(block)
        # The fingers end at the object, or at the requested position within the mechanical
        # stops (a unit reports its stop counts, e.g. 228, when asked for 255).
        goal = stop if stop is not None else min(max(target, self.unit.open_counts), self.unit.closed_counts)
        if abs(goal - self._pos) <= step:
            self._pos = goal
            self._obj = 3 if stop is None else 2
        else:
            self._pos += step if goal > self._pos else -step
            self._obj = 0


class ModbusGripperServer:
    """pymodbus's RTU server on one end of a null modem, slave 9, with the gripper's register
    map: the three command registers at 0x03E8 (written whole or in part, by FC16 or FC23) and
    the three status registers at 0x07D0 (read-only; FC03, FC04 or the read half of FC23).
    Drivers open ``port``."""

    def __init__(self, plant=None, *, slave_id: int = 9, baudrate: int = 115200, tamper=None):
        from pymodbus.simulator import SimData, SimDevice
        from pymodbus.simulator.simutils import DataType

        self.plant = plant or KinematicGripper()
        self.modem = NullModem(tamper_b_to_a=tamper)
        self.port = self.modem.port_a
        regs = [SimData(COMMAND_REGISTER, count=3, values=0, datatype=DataType.REGISTERS),
                SimData(STATUS_REGISTER, count=3, values=0, datatype=DataType.REGISTERS, readonly=True)]
        self._device = SimDevice(slave_id, simdata=regs, action=self._action)
        self._baud = baudrate
        self._loop = asyncio.new_event_loop()
        self._server = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="emulated gripper", daemon=True)
        self._thread.start()
        if not self._ready.wait(5.0):
            raise RuntimeError("emulated gripper: the Modbus server did not start")

    async def _action(self, fc, start, address, count, registers, values):
        cmd = range(COMMAND_REGISTER, COMMAND_REGISTER + 3)
        if values is not None:  # a write (FC16, or FC23's write half): merge it into the command
            if address in cmd and address + count <= cmd.stop:
                merged = self.plant.command_registers()
                merged[address - COMMAND_REGISTER:address - COMMAND_REGISTER + count] = list(values)
                self.plant.command(decode_command(merged))
            return None
        status = encode_status(self.plant.status())
        for i in range(count):
            a = address + i
            if a in range(STATUS_REGISTER, STATUS_REGISTER + 3):
                registers[a - start] = status[a - STATUS_REGISTER]
            elif a in cmd:
                registers[a - start] = self.plant.command_registers()[a - COMMAND_REGISTER]
        return None

    def _run(self) -> None:
        from pymodbus.framer import FramerType
        from pymodbus.server import ModbusSerialServer

        device_thread()
        asyncio.set_event_loop(self._loop)

        async def serve():
            self._server = ModbusSerialServer(self._device, framer=FramerType.RTU, port=self.modem.port_b,
                                              baudrate=self._baud)
            self._loop.call_soon(self._ready.set)
            await self._server.serve_forever()

        self._loop.run_until_complete(serve())

    def close(self) -> None:
        if self._server is not None:
            asyncio.run_coroutine_threadsafe(self._server.shutdown(), self._loop).result(5.0)
        self._thread.join(5.0)
        self.modem.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


URCAP_SET_VARS = ("ACT", "GTO", "ATR", "ARD", "FOR", "SPE", "POS")
URCAP_VARS = URCAP_SET_VARS + ("OBJ", "STA", "FLT", "PRE")  # what the URCap serves, and nothing else


class URCapGripperServer:
    """The URCap's gripper socket (ASCII ``SET``/``GET`` lines) on ``host`` (a loopback address);
    ``port`` is the one bound (63352 on a robot; 0 picks a free one). Its variables are ACT GTO ATR ARD FOR SPE OBJ STA FLT POS PRE; a ``SET`` line's pairs
    reach the gripper one after another, in the order written."""

    def __init__(self, plant=None, port: int = 0, relay_s: float = 0.02, host: str = "127.0.0.1"):
        self.plant = plant or KinematicGripper()
        self.relay_s = relay_s
        outer = self

        class Handler(socketserver.StreamRequestHandler):
            def handle(self):
                for raw in self.rfile:
                    self.wfile.write((outer.reply(raw.decode(errors="replace").strip()) + "\n").encode())

        socketserver.ThreadingTCPServer.allow_reuse_address = True
        self._server = socketserver.ThreadingTCPServer((host, port), Handler)
        self._server.daemon_threads = True
        self.host, self.port = self._server.server_address
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05},
                                        name="emulated URCap gripper", daemon=True)  # a quick close
        self._thread.start()
        self._cmd = dict.fromkeys(URCAP_SET_VARS, 0)
        self._lock = threading.Condition()  # the relay waits on it for the next request
        self._relay: list[tuple[float, Command]] = []
        self._quit = threading.Event()
        self._relayer = threading.Thread(target=self._relay_loop, name="emulated URCap relay", daemon=True)
        self._relayer.start()

    def _relay_loop(self) -> None:
        """Hand each SET pair to the gripper when it is due; asleep while none is pending."""
        with self._lock:
            while not self._quit.is_set():
                now = time.monotonic()
                while self._relay and self._relay[0][0] <= now:
                    self.plant.command(self._relay.pop(0)[1])
                self._lock.wait(self._relay[0][0] - now if self._relay else 0.1)

    def reply(self, line: str) -> str:
        words = line.split()
        if len(words) >= 3 and words[0] == "SET" and len(words) % 2 == 1:
            pairs = list(zip(words[1::2], words[2::2]))
            if not all(k in self._cmd and v.isdigit() and int(v) <= 255 for k, v in pairs):
                return "?"
            with self._lock:
                due = time.monotonic() + self.relay_s
                for k, v in pairs:
                    self._cmd[k] = int(v)
                    c = self._cmd
                    self._relay.append((due, Command(bool(c["ACT"]), bool(c["GTO"]), c["POS"], c["SPE"], c["FOR"],
                                                     bool(c["ATR"]))))
                self._lock.notify()
            return "ack"
        if len(words) == 2 and words[0] == "GET" and words[1] in URCAP_VARS:
            s = self.plant.status()
            v = {"ACT": int(s.activated), "GTO": int(s.going), "STA": s.activation, "OBJ": s.object,
                 "FLT": s.controller_fault << 4 | s.fault, "PRE": s.position_request, "POS": s.position,
                 **{k: self._cmd[k] for k in ("ATR", "ARD", "FOR", "SPE")}}
            return f"{words[1]} {v[words[1]]}"
        return "?"

    def close(self) -> None:
        with self._lock:
            self._quit.set()
            self._lock.notify()
        self._relayer.join(1.0)
        self._server.shutdown()
        self._server.server_close()
