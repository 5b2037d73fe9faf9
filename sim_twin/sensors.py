"""The twin's signal sources: FSR counts on the fingers' outer pads and the FT300 wrist wrench,
derived from MuJoCo contact forces through a response curve, bias and noise, sampled at the
hardware's rates. Reading one advances simulated time to its next sample.

Like the hardware, a pad reports only how hard it is pressed; where it was touched is the
executor's business (the pad centre, from the arm's pose). The twin can also give the exact
MuJoCo contact point on a pad, for the exact-contact model. Neither the object's pose nor the
contact normal is ever exposed.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from drivers.interfaces import FSRSample, SampleStream, Tapped, Wrench

from .sim import TwinSim


@dataclass(frozen=True)
class FSRResponse:
    """counts = rest + (1023 - rest) (1 - exp(-F / f_scale)) + noise, clipped to 0..1023."""

    rest_counts: float = 40.0
    f_scale_n: float = 8.0
    noise_counts: float = 3.0


@dataclass(frozen=True)
class PadModel:
    """One FSR pad as the lab's may be: its own curve, rest, noise, a drift from the start and
    hysteresis (unloaded, the reading relaxes with ``relax_s`` instead of at once)."""

    f_scale_n: float
    rest_counts: float
    noise_counts: float
    drift_counts_per_s: float = 0.0
    relax_s: float = 0.0


@dataclass(frozen=True)
class WrenchNoise:
    """Bias and noise per axis; ``drift_force``: N/s per force axis from the stream's start."""

    bias_force: tuple[float, float, float] = (0.8, -0.5, 2.0)
    bias_torque: tuple[float, float, float] = (0.02, -0.01, 0.005)
    force_std: float | tuple[float, float, float] = 0.15
    torque_std: float | tuple[float, float, float] = 0.004
    drift_force: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Transport:
    """How samples reach the host: a delay after sampling, then delivery in batches (a USB
    serial adapter's latency timer). ``batch_s`` 0: each sample as soon as it is delayed."""

    delay_s: float = 0.0
    batch_s: float = 0.0

    def delivery(self, t_sample: float) -> float:
        t = t_sample + self.delay_s
        return math.ceil(t / self.batch_s - 1e-9) * self.batch_s if self.batch_s > 0 else t


class _NoiseBlock:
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


class _Stream(SampleStream, Tapped, ABC):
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
    def _at_rest_run(self) -> "_RestRun":
        """``_at_rest`` for a run of sample times at once (``_hand_over``)."""

    def read_until(self, stop, timeout_s: float = 0.1):
        """As ``SampleStream.read_until``; in a monitored move's stretch that the arm proves
        clear of everything (``TwinArm.monitor_window``) the samples are made as the steps
        would make them (the same times, sequence numbers and noise), handed to ``stop`` one
        by one, and the twin then coasts to the last one handed over (``coast_monitored``)."""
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
class _RestRun:
    """At-rest samples for a run of times: ``make(times)`` gives what the detector reads, as
    an array with a row per sample, and a function that makes the i-th sample; ``consume``
    then says how many were used (their noise and sequence numbers are taken, the rest's are
    left for the next samples)."""

    noise: _NoiseBlock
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


