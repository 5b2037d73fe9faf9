"""Emulated sensor streams: the Arduino FSR firmware and the FT300 (serial stream mode, and the
URCap's ASCII socket), each writing exactly the bytes the device writes, at its rate, with the
values a ``source`` gives (constants, a scripted press, or the twin's contact forces).

Each models what its device does to a driver that gets it wrong: the Arduino resets when its port
is opened (silent for ``reset_s``, then sequence and clock from 0); the FT300, a Modbus RTU device,
frames a request by the silence around it, so a start command written straight after the 0xFF
stop burst is part of one garbled frame and is ignored. ``silent = True`` makes either stop
sending (a hung board, a sensor that lost power) for fault-injection tests."""

from __future__ import annotations

import os
import select
import socketserver
import threading
import time
from abc import ABC, abstractmethod
from typing import Callable

from ..clock import SYSTEM_CLOCK, Clock, FakeClock
from ..fsr import format_line
from ..ft300 import encode_frame, start_command, start_reply
from ..priority import device_thread
from .pty import PtyDevice


class _Paced(ABC):
    """A thread calling ``tick(t)`` at ``rate_hz`` on an absolute schedule, ``t`` the tick's
    scheduled time. A device's clock does not stop when this process is paused: ticks missed
    are made up at once (their bytes arrive late, together, as they would from a real device
    whose host was busy), unless the pause was longer than ``MAX_CATCH_UP_S``."""

    MAX_CATCH_UP_S = 1.0

    def __init__(self, rate_hz: float, name: str, clock: Clock = SYSTEM_CLOCK):
        self.rate_hz = rate_hz
        self.clock = clock
        self._quit = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def _start(self) -> None:
        """Tick from now on: a thread on the wall clock, the fake clock's schedule on a fake one."""
        if isinstance(self.clock, FakeClock):
            self.clock.every(1.0 / self.rate_hz, lambda: None if self._quit.is_set() else self.tick(self.clock.now))
        else:
            self._thread.start()

    def _run(self) -> None:
        device_thread()
        period = 1.0 / self.rate_hz
        nxt = time.monotonic()
        while not self._quit.is_set():
            self.tick(nxt)
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif -delay > self.MAX_CATCH_UP_S:
                nxt = time.monotonic()

    @abstractmethod
    def tick(self, t: float) -> None: ...

    def close(self) -> None:
        self._quit.set()
        if self._thread.is_alive():
            self._thread.join(1.0)


class ArduinoEmulator(_Paced):
    """The FSR sketch's line stream on a pty. ``source()`` gives the counts of the next sample;
    ``on_write(seq, counts, t)`` (optional) is told when each line has been written. Opening the
    port resets the board: ``reset_s`` of silence (an Uno's bootloader waits 1-2 s), then the
    sketch starts again at sequence 0 with ``millis()`` at 0. On a ``FakeClock`` it writes to a
    ``FakeSerialLine`` (``line``) instead of a pty, on the fake timeline."""

    def __init__(self, source: Callable[[], tuple[int, ...]] = lambda: (40, 40), rate_hz: float = 250.0,
                 on_write=None, reset_s: float = 1.5, clock: Clock = SYSTEM_CLOCK, line=None):
        super().__init__(rate_hz, "emulated Arduino FSR", clock)
        self.pty = line if line is not None else PtyDevice()
        self.port = self.pty.port
        self.source, self.on_write = source, on_write
        self.reset_s = reset_s
        self.seq = 0
        self.resets = 0
        self.silent = False
        self._t0 = clock.monotonic()
        self._start()

    def tick(self, t: float) -> None:
        if self.pty.was_opened():
            self.resets += 1
            self.seq, self._t0 = 0, t + self.reset_s
        if t < self._t0 or self.silent:
            return
        counts = self.source()
        # The sketch stamps a sample with millis() as it reads the ADC: the time these counts were
        # taken, not the tick's slot (a tick run late on a busy machine takes them late).
        millis = int((max(t, self.clock.monotonic()) - self._t0) * 1000) % 2 ** 32
        self.pty.write(format_line(self.seq, millis, counts))
        if self.on_write is not None:
            self.on_write(self.seq, counts, self.clock.monotonic())
        self.seq = (self.seq + 1) % 2 ** 32

    def close(self) -> None:
        super().close()
        self.pty.close()


