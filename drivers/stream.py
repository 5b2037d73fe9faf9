"""The time-stamped buffer a background reader thread fills and a consumer drains in order;
when it is full the oldest sample goes and is counted, so nothing is dropped silently."""

from __future__ import annotations

import collections
import threading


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

    def pop(self, timeout_s: float):
        """The oldest sample, waiting up to ``timeout_s``; None if none came."""
        with self._cond:
            if not self._buf:
                self._cond.wait(timeout_s)
            return self._buf.popleft() if self._buf else None