class TwinFSR(_Stream):
    """Two FSR channels (finger a, finger b) at 500 samples/s, like the Arduino stream."""

    name = "twin FSR"

    def __init__(self, sim: TwinSim, *, rate_hz: float = 500.0, response: FSRResponse | None = None,
                 seed: int = 0, pads: tuple[PadModel, ...] | None = None, transport: Transport | None = None):
        """``pads``: one model per pad (lab realism, a lab's calibration); default: both pads
        as ``response``."""
        super().__init__(sim, rate_hz, seed, transport)
        self.response = r = response or FSRResponse()
        self.pads = pads or (PadModel(r.f_scale_n, r.rest_counts, r.noise_counts),) * 2
        self._plain = pads is None
        self._noise_std = [p.noise_counts for p in self.pads]
        self._f_eff = [0.0, 0.0]  # the force each pad reads, lagging an unloading (hysteresis)
        self._t_last = self._t0 = sim.t
        m = sim.model
        self._finger_geoms = [m.geom(f"finger_{s}").id for s in "ab"]
        self._finger_bodies = [m.body(f"finger_{s}").id for s in "ab"]
        self._is_finger = np.zeros(m.ngeom, bool)  # a lookup table: this runs at 500 Hz
        self._is_finger[self._finger_geoms] = True
        self._sign = (1.0, -1.0)
        self._seq = 0
        self._f6 = np.zeros(6)
        self._noise_block = _NoiseBlock(lambda: self.rng.normal(0, self._noise_std, (512, 2)))

    def pad_contacts(self) -> list[tuple[float, np.ndarray | None]]:
        """Per pad: total normal force on its outer face and the force-weighted contact point."""
        m, d, cfg = self.sim.model, self.sim.data, self.sim.cfg
        out = [(0.0, None), (0.0, None)]
        if d.ncon == 0:
            return out
        geoms = d.contact.geom
        on_finger = self._is_finger[geoms].any(axis=1)
        if not on_finger.any():  # the usual case
            return out
        for k, (g, b) in enumerate(zip(self._finger_geoms, self._finger_bodies)):
            total, point = 0.0, np.zeros(3)
            rot = d.xmat[b].reshape(3, 3)
            for i in np.flatnonzero(on_finger & (geoms == g).any(axis=1)):
                c = d.contact[i]
                local = rot.T @ (c.pos - d.xpos[b])
                on_outer = self._sign[k] * local[1] > cfg.finger_thickness * 0.6
                in_band = -cfg.pad_height - 1e-3 <= local[2] <= 1e-3
                if not (on_outer and in_band):
                    continue
                mujoco.mj_contactForce(m, d, int(i), self._f6)
                f = abs(float(self._f6[0]))
                total += f
                point += f * c.pos
            out[k] = (total, point / total if total > 0 else None)
        return out

    def _noise(self) -> list[float]:
        """Two channels' noise (this runs at 500 Hz)."""
        return self._noise_block.next()

    def counts_now(self) -> tuple[int, ...]:
        """The counts the pads give in the current state (noise included), without advancing time."""
        noise = self._noise()
        if self._plain:
            r = self.response
            if self.sim.in_free_space:  # nothing touches a pad: rest counts and noise
                return self._at_rest_counts(noise)
            forces = [f for f, _ in self.pad_contacts()]
            out = []
            for f, n in zip(forces, noise):  # two channels: plain floats beat numpy here
                c = r.rest_counts + (1023 - r.rest_counts) * (1 - math.exp(-f / r.f_scale_n)) + n
                out.append(min(max(int(round(c)), 0), 1023))
            return tuple(out)
        t = self.sim.t
        dt, self._t_last = t - self._t_last, t
        forces = [0.0, 0.0] if self.sim.in_free_space else [f for f, _ in self.pad_contacts()]
        out = []
        for k, (p, f, n) in enumerate(zip(self.pads, forces, noise)):
            e = self._f_eff[k]
            if f < e and p.relax_s > 0:  # unloading: the pad's reading relaxes, it does not drop
                f = f + (e - f) * math.exp(-dt / p.relax_s)
            self._f_eff[k] = f
            rest = p.rest_counts + p.drift_counts_per_s * (t - self._t0)
            c = rest + (1023 - rest) * (1 - math.exp(-f / p.f_scale_n)) + n
            out.append(min(max(int(round(c)), 0), 1023))
        return tuple(out)

    def _take(self) -> FSRSample:
        self._seq += 1
        t = float(self.sim.data.time)
        return FSRSample(self._seq, t, t, self.counts_now())

    def _coastable(self) -> bool:
        return self.transport is None and self._plain  # per-pad models drift and relax in time

    def _at_rest_counts(self, noise) -> tuple[int, ...]:
        rest = self.response.rest_counts
        a, b = noise  # two channels, spelled out: this runs for every sample of a coasted stretch
        return min(max(round(rest + a), 0), 1023), min(max(round(rest + b), 0), 1023)

    def _at_rest(self):
        def take(t: float) -> FSRSample:  # counts_now() in free space
            self._seq += 1
            return FSRSample(self._seq, t, t, self._at_rest_counts(self._noise()))
        return take

    def _at_rest_run(self) -> _RestRun:
        rest = self.response.rest_counts

        def counts(times, rows):  # _at_rest_counts, a row per sample (rint rounds half to even, as round)
            return np.clip(np.rint(rest + rows), 0, 1023).astype(np.int64)

        def sample(times, values, rows, i):
            return FSRSample(self._seq + i + 1, times[i], times[i], tuple(values[i].tolist()))

        def used(n):
            self._seq += n

        return _RestRun(self._noise_block, counts, sample, used)

    def read(self, timeout_s: float = 0.1) -> FSRSample | None:
        if self.transport is not None:
            s = self._read_delivered(timeout_s)
            return None if s is None else FSRSample(s.seq, s.t_device_s, self.sim.t, s.counts)
        if not self._wait_sample(timeout_s):
            return None
        return self._sample()

    def exact_contact_point(self, channel: int) -> np.ndarray | None:
        """The force-weighted MuJoCo contact point on pad ``channel`` (world), if touched."""
        return self.pad_contacts()[channel][1]


