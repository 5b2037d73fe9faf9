"""A null-modem cable between two pseudo-terminals: a driver opens one end by its path, an
emulated device the other (pymodbus's serial server needs a path, not a pty master fd)."""

from __future__ import annotations

import os
import select
import threading
import tty
from typing import Callable


class NullModem:
    """Copies bytes both ways between ``port_a`` and ``port_b``; ``tamper_b_to_a`` may rewrite
    each chunk sent from b to a (to inject line noise into a device's replies)."""

    def __init__(self, tamper_b_to_a: Callable[[bytes], bytes] | None = None):
        self._fds = []
        self.port_a, self._ma = self._open()
        self.port_b, self._mb = self._open()
        self.tamper_b_to_a = tamper_b_to_a
        self._quit = threading.Event()
        self._t = threading.Thread(target=self._run, name="null modem", daemon=True)
        self._t.start()

    def _open(self) -> tuple[str, int]:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline: bytes pass unchanged
        self._fds += [master, slave]
        return os.ttyname(slave), master

    def _run(self) -> None:
        while not self._quit.is_set():
            ready, _, _ = select.select([self._ma, self._mb], [], [], 0.05)
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except OSError:  # the other end closed its port for a moment
                    continue
                if fd == self._mb:
                    if self.tamper_b_to_a is not None:
                        data = self.tamper_b_to_a(data)
                    os.write(self._ma, data)
                else:
                    os.write(self._mb, data)

    def close(self) -> None:
        self._quit.set()
        self._t.join(1.0)
        for fd in self._fds:
            os.close(fd)
        self._fds = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class PtyDevice:
    """One pty: a driver opens ``port``; the emulator reads and writes the master fd."""

    def __init__(self):
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)

    def write(self, data: bytes) -> None:
        os.write(self.master, data)

    def read_available(self) -> bytes:
        ready, _, _ = select.select([self.master], [], [], 0)
        return os.read(self.master, 4096) if ready else b""

    def close(self) -> None:
        os.close(self.master)
        os.close(self._slave)
