"""A null-modem cable between two pseudo-terminals: a driver opens one end by its path, an
emulated device the other (pymodbus's serial server needs a path, not a pty master fd)."""

from __future__ import annotations

import os
import select
import termios
import threading
import tty
from typing import Callable

from ..priority import device_thread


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
        device_thread()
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
    """One pty: a driver opens ``port``; the emulator reads and writes the master fd. Bytes
    written while nobody reads are dropped once the pty's buffer is full (counted in
    ``dropped``), as a device's bytes are when no host listens, instead of blocking the device."""

    SENTINEL_SPEED = termios.B50  # no driver opens a port at 50 baud

    def __init__(self):
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self._slave)
        self.dropped = 0
        self._arm_open_detector()

    def _arm_open_detector(self) -> None:
        attrs = termios.tcgetattr(self.master)
        attrs[4] = attrs[5] = self.SENTINEL_SPEED
        termios.tcsetattr(self.master, termios.TCSANOW, attrs)

    def was_opened(self) -> bool:
        """True once after a driver opened the port: opening it sets the line's speed (pyserial
        always does), which the pty's master sees. The serial line's DTR, which resets an Uno on
        open, does not exist on a pty; this is the event it would follow."""
        if termios.tcgetattr(self.master)[4] == self.SENTINEL_SPEED:
            return False
        self._arm_open_detector()
        return True

    def write(self, data: bytes) -> None:
        try:
            n = os.write(self.master, data)
        except BlockingIOError:
            n = 0
        self.dropped += len(data) - n

    def read_available(self) -> bytes:
        ready, _, _ = select.select([self.master], [], [], 0)
        return os.read(self.master, 4096) if ready else b""

    def close(self) -> None:
        """Closing twice is fine (a fault-injection test closes the device before the lab does)."""
        if self.master is not None:
            os.close(self.master)
            os.close(self._slave)
            self.master = None
