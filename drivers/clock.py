"""The clock the drivers read and wait on, passed in so that their deadlines can be tested on
fake time: a stall limit, a reply timeout, a keep-alive period or the controller's unlock lockout
is checked in microseconds, and a busy machine cannot move a verdict that depends on the wall
clock (the test owns time)."""

from __future__ import annotations

import heapq
import itertools
import threading
import time

from .priority import device_thread


class Clock:
    """The host's monotonic clock (what every driver uses unless given another)."""

    def monotonic(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        """``event.wait(timeout_s)``: True if it was set."""
        return event.wait(timeout_s)

    def wait_for(self, cond: threading.Condition, predicate, timeout_s: float):
        """``cond.wait_for(predicate, timeout_s)`` (the caller holds its lock)."""
        return cond.wait_for(predicate, timeout_s)


    def loop(self, name: str, step, stop: threading.Event, period_s: float = 0.0, realtime: bool = False):
        """Run ``step()`` until it returns False or ``stop`` is set: a daemon thread here. A step
        that blocks by itself (on a port's read timeout) runs back to back; with ``period_s``, the
        loop waits that long before each step. ``realtime``: the thread keeps a device's deadline
        and asks for real-time scheduling (``drivers.priority``). Returns what ``is_alive()`` and
        ``join(timeout)`` can be asked of."""
        def run():
            if realtime:
                device_thread()
            if period_s:
                while not stop.wait(period_s) and step():
                    pass
            else:
                while not stop.is_set() and step():
                    pass

        t = threading.Thread(target=run, name=name, daemon=True)
        t.start()
        return t


SYSTEM_CLOCK = Clock()


class FakeLoop:
    """A driver's loop on fake time: its step runs every ``period_s`` of it. ``freeze(s)`` keeps
    it from running for that long (the process was not scheduled: a garbage collection, a busy
    machine)."""

    def __init__(self, clock: FakeClock, step, stop: threading.Event, period_s: float):
        self._clock, self._step, self._stop, self.period_s = clock, step, stop, period_s
        self._alive, self._frozen_until = True, -float("inf")
        clock.call_later(period_s, self._tick)

    def _tick(self) -> None:
        if self._stop.is_set() or not self._alive:
            self._alive = False
            return
        if self._clock.now >= self._frozen_until:
            if not self._step():
                self._alive = False
                return
        self._clock.call_at(max(self._clock.now + self.period_s, self._frozen_until), self._tick)

    def freeze(self, seconds: float) -> None:
        self._frozen_until = self._clock.now + seconds

    def is_alive(self) -> bool:
        return self._alive and not self._stop.is_set()

    def join(self, timeout: float | None = None) -> None:
        self._alive = False


class FakeClock(Clock):
    """Time that moves only when the code under test waits or the test advances it. A sleep or
    a wait moves time on at once, running what was scheduled (``call_at``/``call_later``: the
    device's bytes arriving, a fault) in time order on the waiting thread, and returns as soon as
    its event is set; nothing here waits on the wall clock. Use it from one thread: the threads a
    driver starts for itself are tested by calling their loop's step on this clock."""

    def __init__(self, start: float = 1000.0):
        self.now = start
        self._due: list[tuple[float, int, object]] = []
        self._seq = itertools.count()
        self.loop_period_s = 0.002  # a reader loop's step: its port's read timeout, in effect
        self.loops: dict[str, FakeLoop] = {}
        self._depth = 0

    @property
    def running(self) -> bool:
        """True while something scheduled runs (a loop's step, a device's tick)."""
        return self._depth > 0

    def monotonic(self) -> float:
        return self.now

    def call_at(self, t: float, fn) -> None:
        heapq.heappush(self._due, (t, next(self._seq), fn))

    def call_later(self, delay_s: float, fn) -> None:
        self.call_at(self.now + delay_s, fn)

    def every(self, period_s: float, fn, *, until: float | None = None) -> None:
        """``fn()`` every ``period_s`` from now on (until ``until``, if given)."""
        def tick():
            fn()
            if until is None or self.now + period_s <= until:
                self.call_later(period_s, tick)

        self.call_later(period_s, tick)

    def loop(self, name: str, step, stop: threading.Event, period_s: float = 0.0, realtime: bool = False) -> FakeLoop:
        self.loops[name] = FakeLoop(self, step, stop, period_s or self.loop_period_s)
        return self.loops[name]

    def advance(self, seconds: float, stop=None) -> None:
        """Move time on by ``seconds``, running what falls due on the way; ``stop()`` (checked
        after each) ends it early, at that moment."""
        end = self.now + max(0.0, seconds)
        while self._due and self._due[0][0] <= end:
            t, _, fn = heapq.heappop(self._due)
            self.now = max(self.now, t)
            self._depth += 1
            try:
                fn()
            finally:
                self._depth -= 1
            if stop is not None and stop():
                return
        self.now = max(self.now, end)  # a sleep inside something scheduled may have gone further

    def sleep(self, seconds: float) -> None:
        self.advance(seconds)

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        if not event.is_set():
            self.advance(timeout_s, event.is_set)
        return event.is_set()

    def wait_for(self, cond: threading.Condition, predicate, timeout_s: float):
        """Time moves on until ``predicate()`` holds after something scheduled ran, or the
        timeout passes (the caller holds ``cond``'s lock; a Condition's default lock is reentrant,
        so what runs here can take it)."""
        if not predicate():
            self.advance(timeout_s, predicate)
        return predicate()
