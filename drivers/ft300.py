"""Robotiq FT300 over serial in stream mode: the start command, 16-byte frames (0x20 0x4E, six
int16 little-endian, CRC16 over the first 14 bytes), resynchronisation after garbage, the 0xFF
stop burst, a reader thread with counters, and software zeroing; and the URCap variant that
reads the controller's ASCII stream on TCP 63351."""

from __future__ import annotations

import math
import re
import socket
import struct

import numpy as np

from .clock import SYSTEM_CLOCK, Clock
from .interfaces import Device, DeviceError, Wrench
from .stream import (DEFAULT_STALL_S, BufferedStream, SampleBuffer, StreamReader, serial_chunks, set_low_latency,
                     socket_chunks, stamp_frames)

HEADER = b"\x20\x4e"
FRAME_LEN = 16
FORCE_SCALE, TORQUE_SCALE = 100.0, 1000.0  # counts per N and per N m
STREAM_PERIOD_S = 0.01  # 100 Hz
START_REGISTER, START_VALUE = 410, 0x0200


def crc16(data: bytes) -> int:
    """Modbus CRC16 (init 0xFFFF, poly 0xA001), written out: eight lines, and the stream frames
    are not Modbus frames a Modbus library would parse."""
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def start_command(slave: int = 9) -> bytes:
    """FC16: write 0x0200 to register 410, which starts the 100 Hz stream."""
    pdu = bytes([slave, 0x10]) + struct.pack(">HHB", START_REGISTER, 1, 2) + struct.pack(">H", START_VALUE)
    return pdu + struct.pack("<H", crc16(pdu))


def start_reply(slave: int = 9) -> bytes:
    """The sensor's Modbus answer to the start command (FC16 echoes address and count), sent
    before the first stream frame."""
    pdu = bytes([slave, 0x10]) + struct.pack(">HH", START_REGISTER, 1)
    return pdu + struct.pack("<H", crc16(pdu))


def encode_frame(force, torque) -> bytes:
    vals = [int(round(f * FORCE_SCALE)) for f in force] + [int(round(t * TORQUE_SCALE)) for t in torque]
    body = HEADER + struct.pack("<6h", *vals)
    return body + struct.pack("<H", crc16(body))


def decode_frame(frame: bytes) -> tuple[tuple[float, ...], tuple[float, ...]]:
    if len(frame) != FRAME_LEN or frame[:2] != HEADER:
        raise ValueError("not a 16-byte 0x20 0x4E frame")
    if struct.unpack("<H", frame[14:])[0] != crc16(frame[:14]):
        raise ValueError("CRC mismatch")
    v = struct.unpack("<6h", frame[2:14])
    return tuple(x / FORCE_SCALE for x in v[:3]), tuple(x / TORQUE_SCALE for x in v[3:])


class FrameParser:
    """Feeds bytes, yields good frames; after garbage it slides to the next valid header."""

    def __init__(self):
        self.buf = bytearray()
        self.frames_ok = self.frames_bad = 0

    def feed(self, data: bytes):
        self.buf += data
        out = []
        while True:
            i = self.buf.find(HEADER)
            if i < 0:
                if len(self.buf) > 1:
                    self.frames_bad += 1 if len(self.buf) >= FRAME_LEN else 0
                    del self.buf[:-1]  # keep a possible half header
                return out
            if i > 0:
                del self.buf[:i]
            if len(self.buf) < FRAME_LEN:
                return out
            try:
                out.append(decode_frame(bytes(self.buf[:FRAME_LEN])))
                self.frames_ok += 1
                del self.buf[:FRAME_LEN]
            except ValueError:
                self.frames_bad += 1
                del self.buf[:1]  # a false header: resynchronise one byte on


class _WrenchStream(BufferedStream, Device):
    """The buffer, reader thread, software zero and ``read`` shared by the serial and socket variants."""

    def __init__(self, name: str, parser, buffer: int, stall_s: float, clock: Clock = SYSTEM_CLOCK):
        self.name = name
        self.parser = parser
        self.stall_s = stall_s
        self._clock = clock
        self._buf = SampleBuffer(buffer, clock)
        self._reader = StreamReader(name, clock)
        self._zero = np.zeros(6)

    @property
    def frames_ok(self) -> int:
        return self.parser.frames_ok

    @property
    def frames_bad(self) -> int:
        return self.parser.frames_bad

    def _on_bytes(self, chunk: bytes, t_host: float) -> None:
        for t, (force, torque) in stamp_frames(self.parser.feed(chunk), t_host, STREAM_PERIOD_S):
            self._push(Wrench(t, force, torque))

    def _start_reader(self, read_chunk) -> None:
        self._mark_alive()
        self._reader.start(read_chunk, self._on_bytes)

    def read(self, timeout_s: float = 0.1) -> Wrench | None:
        """The oldest unread wrench less the software zero, or None after the timeout;
        ``StreamStalled`` once the stream has been silent for longer than ``stall_s``."""
        if self._reader.error is not None:
            raise DeviceError(f"{self.name}: the stream stopped ({self._reader.error})")
        if not self._reader.running:
            raise DeviceError(f"{self.name}: not streaming (call start() first)")
        w = self._pop(timeout_s)
        if w is None:
            return None
        v = np.r_[w.force, w.torque] - self._zero
        return Wrench(w.t, tuple(map(float, v[:3])), tuple(map(float, v[3:])))

    def zero(self, samples: int = 20, timeout_s: float = 1.0) -> None:
        """Take the mean of the next samples as the software zero."""
        got = []
        self._zero = np.zeros(6)
        deadline = self._clock.monotonic() + timeout_s
        while len(got) < samples and self._clock.monotonic() < deadline:
            w = self.read(0.05)
            if w is not None:
                got.append(np.r_[w.force, w.torque])
        if not got:
            raise DeviceError(f"{self.name}: no samples to zero on within {timeout_s} s")
        self._zero = np.mean(got, axis=0)


