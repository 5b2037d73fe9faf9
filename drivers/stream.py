"""The time-stamped buffer a background reader thread fills and a consumer drains in order;
when it is full the oldest sample goes and is counted, so nothing is dropped silently: as an
overrun once the consumer reads past it, as a discard if the consumer drops what is pending
anyway (before a probe, whose tare must be current). A stream
that delivers no valid sample for longer than its stall limit raises ``StreamStalled``: silence
must never read as "no contact"."""

from __future__ import annotations

import collections
import threading

from .clock import SYSTEM_CLOCK, Clock
from .interfaces import SampleStream, StreamStalled, Tapped

DEFAULT_STALL_S = 0.1


class SampleBuffer:
    """A bounded FIFO. A sample dropped for want of room while nobody reads (a long capture or
    plan between probes, a loaded machine) is held against the next ``pop`` (an overrun: the
    consumer lost it) or the next ``clear`` (a discard: it would have gone with the rest)."""

    def __init__(self, capacity: int = 4096, clock: Clock = SYSTEM_CLOCK):
        self._buf: collections.deque = collections.deque()
        self._cap = capacity
        self._cond = threading.Condition()
        self._clock = clock
        self.overruns = 0  # dropped samples a consumer then read past
        self.dropped = 0  # dropped since the last pop or clear, not yet either

    def push(self, sample) -> None:
        with self._cond:
            if len(self._buf) >= self._cap:
                self._buf.popleft()
                self.dropped += 1
            self._buf.append(sample)
            self._cond.notify()

    def clear(self) -> int:
        """Drop every buffered sample; returns how many, with those dropped for want of room
        since the last pop (the caller counts them as discards)."""
        with self._cond:
            n = len(self._buf) + self.dropped
            self._buf.clear()
            self.dropped = 0
            return n

    def pop(self, timeout_s: float):
        """The oldest sample, waiting up to ``timeout_s``; None if none came."""
        with self._cond:
            if not self._buf:
                self._clock.wait_for(self._cond, lambda: bool(self._buf), timeout_s)
            if not self._buf:
                return None
            self.overruns, self.dropped = self.overruns + self.dropped, 0
            return self._buf.popleft()


def serial_chunks(port):
    """Whatever bytes a pyserial port has (at least one, or none after its read timeout)."""
    return lambda: port.read(port.in_waiting or 1)


def socket_chunks(sock):
    """Whatever bytes a socket (with a timeout) has; a closed peer is an error."""
    import socket

    def read() -> bytes:
        try:
            data = sock.recv(4096)
        except socket.timeout:
            return b""
        if not data:
            raise ConnectionError("closed by the peer")
        return data

    return read


def set_low_latency(port) -> str:
    """Ask the kernel for low-latency mode on a USB-serial port (an FTDI chip otherwise batches
    bytes for its 16 ms latency timer; ftdi_sio sets the timer to 1 ms). Returns what happened,
    for the lab check to show; a port without the ioctl (a pty, a CDC-ACM board) says so."""
    try:
        port.set_low_latency_mode(True)
    except (AttributeError, NotImplementedError, OSError, ValueError) as e:
        return f"not set ({e})"
    return "set"


def stamp_frames(frames: list, t_chunk: float, period_s: float) -> list[tuple[float, object]]:
    """Each of the frames that arrived in one chunk gets its own time: the last the chunk's, the
    ones before it one stream period earlier each (they were sent a period apart and waited in
    the adapter or the kernel together)."""
    n = len(frames)
    return [(t_chunk - (n - 1 - i) * period_s, f) for i, f in enumerate(frames)]


