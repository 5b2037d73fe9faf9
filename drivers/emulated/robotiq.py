"""An emulated 2F-140: a plant that reacts like the gripper (activation stroke, motion at the
commanded speed, stopping on an object, faults), behind a pymodbus RTU server holding the
register map on a pty, or behind the URCap's ASCII socket."""

from __future__ import annotations

import asyncio
import socketserver
import threading
import time

from ..robotiq import (COMMAND_REGISTER, SOCKET_VARS, SPEED_RANGE, STATUS_REGISTER, Command, GripperCalibration, Status,
                       decode_command, encode_status)
from .pty import NullModem


class KinematicGripper:
    """Fingers as one position (counts) moving at the commanded speed in wall time. ``object_width_m``
    places an object between the fingers that stops them closing; ``fault`` forces a gFLT code."""

    def __init__(self, calibration: GripperCalibration | None = None, activation_s: float = 0.2,
                 speed_scale: float = 1.0, clock=time.monotonic):
        self.unit = calibration or GripperCalibration(3, 228)  # a real unit does not span 0..255
        self.activation_s, self.speed_scale, self.clock = activation_s, speed_scale, clock
        self.object_width_m: float | None = None
        self.fault = 0
        self._lock = threading.Lock()
        self._cmd = Command(False, False, 0, 0, 0)
        self._pos = float(self.unit.open_counts)
        self._sta, self._act_done_t = 0, None
        self._obj = 0
        self._t = clock()

    def command(self, c: Command) -> None:
        with self._lock:
            self._advance()
            if c.act and not self._cmd.act:
                self._sta, self._act_done_t, self.fault = 1, self.clock() + self.activation_s, 0
            if not c.act:
                self._sta, self._act_done_t = 0, None
            if c.go and self._sta != 3:
                self.fault = 0x07 if not c.act else 0x05
            self._cmd = c
            self._obj = 0

    def _advance(self) -> None:
        now = self.clock()
        dt, self._t = now - self._t, now
        if self._sta == 1 and now >= self._act_done_t:
            self._sta, self._pos = 3, float(self.unit.open_counts)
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

    def status(self) -> Status:
        with self._lock:
            self._advance()
            c = self._cmd
            pos = int(round(min(max(self._pos, 0), 255)))
            return Status(self._sta == 3 and c.act, c.go, self._sta, self._obj if c.go else 0, self.fault,
                          c.position, pos, 30 if self._obj == 2 else 0)


class ModbusGripperServer:
    """pymodbus's RTU server on one end of a null modem, slave 9, the gripper's register map:
    FC16 at 0x03E8 commands the plant, FC04 at 0x07D0 reads its status. Drivers open ``port``."""

    def __init__(self, plant=None, *, slave_id: int = 9, baudrate: int = 115200, tamper=None):
        from pymodbus.simulator import SimData, SimDevice
        from pymodbus.simulator.simutils import DataType

        self.plant = plant or KinematicGripper()
        self.modem = NullModem(tamper_b_to_a=tamper)
        self.port = self.modem.port_a
        bits = [SimData(0, count=1, values=False, datatype=DataType.BITS)]
        regs = ([SimData(COMMAND_REGISTER, count=3, values=0, datatype=DataType.REGISTERS)],
                [SimData(STATUS_REGISTER, count=3, values=0, datatype=DataType.REGISTERS)])
        self._device = SimDevice(slave_id, simdata=(bits, list(bits), *regs), action=self._action)
        self._baud = baudrate
        self._loop = asyncio.new_event_loop()
        self._server = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="emulated gripper", daemon=True)
        self._thread.start()
        if not self._ready.wait(5.0):
            raise RuntimeError("emulated gripper: the Modbus server did not start")

    async def _action(self, fc, start, address, count, registers, values):
        if fc == 16 and address == COMMAND_REGISTER and values and len(values) == 3:
            self.plant.command(decode_command(values))
        elif fc == 4:
            status = encode_status(self.plant.status())
            for i in range(count):
                registers[address - start + i] = status[address - STATUS_REGISTER + i]
        return None

    def _run(self) -> None:
        from pymodbus.framer import FramerType
        from pymodbus.server import ModbusSerialServer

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


class URCapGripperServer:
    """The URCap's gripper socket (ASCII ``SET``/``GET`` lines) on localhost; ``port`` is the one bound."""

    def __init__(self, plant=None, port: int = 0):
        self.plant = plant or KinematicGripper()
        outer = self

        class Handler(socketserver.StreamRequestHandler):
            def handle(self):
                for raw in self.rfile:
                    self.wfile.write((outer.reply(raw.decode(errors="replace").strip()) + "\n").encode())

        self._server = socketserver.ThreadingTCPServer(("127.0.0.1", port), Handler)
        self._server.daemon_threads = True
        self.host, self.port = self._server.server_address
        self._thread = threading.Thread(target=self._server.serve_forever, name="emulated URCap gripper", daemon=True)
        self._thread.start()
        self._cmd = {"ACT": 0, "GTO": 0, "POS": 0, "SPE": 0, "FOR": 0}

    def reply(self, line: str) -> str:
        words = line.split()
        if len(words) >= 3 and words[0] == "SET" and len(words) % 2 == 1:
            pairs = dict(zip(words[1::2], words[2::2]))
            if not all(k in self._cmd and v.isdigit() for k, v in pairs.items()):
                return "?"
            self._cmd.update({k: int(v) for k, v in pairs.items()})
            c = self._cmd
            self.plant.command(Command(bool(c["ACT"]), bool(c["GTO"]), c["POS"], c["SPE"], c["FOR"]))
            return "ack"
        if len(words) == 2 and words[0] == "GET" and words[1] in SOCKET_VARS:
            s = self.plant.status()
            v = {"ACT": int(s.activated), "GTO": int(s.going), "STA": s.activation, "OBJ": s.object, "FLT": s.fault,
                 "PRE": s.position_request, "POS": s.position, "COU": s.current}
            return f"{words[1]} {v[words[1]]}"
        return "?"

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