class FT300(_WrenchStream):
    """The sensor in stream mode. ``start()`` takes it out of any stream it was left in (about
    0.5 s of 0xFF), leaves ``silence_s`` of quiet on the line (a Modbus frame needs 3.5
    characters of silence before it, and the USB adapter's FIFO still holds the tail of the
    burst when ``flush()`` returns; peer drivers sleep 0.1 s), sends the start command and
    checks the sensor's answer to it."""

    def __init__(self, port: str, *, baudrate: int = 19200, slave: int = 9, buffer: int = 4096,
                 stall_s: float = DEFAULT_STALL_S, silence_s: float = 0.15, reply_timeout_s: float = 0.5,
                 clock: Clock = SYSTEM_CLOCK, open_port=None):
        super().__init__(f"FT300 on {port}", FrameParser(), buffer, stall_s, clock)
        self._open_port = open_port  # pyserial's Serial unless given another
        self.port, self.baudrate, self.slave = port, baudrate, slave
        self.silence_s, self.reply_timeout_s = silence_s, reply_timeout_s
        self.low_latency = "not tried"
        self._serial = None

    def connect(self) -> None:
        import serial

        try:
            self._serial = (self._open_port or serial.Serial)(self.port, self.baudrate, timeout=0.02)
        except (serial.SerialException, OSError) as e:
            raise DeviceError(f"{self.name}: cannot open the port ({e})") from e
        self.low_latency = set_low_latency(self._serial)

    @property
    def connected(self) -> bool:
        return self._serial is not None

    def _stop_burst(self) -> None:
        """About 0.5 s of 0xFF takes the sensor out of stream mode (so a restart is clean)."""
        n = int(self.baudrate / 10 * 0.5)
        self._serial.write(b"\xff" * n)
        self._serial.flush()

    def start(self) -> None:
        """Start the stream; a second call while it runs does nothing (one reader only)."""
        self._require_connected()
        if self._reader.running:
            return
        self._stop_burst()
        self._clock.sleep(self.silence_s)
        self._serial.reset_input_buffer()
        self._serial.write(start_command(self.slave))
        self._serial.flush()
        want, got = start_reply(self.slave), b""
        deadline = self._clock.monotonic() + self.reply_timeout_s
        while want not in got:
            past = self._clock.monotonic() >= deadline
            waiting = self._serial.in_waiting
            if waiting or not past:  # past the deadline, what waits is still read: a host that
                got += self._serial.read(max(1, waiting))  # woke late finds the answer there
            if past:
                break
        if want not in got:
            raise DeviceError(f"{self.name}: no answer to the start command within {self.reply_timeout_s} s "
                              f"(got {got[:24].hex(' ') or 'nothing'}): check the wiring, the baud rate "
                              f"{self.baudrate} and slave {self.slave}")
        self.parser.feed(got[got.index(want) + len(want):])
        self._start_reader(serial_chunks(self._serial))

    def stop(self) -> None:
        self._reader.stop()
        if self._serial is not None:
            self._stop_burst()

    def close(self) -> None:
        if self._serial is not None:
            self.stop()
            self._serial.close()
            self._serial = None


_ASCII_FRAME = re.compile(rb"\(([^()]*)\)")


class AsciiFrameParser:
    """The URCap's ``( Fx , Fy , Fz , Mx , My , Mz )`` frames (N, N m); anything else is counted bad."""

    def __init__(self):
        self.buf = b""
        self.frames_ok = self.frames_bad = 0

    def feed(self, data: bytes):
        self.buf += data
        out = []
        end = 0
        for m in _ASCII_FRAME.finditer(self.buf):
            if self.buf[end:m.start()].strip(b" \r\n"):
                self.frames_bad += 1  # bytes between frames
            end = m.end()
            try:
                v = [float(x) for x in m.group(1).split(b",")]
                if len(v) != 6 or not all(math.isfinite(x) for x in v):
                    raise ValueError
            except ValueError:
                self.frames_bad += 1
                continue
            self.frames_ok += 1
            out.append((tuple(v[:3]), tuple(v[3:])))
        self.buf = self.buf[end:]
        if len(self.buf) > 256:  # no closing parenthesis in sight: keep only a frame that may be starting
            self.frames_bad += 1
            k = self.buf.rfind(b"(")
            self.buf = self.buf[k:] if k > 0 else b""
        return out


class FT300Socket(_WrenchStream):
    """The FT300 through Robotiq's URCap on the UR controller, which streams ASCII frames on TCP 63351."""

    def __init__(self, host: str, port: int = 63351, *, buffer: int = 4096, timeout_s: float = 2.0,
                 stall_s: float = DEFAULT_STALL_S):
        super().__init__(f"FT300 (URCap) at {host}:{port}", AsciiFrameParser(), buffer, stall_s)
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self._sock = None

    def connect(self) -> None:
        try:
            self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        except OSError as e:
            raise DeviceError(f"{self.name}: cannot connect ({e})") from e
        self._sock.settimeout(0.05)

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def start(self) -> None:
        self._require_connected()
        if not self._reader.running:
            self._start_reader(socket_chunks(self._sock))

    def stop(self) -> None:
        self._reader.stop()

    def close(self) -> None:
        self.stop()
        if self._sock is not None:
            self._sock.close()
            self._sock = None