class TwinWrench(_Stream):
    """The FT300 at the wrist: force/torque in the sensor frame at 100 Hz, with bias and noise."""

    name = "twin FT300"

    def __init__(self, sim: TwinSim, *, rate_hz: float = 100.0, noise: WrenchNoise | None = None, seed: int = 1,
                 inertia: bool = False, transport: Transport | None = None):
        """``inertia``: add the hand's inertial force in free space, where the twin steps the arm
        kinematically and MuJoCo's sensor sees none (in simulated steps it is in the reading)."""
        super().__init__(sim, rate_hz, seed, transport)
        self.noise = noise or WrenchNoise()
        m = sim.model
        self._f = m.sensor("wrist_force").adr[0]
        self._t = m.sensor("wrist_torque").adr[0]
        self._site = m.site("ft_sensor").id
        self._hand_mass = float(m.body_subtreemass[m.body("gripper").id])
        self.inertia = inertia
        self._track: deque = deque(maxlen=3)  # (t, sensor position) at the last samples
        self._t0 = sim.t
        self._z_block = _NoiseBlock(lambda: self.rng.standard_normal((256, 6))[::-1])

    def read_at_rest_as(self, force, torque) -> None:
        """Set the bias so that the reading now (the hand at rest) averages ``force``, ``torque``:
        a calibration file's bias is the whole reading at rest, the hand's weight included."""
        s = self.sim.sensordata()
        self.noise = replace(self.noise, bias_force=tuple(np.subtract(force, s[self._f:self._f + 3])),
                             bias_torque=tuple(np.subtract(torque, s[self._t:self._t + 3])))

    def _inertial_force(self) -> np.ndarray:
        """m a in the sensor frame (the force the wrist applies to accelerate the hand, the sign
        MuJoCo's sensor gives it in simulated steps), a from the sensor's last three positions."""
        d = self.sim.data
        self._track.append((self.sim.t, d.site_xpos[self._site].copy()))
        if len(self._track) < 3 or not self.sim.in_free_space:
            return np.zeros(3)
        (t0, p0), (t1, p1), (t2, p2) = self._track
        if min(t1 - t0, t2 - t1) < 1e-6:
            return np.zeros(3)
        acc = ((p2 - p1) / (t2 - t1) - (p1 - p0) / (t1 - t0)) / ((t2 - t0) / 2)
        return self._hand_mass * (d.site_xmat[self._site].reshape(3, 3).T @ acc)

    def wrench_now(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Force and torque in the current state (bias and noise included), without advancing time."""
        return self._reading(self.sim.sensordata(), self.sim.t)

    def _reading(self, s: np.ndarray, at: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        # Plain floats and a block of standard normals, as the FSR's noise (this runs at 100 Hz
        # and for every sample of a coasted stretch): the same values, in the same order, as
        # numpy's normal(0, std, 3) twice per sample.
        n = self.noise
        z = self._z_block.next()
        fs, ts = self._stds()
        dt = at - self._t0
        fa, ta = self._f, self._t
        f = [float(s[fa + i]) + n.bias_force[i] + n.drift_force[i] * dt + (0.0 + fs[i] * z[i]) for i in range(3)]
        if self.inertia:
            self.sim.sync()
            f = [a + b for a, b in zip(f, self._inertial_force().tolist())]
        t = tuple(float(s[ta + i]) + n.bias_torque[i] + (0.0 + ts[i] * z[3 + i]) for i in range(3))
        return tuple(f), t

    def _stds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        fs, ts = self.noise.force_std, self.noise.torque_std
        return ((fs,) * 3 if isinstance(fs, (int, float)) else tuple(fs),
                (ts,) * 3 if isinstance(ts, (int, float)) else tuple(ts))

    def _take(self) -> Wrench:
        return Wrench(self.sim.t, *self.wrench_now())

    def _coastable(self) -> bool:
        return self.transport is None and not self.inertia

    def _at_rest(self):
        """The static reading of the pose the coast starts from: the hand's weight turns with
        the tool, and a monitored move does not turn it."""
        static = self.sim.sensordata().copy()
        return lambda t: Wrench(t, *self._reading(static, t))

    def _at_rest_run(self) -> _RestRun:
        """``_reading`` of the static pose, a row per sample: the same floating-point
        operations in the same order, on arrays."""
        s, n = self.sim.sensordata(), self.noise
        f0 = s[self._f:self._f + 3] + np.asarray(n.bias_force)
        t0 = s[self._t:self._t + 3] + np.asarray(n.bias_torque)
        fs, ts = (np.asarray(x) for x in self._stds())
        drift = np.asarray(n.drift_force)

        def forces(times, rows):
            dt = np.asarray(times) - self._t0
            return f0 + drift * dt[:, None] + (0.0 + fs * rows[:, :3])

        def sample(times, values, rows, i):
            torque = t0 + (0.0 + ts * rows[i, 3:])
            return Wrench(times[i], tuple(values[i].tolist()), tuple(torque.tolist()))

        return _RestRun(self._z_block, forces, sample)

    def read(self, timeout_s: float = 0.1) -> Wrench | None:
        if self.transport is not None:
            return self._read_delivered(timeout_s)
        if not self._wait_sample(timeout_s):
            return None
        return self._sample()
