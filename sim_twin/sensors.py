"""The twin's signal sources: FSR counts on the fingers' outer pads and the FT300 wrist wrench,
derived from MuJoCo contact forces through a response curve, bias and noise, sampled at the
hardware's rates. Reading one advances simulated time to its next sample (the timing is
``streams``').

Like the hardware, a pad reports only how hard it is pressed; where it was touched is the
executor's business (the pad centre, from the arm's pose). The twin can also give the exact
MuJoCo contact point on a pad, for the exact-contact model. Neither the object's pose nor the
contact normal is ever exposed.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from drivers.interfaces import FSRSample, Wrench

from .sim import TwinSim
from .streams import NoiseBlock, RestRun, Transport, TwinStream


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


class TwinFSR(TwinStream):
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
        self._noise_block = NoiseBlock(lambda: self.rng.normal(0, self._noise_std, (512, 2)))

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

    def _at_rest_run(self) -> RestRun:
        rest = self.response.rest_counts

        def counts(times, rows):  # _at_rest_counts, a row per sample (rint rounds half to even, as round)
            return np.clip(np.rint(rest + rows), 0, 1023).astype(np.int64)

        def sample(times, values, rows, i):
            return FSRSample(self._seq + i + 1, times[i], times[i], tuple(values[i].tolist()))

        def used(n):
            self._seq += n

        return RestRun(self._noise_block, counts, sample, used)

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


class TwinWrench(TwinStream):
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
        self._z_block = NoiseBlock(lambda: self.rng.standard_normal((256, 6))[::-1])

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

    def _at_rest_run(self) -> RestRun:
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

        return RestRun(self._z_block, forces, sample)

    def read(self, timeout_s: float = 0.1) -> Wrench | None:
        if self.transport is not None:
            return self._read_delivered(timeout_s)
        if not self._wait_sample(timeout_s):
            return None
        return self._sample()