class BufferedStream(SampleStream, Tapped):
    """What the stream devices share about their buffer: overruns, deliberate discards, and the
    stall limit (``stall_s``) after which a silent stream raises."""

    _buf: SampleBuffer
    _clock: Clock = SYSTEM_CLOCK
    name: str
    discarded: int = 0
    stall_s: float = DEFAULT_STALL_S
    _last_valid: float = 0.0

    def _push(self, sample) -> None:
        self._last_valid = self._clock.monotonic()
        self._buf.push(sample)
        if self._taps:
            self._tap(sample)

    def _mark_alive(self) -> None:
        """The stall clock starts now (a stream that was just started has had no chance yet)."""
        self._last_valid = self._clock.monotonic()

    def _pop(self, timeout_s: float):
        """The oldest sample, waiting up to ``timeout_s``; None if none came, StreamStalled as
        soon as the reader has watched the port for longer than the stall limit since the last
        valid sample and seen none."""
        clock = self._clock
        deadline = clock.monotonic() + timeout_s
        while True:
            now = clock.monotonic()
            sample = self._buf.pop(max(0.0, min(deadline - now, self.stall_s)))
            if sample is not None:
                return sample
            r = self._reader
            silent = r.last_poll - max(self._last_valid, r.watched_since)
            if silent > self.stall_s:
                raise StreamStalled(f"{self.name}: no valid sample for {silent:.2f} s (stall limit {self.stall_s} s): "
                                    "the stream stalled")
            if clock.monotonic() >= deadline:
                return None

    @property
    def overruns(self) -> int:
        """Samples the consumer lost: dropped for want of room, then read past."""
        return self._buf.overruns

    def discard_pending(self) -> int:
        """Drop the samples buffered so far (before a probe, whose tare must be current);
        they are counted in ``discarded``."""
        n = self._buf.clear()
        self.discarded += n
        return n


class StreamReader:
    """The background loop of a byte stream: reads whatever bytes have arrived, stamps them with
    the clock and hands them to ``on_bytes``; a lost port or socket ends the loop and is kept in
    ``error`` for the consumer to report. On the system clock the loop is a thread; on a fake one
    it is a step the clock runs every read timeout (``clock.loop``).

    It also keeps when it last polled (``last_poll``) and since when it has polled without a
    break (``watched_since``): a gap between polls longer than ``FREEZE_S`` means this process was
    not running (a garbage collection, a loaded machine), and silence it did not watch is no
    evidence that the device went quiet."""

    FREEZE_S = 0.1  # several read timeouts

    def __init__(self, name: str, clock: Clock = SYSTEM_CLOCK):
        self.name = name
        self._clock = clock
        self._loop = None
        self._stop = threading.Event()
        self.error: Exception | None = None
        self.last_poll = self.watched_since = clock.monotonic()
        self.longest_gap = 0.0  # the longest time between two polls since ``take_longest_gap``

    def take_longest_gap(self) -> float:
        """The longest gap between two polls since the last call (s): how long this thread was
        kept from reading, by the GIL or the machine."""
        gap, self.longest_gap = self.longest_gap, 0.0
        return gap

    @property
    def running(self) -> bool:
        return self._loop is not None and self._loop.is_alive()

    def start(self, read_chunk, on_bytes) -> None:
        self._stop.clear()
        self.error = None
        self.last_poll = self.watched_since = self._clock.monotonic()
        self._loop = self._clock.loop(self.name, lambda: self._poll(read_chunk, on_bytes), self._stop, realtime=True)

    def stop(self) -> None:
        self._stop.set()
        if self._loop is not None:
            self._loop.join(1.0)
            self._loop = None

    def _poll(self, read_chunk, on_bytes) -> bool:
        """One read; False once the port is lost (the loop ends)."""
        try:
            chunk = read_chunk()
            now = self._clock.monotonic()
            self.longest_gap = max(self.longest_gap, now - self.last_poll)
            if now - self.last_poll > self.FREEZE_S:
                self.watched_since = now
            self.last_poll = now
            if chunk:
                on_bytes(chunk, now)
        except Exception as e:  # a lost port: the consumer raises it from read()
            self.error = e
            return False
        return True
