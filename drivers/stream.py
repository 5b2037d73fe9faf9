"""The time-stamped buffer a background reader thread fills and a consumer drains in order;
when it is full the oldest sample goes and is counted, so nothing is dropped silently."""

from __future__ import annotations

import collections
import threading
import time


class SampleBuffer:
    def __init__(self, capacity: int = 4096):
        self._buf: collections.deque = collections.deque()
        self._cap = capacity
        self._cond = threading.Condition()
        self.overruns = 0

    def push(self, sample) -> None:
        with self._cond:
            if len(self._buf) >= self._cap:
                self._buf.popleft()
                self.overruns += 1
            self._buf.append(sample)
            self._cond.notify()

    def clear(self) -> int:
        """Drop every buffered sample; returns how many (the caller counts them)."""
        with self._cond:
            n = len(self._buf)
            self._buf.clear()
            return n

    def pop(self, timeout_s: float):
        """The oldest sample, waiting up to ``timeout_s``; None if none came."""
        with self._cond:
            if not self._buf:
                self._cond.wait(timeout_s)
            return self._buf.popleft() if self._buf else None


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


class BufferedStream:
    """What the stream devices share about their buffer: overruns and deliberate discards."""

    _buf: SampleBuffer
    discarded: int = 0

    @property
    def overruns(self) -> int:
        return self._buf.overruns

    def discard_pending(self) -> int:
        """Drop the samples buffered so far (before a probe, whose tare must be current);
        they are counted in ``discarded``."""
        n = self._buf.clear()
        self.discarded += n
        return n


class StreamReader:
    """The background thread of a byte stream: reads whatever bytes have arrived, stamps them
    with the host's monotonic clock and hands them to ``on_bytes``; a lost port or socket ends the
    thread and is kept in ``error`` for the consumer to report."""

    def __init__(self, name: str):
        self.name = name
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: Exception | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, read_chunk, on_bytes) -> None:
        self._stop.clear()
        self.error = None
        self._thread = threading.Thread(target=self._run, args=(read_chunk, on_bytes), name=self.name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None

    def _run(self, read_chunk, on_bytes) -> None:
        try:
            while not self._stop.is_set():
                chunk = read_chunk()
                if chunk:
                    on_bytes(chunk, time.monotonic())
        except Exception as e:  # a lost port: the consumer raises it from read()
            self.error = e
