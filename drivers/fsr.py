"""The Arduino FSR stream (``drivers/firmware/fsr_stream``): a line parser and a serial reader
with its own thread, a time-stamped buffer, and counters for bad lines, sequence gaps and
buffer overruns (nothing is dropped silently)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


from .clock import SYSTEM_CLOCK, Clock
from .interfaces import Device, DeviceError, FSRSample
from .stream import DEFAULT_STALL_S, BufferedStream, SampleBuffer, StreamReader, serial_chunks, set_low_latency

MAX_COUNT = 1023
_SEQ_MOD = 2 ** 32  # the firmware's unsigned long sequence counter


@dataclass(frozen=True)
class FSRLine:
    seq: int
    millis: int
    counts: tuple[int, ...]


def checksum(body: bytes) -> int:
    x = 0
    for b in body:
        x ^= b
    return x


def format_line(seq: int, millis: int, counts) -> bytes:
    """A line exactly as the firmware writes it (used by the emulator and the tests)."""
    body = f"FSR,{seq},{millis}," + ",".join(str(c) for c in counts)
    return f"${body}*{checksum(body.encode()):02X}\r\n".encode()


def parse_line(raw: bytes) -> FSRLine:
    """Parse one line (with or without its CR LF); ValueError names what is wrong."""
    line = raw.rstrip(b"\r\n")
    if not line.startswith(b"$FSR,"):
        raise ValueError("does not start with $FSR,")
    star = line.rfind(b"*")
    if star < 0 or len(line) - star != 3:
        raise ValueError("no *XX checksum at the end")
    body = line[1:star]
    try:
        want = int(line[star + 1:], 16)
    except ValueError:
        raise ValueError("checksum is not two hex digits") from None
    if checksum(body) != want:
        raise ValueError(f"checksum mismatch (line says {want:02X}, bytes give {checksum(body):02X})")
    fields = body.split(b",")[1:]
    if len(fields) < 3:
        raise ValueError("needs seq, millis and at least one channel")
    if not all(f.isdigit() for f in fields):
        raise ValueError("a field is not a non-negative integer")
    seq, millis, *counts = (int(f) for f in fields)
    if seq >= _SEQ_MOD or any(c > MAX_COUNT for c in counts):
        raise ValueError(f"seq or a count out of range (counts 0..{MAX_COUNT})")
    return FSRLine(seq, millis, tuple(counts))


class BoardClock:
    """When the board sampled each line, on this host's clock, from the board's own: its
    ``millis()`` plus the smallest host-minus-board offset of the last ``window_s`` (the least
    delayed line's: the USB link and the reader add delay, never take it away). A line this host
    read late, in a burst after a busy moment, keeps the time the board took it: a late line put
    the contact where the arm had got to when it was read (17 mm on in the virtual lab). The
    window follows the board's clock drift (an Uno's resonator: up to 0.5 %, 10 ms in 2 s)."""

    def __init__(self, window_s: float = 2.0):
        self.window_s = window_s
        self._low: deque = deque()  # (t_device, offset), offsets increasing: the window's minimum first

    def reset(self) -> None:
        """The board restarted (its clock from 0)."""
        self._low.clear()

    def host_time(self, t_device: float, t_host: float) -> float:
        offset, low = t_host - t_device, self._low
        while low and low[-1][1] >= offset:
            low.pop()
        low.append((t_device, offset))
        while low[0][0] < t_device - self.window_s:
            low.popleft()
        return t_device + low[0][1]


class ArduinoFSR(BufferedStream, Device):
    """``read(timeout_s)`` returns the oldest buffered sample, or None after the timeout; a
    stream silent for longer than ``stall_s`` raises ``StreamStalled``.

    Opening the port resets an Uno or Nano (DTR): the board is silent for 1-2 s, then starts
    again at sequence 0 with its clock at 0. ``connect()`` waits up to ``boot_timeout_s`` for a
    steady stream (``settle_s`` of the board's own clock without a gap); a restart later in the
    stream is counted in ``resets``, not as a gap."""

    def __init__(self, port: str, *, baudrate: int = 115200, channels: int = 2, buffer: int = 4096,
                 stall_s: float = DEFAULT_STALL_S, boot_timeout_s: float = 3.0, settle_s: float = 0.25,
                 clock: Clock = SYSTEM_CLOCK, open_port=None):
        self.port, self.baudrate, self.channels = port, baudrate, channels
        self.stall_s, self.boot_timeout_s, self.settle_s = stall_s, boot_timeout_s, settle_s
        self.name = f"Arduino FSR on {port}"
        self._clock, self._open_port = clock, open_port  # pyserial's Serial unless given another
        self._buf = SampleBuffer(buffer, clock)
        self._serial = None
        self._reader = StreamReader(self.name, clock)
        self._pending = b""
        self.lines_ok = self.lines_bad = self.seq_gaps = self.resets = self._steady_ms = 0
        self.low_latency = "not tried"
        self._last: FSRLine | None = None
        self._board_clock = BoardClock()

    def connect(self) -> None:
        import serial

        try:
            self._serial = (self._open_port or serial.Serial)(self.port, self.baudrate, timeout=0.02)
        except (serial.SerialException, OSError) as e:
            raise DeviceError(f"{self.name}: cannot open the port ({e})") from e
        self.low_latency = set_low_latency(self._serial)
        self._serial.reset_input_buffer()
        self._pending, self._last = b"", None
        self._board_clock.reset()
        self.lines_ok = self.lines_bad = 0
        self._steady_ms = 0  # how long, on the board's clock, the lines have come without a break
        self._reader.start(serial_chunks(self._serial), self._on_bytes)
        self._mark_alive()
        self._wait_until_live()

    def _wait_until_live(self) -> None:
        """Return once consecutive lines have spanned ``settle_s`` of the board's clock without
        a stall-length gap in it. The first valid line alone proves nothing: lines the sketch
        wrote just before the open reset it can still be in the USB and tty buffers after the
        flush, and then the board is silent while it boots (its clock starts again at 0). The
        board's clock, not this host's, says whether the stream is steady: a busy host that reads
        the lines late and in bursts has not seen the board pause. The samples seen until then
        are discarded."""
        clock = self._clock
        deadline = clock.monotonic() + self.boot_timeout_s
        while self._steady_ms < 1000 * self.settle_s:
            if clock.monotonic() > deadline:
                break
            clock.sleep(0.01)
        else:
            self.discard_pending()
            return
        bad, ok = self.lines_bad, self.lines_ok
        self.close()
        if ok:
            why = f": {ok} valid lines came, but not as a steady stream"
        elif bad:
            why = f"; {bad} lines failed to parse (is the baud rate {self.baudrate}?)"
        else:
            why = " (the board resets when the port opens and should talk within 2 s: is the fsr_stream sketch flashed?)"
        raise DeviceError(f"{self.name}: no steady stream of valid lines within {self.boot_timeout_s} s of opening "
                          f"the port{why}")

    @property
    def connected(self) -> bool:
        return self._reader.running

    def close(self) -> None:
        self._reader.stop()
        if self._serial is not None:
            self._serial.close()
            self._serial = None

    def _on_bytes(self, chunk: bytes, t_host: float) -> None:
        *lines, self._pending = (self._pending + chunk).split(b"\n")
        if len(self._pending) > 256:  # garbage without a newline: resynchronise
            self.lines_bad += 1
            self._pending = b""
        for raw in lines:
            self._accept(raw, t_host)

    def _accept(self, raw: bytes, t_host: float) -> None:
        start = raw.rfind(b"$")  # garbage before a line's start is skipped
        try:
            if start < 0:
                raise ValueError("no $")
            line = parse_line(raw[start:])
            if len(line.counts) != self.channels:
                raise ValueError(f"{len(line.counts)} channels, expected {self.channels}")
        except ValueError:
            if raw.strip():
                self.lines_bad += 1
            return
        last = self._last
        steady = False
        if last is not None:
            if line.seq <= last.seq and line.millis < last.millis:
                self.resets += 1  # the board restarted (sequence and clock from 0), not a gap
                self._board_clock.reset()
            else:
                gap = (line.seq - last.seq - 1) % _SEQ_MOD
                self.seq_gaps += gap if gap < _SEQ_MOD // 2 else 0
                steady = gap == 0 and 0 <= line.millis - last.millis <= 1000 * self.stall_s
        self._steady_ms = self._steady_ms + line.millis - last.millis if steady else 0
        self._last = line
        self.lines_ok += 1
        t_device = line.millis / 1000.0
        self._push(FSRSample(line.seq, t_device, t_host, line.counts, self._board_clock.host_time(t_device, t_host)))

    def read(self, timeout_s: float = 0.1) -> FSRSample | None:
        self._require_connected_or_error()
        return self._pop(timeout_s)

    def _require_connected_or_error(self) -> None:
        if self._reader.error is not None:
            raise DeviceError(f"{self.name}: the stream stopped ({self._reader.error})")
        self._require_connected()
