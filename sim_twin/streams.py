"""How the twin's sample streams are timed: a read advances simulated time to the stream's next
sample; with a transport (a USB adapter's latency) samples queue until delivered; in a
monitored move's stretch that the arm proves clear of everything, the samples at rest are
made as the steps would make them (the same times, sequence numbers and noise) without the
steps, one by one or, for a stop that takes them so (the executor's), a run at a time as
arrays. What a sample reads is the signal models' (``sensors``)."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass

import numpy as np

from drivers.interfaces import SampleStream, Tapped

from .sim import TwinSim


@dataclass(frozen=True)
class Transport:
    """How samples reach the host: a delay after sampling, then delivery in batches (a USB
    serial adapter's latency timer). ``batch_s`` 0: each sample as soon as it is delayed."""

    delay_s: float = 0.0
    batch_s: float = 0.0

    def delivery(self, t_sample: float) -> float:
        t = t_sample + self.delay_s
        return math.ceil(t / self.batch_s - 1e-9) * self.batch_s if self.batch_s > 0 else t


class NoiseBlock:
    """Noise drawn a block at a time (a stream sampled every step would otherwise pay numpy's
    per-call cost for each sample) and handed out from the block's last row back: one row at a
    time (``next``, a list) or a run of rows at once (``ahead``, an array, of which a coasted
    stretch then ``consume``s what it used), so a sample's noise does not depend on how it was
    asked for."""

    def __init__(self, draw):
        self._draw = draw
        self._arr: np.ndarray | None = None
        self._rows: list[list[float]] = []

    def next(self) -> list[float]:
        if not self._rows:
            self._refill()
        return self._rows.pop()

    def ahead(self, n: int) -> np.ndarray:
        """The next rows, in the order ``next`` gives them: ``n`` or what the block has left
        (at least one), without taking them."""
        if not self._rows:
            self._refill()
        left = len(self._rows)
        return self._arr[max(left - n, 0):left][::-1]

    def consume(self, n: int) -> None:
        del self._rows[len(self._rows) - n:]

    def _refill(self) -> None:
        self._arr = self._draw()
        self._rows = self._arr.tolist()


class TwinStream(SampleStream, Tapped, ABC):
    """Without a transport the twin samples on demand: a read advances to the next sample
    time. With one, samples are taken at their times and queued until delivered, so a read
    gets a sample as old as the transport makes it, and a batch's samples all at once."""

    def __init__(self, sim: TwinSim, rate_hz: float, seed: int, transport: Transport | None = None):
        self.sim = sim
        self.period = 1.0 / rate_hz
        self.rng = np.random.default_rng(seed)
        self._next = sim.t
        self.transport = transport
        self._queue: deque = deque()  # (t_sample, t_delivery, sample)

    def discard_pending(self) -> int:
        """Drop the samples delivered and not yet read (samples still in transit arrive later)."""
        n = 0
        while self._queue and self._queue[0][1] <= self.sim.t + 1e-12:
            self._queue.popleft()
            n += 1
        return n

    def _wait_sample(self, timeout_s: float) -> bool:
        """Advance to the next sample time, unless that lies beyond the timeout."""
        now = self.sim.data.time
        if self._next < now:  # we were not read for a while: the next sample is now
            self._next = now + self.period * 1e-6
        if self._next - now > timeout_s + 1e-12:
            self.sim.advance(timeout_s)
            return False
        self.sim.advance(max(self._next - now, 0.0))
        self._next += self.period
        return True

    @abstractmethod
    def _take(self):
        """The sample at the current time."""

    def _coastable(self) -> bool:
        """Whether this stream can give its samples in a coasted stretch (``_at_rest``): not
        through a transport queue."""
        return self.transport is None

    @abstractmethod
    def _at_rest(self):
        """A function giving the sample at a time while nothing touches the gripper and the
        tool does not turn, for a coasted stretch (``read_until``)."""

    @abstractmethod
    def _at_rest_run(self) -> "RestRun":
        """``_at_rest`` for a run of sample times at once (``_hand_over``)."""

    def read_until(self, stop, timeout_s: float = 0.1):
        """As ``SampleStream.read_until``; in a monitored move's stretch that the arm proves
        clear of everything (``TwinArm.monitor_window``) the samples are made as the steps
        would make them (the same times, sequence numbers and noise), handed to ``stop`` one
        by one or a run at a time (``_hand_over``), and the twin then coasts to the last one
        handed over (``coast_monitored``)."""
        mover = self.sim.mover if self._coastable() else None
        while True:
            t_end = mover.monitor_window() if mover is not None else None
            if t_end is not None:
                last, stopped = self._hand_over(stop, t_end)
                if last is not None:
                    mover.coast_monitored(last)
                    if stopped is not None:
                        return stopped
                    continue
            sample = self.read(timeout_s)
            if sample is None or stop(sample):
                return sample

    def _times(self, t: float, nxt: float, t_end: float, n: int) -> tuple[list[float], list[float]]:
        """Up to ``n`` sample times after ``t`` and not past ``t_end``, where ``read`` would take
        them (``_wait_sample`` over the twin's steps, accumulated as the steps accumulate
        time), each with the stream's next sample time after it."""
        dt, period = self.sim.model.opt.timestep, self.period
        times, nexts = [], []
        while len(times) < n:
            if nxt < t:
                nxt = t + period * 1e-6
            end, tn = t + max(nxt - t, 0.0) - 1e-12, t
            while tn < end:
                tn += dt
            if tn > t_end + 1e-12:
                break
            t, nxt = tn, nxt + period
            times.append(t)
            nexts.append(nxt)
        return times, nexts

    def _hand_over(self, stop, t_end: float):
        """The samples up to ``t_end`` at the times ``read`` would take them, each tapped and
        handed to ``stop`` until it returns True. Returns the last one's time (None if none
        fell before t_end) and the sample ``stop`` accepted, if any. A ``stop`` with a ``run``
        (the executor's) is handed them a run at a time, as arrays (``_at_rest_run``): the
        same samples, of which only the one that stops is made."""
        run = getattr(stop, "run", None)
        if run is not None and not self._taps:
            return self._hand_over_runs(run, t_end)
        take = self._at_rest()
        last = None
        while True:
            times, nexts = self._times(self.sim.t if last is None else last, self._next, t_end, 1)
            if not times:
                return last, None
            last, self._next = times[0], nexts[0]
            sample = take(last)
            if self._taps:
                self._tap(sample)
            if stop(sample):
                return last, sample

    def _hand_over_runs(self, run, t_end: float):
        """``_hand_over`` for a stop's ``run``: at most a noise block's worth of samples a run."""
        make = self._at_rest_run()
        last = None
        while True:
            n = len(make.noise.ahead(RUN_SAMPLES))
            times, nexts = self._times(self.sim.t if last is None else last, self._next, t_end, n)
            if not times:
                return last, None
            values, sample = make(times)
            i = run(values, times, sample)
            stopped = None if i is None else sample(i)
            used = len(times) if i is None else i + 1
            make.consume(used)
            last, self._next = times[used - 1], nexts[used - 1]
            if stopped is not None:
                return last, stopped

    def _sample(self):
        s = self._take()
        if self._taps:
            self._tap(s)
        return s

    def _read_delivered(self, timeout_s: float):
        """The oldest delivered sample, sampling on the way as time passes; None at the timeout."""
        sim, tr = self.sim, self.transport
        deadline = sim.t + timeout_s
        if self._next < sim.t - self.period:  # not read for a while: sampling restarts now
            self._next = sim.t
        while True:
            if self._queue and self._queue[0][1] <= sim.t + 1e-12:
                return self._queue.popleft()[2]
            due = min(self._next, self._queue[0][1] if self._queue else math.inf)
            if due > deadline + 1e-12:
                sim.advance(deadline - sim.t)
                return None
            sim.advance(max(due - sim.t, 0.0))
            if sim.t + 1e-12 >= self._next:
                t = sim.t
                self._queue.append((t, tr.delivery(t), self._sample()))
                self._next += self.period


RUN_SAMPLES = 512  # samples made at once in a coasted stretch: at most a noise block


@dataclass
class RestRun:
    """At-rest samples for a run of times: ``make(times)`` gives what the detector reads, as
    an array with a row per sample, and a function that makes the i-th sample; ``consume``
    then says how many were used (their noise and sequence numbers are taken, the rest's are
    left for the next samples)."""

    noise: NoiseBlock
    values: object  # (times, noise rows) -> the detector's array
    sample: object  # (times, values, noise rows, i) -> the i-th sample
    used: object = None  # n -> None: what else the stream advances per sample used

    def __call__(self, times: list[float]):
        rows = self.noise.ahead(len(times))
        values = self.values(times, rows)
        made: dict = {}

        def sample(i: int):  # one object per sample, made before consume() moves the stream on
            if i not in made:
                made[i] = self.sample(times, values, rows, i)
            return made[i]
        return values, sample

    def consume(self, n: int) -> None:
        self.noise.consume(n)
        if self.used is not None:
            self.used(n)
