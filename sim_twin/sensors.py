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
from dataclasses import dataclass

import mujoco
import numpy as np

from drivers.interfaces import FSRSample, Wrench

from .sim import TwinSim


@dataclass(frozen=True)
class FSRResponse:
    """counts = rest + (1023 - rest) (1 - exp(-F / f_scale)) + noise, clipped to 0..1023."""

    rest_counts: float = 40.0
    f_scale_n: float = 8.0
    noise_counts: float = 3.0


@dataclass(frozen=True)
class WrenchNoise:
    bias_force: tuple[float, float, float] = (0.8, -0.5, 2.0)
    bias_torque: tuple[float, float, float] = (0.02, -0.01, 0.005)
    force_std: float = 0.15
    torque_std: float = 0.004


class _Stream:
    def __init__(self, sim: TwinSim, rate_hz: float, seed: int):
        self.sim = sim
        self.period = 1.0 / rate_hz
        self.rng = np.random.default_rng(seed)
        self._next = sim.t

    def discard_pending(self) -> int:
        """The twin samples on demand, so nothing is ever pending."""
        return 0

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


class TwinFSR(_Stream):
    """Two FSR channels (finger a, finger b) at 500 samples/s, like the Arduino stream."""

    name = "twin FSR"

    def __init__(self, sim: TwinSim, *, rate_hz: float = 500.0, response: FSRResponse | None = None,
                 seed: int = 0):
        super().__init__(sim, rate_hz, seed)
        self.response = response or FSRResponse()
        m = sim.model
        self._finger_geoms = [m.geom(f"finger_{s}").id for s in "ab"]
        self._finger_bodies = [m.body(f"finger_{s}").id for s in "ab"]
        self._is_finger = np.zeros(m.ngeom, bool)  # a lookup table: this runs at 500 Hz
        self._is_finger[self._finger_geoms] = True
        self._sign = (1.0, -1.0)
        self._seq = 0
        self._f6 = np.zeros(6)
        self._noise_block: list[list[float]] = []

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
        """Two channels' noise, drawn a block at a time (this runs at 500 Hz)."""
        if not self._noise_block:
            self._noise_block = self.rng.normal(0, self.response.noise_counts, (512, 2)).tolist()
        return self._noise_block.pop()

    def counts_now(self) -> tuple[int, ...]:
        """The counts the pads give in the current state (noise included), without advancing time."""
        r = self.response
        noise = self._noise()
        if self.sim.in_free_space:  # nothing touches a pad: rest counts and noise
            return tuple(min(max(int(round(r.rest_counts + n)), 0), 1023) for n in noise)
        forces = self.pad_contacts()
        out = []
        for (f, _), n in zip(forces, noise):  # two channels: plain floats beat numpy here
            c = r.rest_counts + (1023 - r.rest_counts) * (1 - math.exp(-f / r.f_scale_n)) + n
            out.append(min(max(int(round(c)), 0), 1023))
        return tuple(out)

    def read(self, timeout_s: float = 0.1) -> FSRSample | None:
        if not self._wait_sample(timeout_s):
            return None
        self._seq += 1
        t = float(self.sim.data.time)
        return FSRSample(self._seq, t, t, self.counts_now())

    def exact_contact_point(self, channel: int) -> np.ndarray | None:
        """The force-weighted MuJoCo contact point on pad ``channel`` (world), if touched."""
        return self.pad_contacts()[channel][1]


class TwinWrench(_Stream):
    """The FT300 at the wrist: force/torque in the sensor frame at 100 Hz, with bias and noise."""

    name = "twin FT300"

    def __init__(self, sim: TwinSim, *, rate_hz: float = 100.0, noise: WrenchNoise | None = None, seed: int = 1):
        super().__init__(sim, rate_hz, seed)
        self.noise = noise or WrenchNoise()
        self._f = sim.model.sensor("wrist_force").adr[0]
        self._t = sim.model.sensor("wrist_torque").adr[0]

    def wrench_now(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Force and torque in the current state (bias and noise included), without advancing time."""
        s, n = self.sim.sensordata(), self.noise
        f = s[self._f:self._f + 3] + n.bias_force + self.rng.normal(0, n.force_std, 3)
        t = s[self._t:self._t + 3] + n.bias_torque + self.rng.normal(0, n.torque_std, 3)
        return tuple(map(float, f)), tuple(map(float, t))

    def read(self, timeout_s: float = 0.1) -> Wrench | None:
        if not self._wait_sample(timeout_s):
            return None
        return Wrench(self.sim.t, *self.wrench_now())
