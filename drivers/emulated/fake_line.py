"""A serial line on fake time (``drivers.clock.FakeClock``): what a pty is to the real-time
emulators, for tests that own time. The device end is what an emulator writes to and reads
from (as it does a ``PtyDevice``); ``open(port, baudrate, timeout=...)`` stands in for pyserial's
``Serial`` and gives the driver the host end. Bytes arrive when the device writes them, on the
fake timeline; a read of an empty line waits out its timeout on that timeline."""

from __future__ import annotations

from ..clock import FakeClock


class FakeSerialLine:
    def __init__(self, clock: FakeClock, port: str = "/dev/fake-serial"):
        self.clock, self.port = clock, port
        self._to_host = bytearray()
        self._to_device = bytearray()
        self._opened = False
        self.opens = 0
        self.gone = False  # the adapter was unplugged: opening fails, an open port raises

    # ----- the device's end (an emulator's, as on a PtyDevice) ----------------------------------
    def write(self, data: bytes) -> None:
        if not self.gone:
            self._to_host += data

    def read_available(self) -> bytes:
        data, self._to_device[:] = bytes(self._to_device), b""
        return data

    def was_opened(self) -> bool:
        opened, self._opened = self._opened, False
        return opened

    def close(self) -> None:
        self.gone = True

    # ----- the host's end: what pyserial's Serial(port, baudrate, timeout=...) gives -----------
    def open(self, port: str, baudrate: int, timeout: float | None = None) -> _HostEnd:
        if port != self.port or self.gone:
            raise OSError(2, f"could not open port {port}: No such file or directory")
        self._opened, self.opens = True, self.opens + 1
        return _HostEnd(self, baudrate, timeout or 0.0)


class _HostEnd:
    def __init__(self, line: FakeSerialLine, baudrate: int, timeout: float):
        self._line, self.baudrate, self.timeout = line, baudrate, timeout
        self.is_open = True

    def _check(self) -> None:
        if self._line.gone or not self.is_open:
            raise OSError(5, "Input/output error")  # what a pty or a USB adapter gives once it is gone

    @property
    def in_waiting(self) -> int:
        self._check()
        return len(self._line._to_host)

    def read(self, n: int = 1) -> bytes:
        """Up to ``n`` bytes; on an empty line, those that come within the timeout. Inside a
        loop the clock runs (a reader's), the loop's period is the wait, and this returns at once."""
        self._check()
        buf = self._line._to_host
        if not buf and self.timeout and not self._line.clock.running:
            self._line.clock.advance(self.timeout, lambda: bool(buf))
        data = bytes(buf[:n])
        del buf[:n]
        return data

    def write(self, data: bytes) -> int:
        self._check()
        self._line._to_device += data
        return len(data)

    def flush(self) -> None:
        self._check()

    def reset_input_buffer(self) -> None:
        self._check()
        self._line._to_host.clear()

    def close(self) -> None:
        self.is_open = False
