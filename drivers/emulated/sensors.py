"""Emulated sensor streams: the Arduino FSR firmware and the FT300 (serial stream mode, and the
URCap's ASCII socket), each writing exactly the bytes the device writes, at its rate, with the
values a ``source`` gives (constants, a scripted press, or the twin's contact forces)."""

from __future__ import annotations

import socketserver
from abc import ABC, abstractmethod
import threading
import time
from typing import Callable

from ..fsr import format_line
from ..ft300 import encode_frame, start_command
from .pty import PtyDevice


class _Paced(ABC):
    """A thread calling ``tick`` at ``rate_hz`` on an absolute schedule (no drift)."""

    def __init__(self, rate_hz: float, name: str):
        self.rate_hz = rate_hz
        self._quit = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        nxt = time.monotonic()
        while not self._quit.is_set():
            self.tick()
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                nxt = time.monotonic()  # fell behind: carry on from now

    @abstractmethod
    def tick(self) -> None: ...

    def close(self) -> None:
        self._quit.set()
        self._thread.join(1.0)


class ArduinoEmulator(_Paced):
    """The FSR sketch's line stream on a pty. ``source()`` gives the counts of the next sample;
    ``on_write(seq, counts, t)`` (optional) is told when each line has been written."""

    def __init__(self, source: Callable[[], tuple[int, ...]] = lambda: (40, 40), rate_hz: float = 250.0,
                 on_write=None):
        super().__init__(rate_hz, "emulated Arduino FSR")
        self.pty = PtyDevice()
        self.port = self.pty.port
        self.source, self.on_write = source, on_write
        self.seq = 0
        self._t0 = time.monotonic()
        self._thread.start()

    def tick(self) -> None:
        counts = self.source()
        millis = int((time.monotonic() - self._t0) * 1000) % 2 ** 32
        self.pty.write(format_line(self.seq, millis, counts))
        if self.on_write is not None:
            self.on_write(self.seq, counts, time.monotonic())
        self.seq = (self.seq + 1) % 2 ** 32

    def close(self) -> None:
        super().close()
        self.pty.close()


class FT300Emulator(_Paced):
    """The FT300 on a pty: silent until the start command, then 16-byte frames at 100 Hz until a
    burst of 0xFF. ``garbage`` is written once before the next frame (line-noise tests)."""

    def __init__(self, source: Callable[[], tuple] = lambda: ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), rate_hz: float = 100.0,
                 slave: int = 9):
        super().__init__(rate_hz, "emulated FT300")
        self.pty = PtyDevice()
        self.port = self.pty.port
        self.source = source
        self.streaming = threading.Event()
        self.frames_sent = 0
        self.garbage = b""
        self._start, self._got = start_command(slave), b""
        self._thread.start()

    def tick(self) -> None:
        self._got = (self._got + self.pty.read_available())[-64:]
        if self._start in self._got:
            self.streaming.set()
            self._got = b""
        if b"\xff" * 16 in self._got:
            self.streaming.clear()
            self._got = b""
        if self.streaming.is_set():
            self.pty.write(self.garbage + encode_frame(*self.source()))
            self.garbage = b""
            self.frames_sent += 1

    def close(self) -> None:
        super().close()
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
        threading.Thread(target=self._server.serve_forever, name="emulated FT300 URCap", daemon=True).start()

    def close(self) -> None:
        self._quit.set()
        self._server.shutdown()
        self._server.server_close()