class FT300Emulator(_Paced):
    """The FT300 on a pty: silent until a start command that stands alone between two silences of
    at least ``silence_s`` (the Modbus 3.5-character gap, with room for the pty's and threads'
    jitter), which it answers before the first frame; then 16-byte frames at 100 Hz until a run
    of 0xFF. ``garbage`` is written once before the next frame (line-noise tests);
    ``ignored_requests`` counts byte runs it could not read as a request."""

    def __init__(self, source: Callable[[], tuple] = lambda: ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), rate_hz: float = 100.0,
                 slave: int = 9, silence_s: float = 0.02):
        super().__init__(rate_hz, "emulated FT300")
        self.pty = PtyDevice()
        self.port = self.pty.port
        self.source = source
        self.silence_s = silence_s
        self.streaming = threading.Event()
        self.frames_sent = 0
        self.garbage = b""
        self.silent = False
        self.ignored_requests = 0
        self._start, self._reply = start_command(slave), start_reply(slave)
        self._write_lock = threading.Lock()
        self._listener = threading.Thread(target=self._listen, name="emulated FT300 input", daemon=True)
        self._listener.start()
        self._thread.start()

    def _listen(self) -> None:
        device_thread()
        frame, last = bytearray(), 0.0
        while not self._quit.is_set():  # asleep until bytes come or a pending request's silence ends
            wait = max(0.0, last + self.silence_s - time.monotonic()) if frame else 0.1
            ready, _, _ = select.select([self.pty.master], [], [], wait)
            now = time.monotonic()
            if frame and now - last >= self.silence_s:
                self._request(bytes(frame))
                frame.clear()
            if not ready:
                continue
            try:
                data = os.read(self.pty.master, 4096)
            except (BlockingIOError, OSError):
                continue
            frame += data
            last = now
            if self.streaming.is_set() and b"\xff" * 16 in frame:  # the stop burst, seen as it comes
                self.streaming.clear()

    def _request(self, frame: bytes) -> None:
        if frame == self._start:
            with self._write_lock:
                self.pty.write(self._reply)
                self.streaming.set()
        elif frame.strip(b"\xff"):
            self.ignored_requests += 1

    def tick(self, t: float) -> None:
        if self.streaming.is_set() and not self.silent:
            with self._write_lock:
                self.pty.write(self.garbage + encode_frame(*self.source()))
            self.garbage = b""
            self.frames_sent += 1

    def close(self) -> None:
        super().close()
        self._listener.join(1.0)
        self.pty.close()


def ascii_frame(force, torque) -> bytes:
    return ("( " + " , ".join(f"{v:.3f}" for v in (*force, *torque)) + " )").encode()


class FT300SocketEmulator:
    """The URCap's TCP 63351: every client gets the ASCII frames at ``rate_hz``."""

    def __init__(self, source: Callable[[], tuple] = lambda: ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                 rate_hz: float = 100.0, port: int = 0):
        outer = self
        self.source = source

        class Handler(socketserver.BaseRequestHandler):
            def handle(self):
                period = 1.0 / rate_hz
                while not outer._quit.is_set():
                    try:
                        self.request.sendall(ascii_frame(*outer.source()))
                    except OSError:
                        return
                    time.sleep(period)

        self._quit = threading.Event()
        self._server = socketserver.ThreadingTCPServer(("127.0.0.1", port), Handler)
        self._server.daemon_threads = True
        self.host, self.port = self._server.server_address
        threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05}, name="emulated FT300 URCap",
                         daemon=True).start()  # a quick close

    def close(self) -> None:
        self._quit.set()
        self._server.shutdown()
        self._server.server_close()
