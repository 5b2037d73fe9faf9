"""Robotiq FT300 over serial in stream mode: the start command, 16-byte frames (0x20 0x4E, six
int16 little-endian, CRC16 over the first 14 bytes), resynchronisation after garbage, the 0xFF
stop burst, a reader thread with counters, and software zeroing."""

from __future__ import annotations

import struct
import time

import numpy as np

from .interfaces import Device, DeviceError, Wrench
from .stream import SampleBuffer, SerialReader

HEADER = b"\x20\x4e"
FRAME_LEN = 16
FORCE_SCALE, TORQUE_SCALE = 100.0, 1000.0  # counts per N and per N m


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
    pdu = bytes([slave, 0x10]) + struct.pack(">HHB", 410, 1, 2) + struct.pack(">H", 0x0200)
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


class FT300(Device):
    def __init__(self, port: str, *, baudrate: int = 19200, slave: int = 9, buffer: int = 4096):
        self.port, self.baudrate, self.slave = port, baudrate, slave
        self.name = f"FT300 on {port}"
        self.parser = FrameParser()
        self._buf = SampleBuffer(buffer)
        self._serial = None
        self._reader = SerialReader(self.name)
        self._zero = np.zeros(6)

    @property
    def overruns(self) -> int:
        return self._buf.overruns

    @property
    def frames_ok(self) -> int:
        return self.parser.frames_ok

    @property
    def frames_bad(self) -> int:
        return self.parser.frames_bad

    def connect(self) -> None:
        import serial

        try:
            self._serial = serial.Serial(self.port, self.baudrate, timeout=0.02)
        except serial.SerialException as e:
            raise DeviceError(f"{self.name}: cannot open the port ({e})") from e

    @property
    def connected(self) -> bool:
        return self._serial is not None

    def _stop_burst(self) -> None:
        """About 0.5 s of 0xFF takes the sensor out of stream mode (so a restart is clean)."""
        n = int(self.baudrate / 10 * 0.5)
        self._serial.write(b"\xff" * n)
        self._serial.flush()

    def start(self) -> None:
        self._require_connected()
        self._stop_burst()
        self._serial.reset_input_buffer()
        self._serial.write(start_command(self.slave))
        self._serial.flush()
        self._reader.start(self._serial, self._on_bytes)

    def stop(self) -> None:
        self._reader.stop()
        if self._serial is not None:
            self._stop_burst()

    def close(self) -> None:
        if self._serial is not None:
            self.stop()
            self._serial.close()
            self._serial = None

    def _on_bytes(self, chunk: bytes, t_host: float) -> None:
        for force, torque in self.parser.feed(chunk):
            self._buf.push(Wrench(t_host, force, torque))

    def read(self, timeout_s: float = 0.1) -> Wrench | None:
        """The oldest unread wrench less the software zero, or None after the timeout."""
        if self._reader.error is not None:
            raise DeviceError(f"{self.name}: the stream stopped ({self._reader.error})")
        if not self._reader.running:
            raise DeviceError(f"{self.name}: not streaming (call start() first)")
        w = self._buf.pop(timeout_s)
        if w is None:
            return None
        v = np.r_[w.force, w.torque] - self._zero
        return Wrench(w.t, tuple(map(float, v[:3])), tuple(map(float, v[3:])))

    def zero(self, samples: int = 20, timeout_s: float = 1.0) -> None:
        """Take the mean of the next samples as the software zero."""
        got = []
        self._zero = np.zeros(6)
        deadline = time.monotonic() + timeout_s
        while len(got) < samples and time.monotonic() < deadline:
            w = self.read(0.05)
            if w is not None:
                got.append(np.r_[w.force, w.torque])
        if not got:
            raise DeviceError(f"{self.name}: no samples to zero on within {timeout_s} s")
        self._zero = np.mean(got, axis=0)
