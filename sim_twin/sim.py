"""The twin's simulation core: one MuJoCo model and data, advanced in simulated time.

Nothing here runs on its own thread. Every blocking call of a twin device (a move with
``wait=True``, a sensor read with a timeout) advances the simulation instead of sleeping, so
trial code written against the device interfaces runs unchanged and faster than real time.
Controllers (the arm's 125 Hz servo loop, the gripper's) run at their own periods.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import mujoco
import numpy as np

from .scene import SceneConfig, scene_xml


@dataclass
class _Periodic:
    period: float
    fn: Callable[[], None]
    next_t: float = 0.0


class SimulatedDevice:
    """connect/close for a twin device: there is no link to open, only the state to keep."""

    _connected = False

    def connect(self) -> None:
        self._connected = True

    def close(self) -> None:
        self._connected = False

    @property
    def connected(self) -> bool:
        return self._connected


class TwinSim:
    def __init__(self, cfg: SceneConfig | None = None, objects=()):
        """``objects``: ``(TwinObject, (x, y, yaw))`` pairs placed on the table."""
        self.cfg = cfg or SceneConfig()
        parts = [o.xml(*pose, self.cfg.table_z) for o, pose in objects]
        assets = "".join(p[0] for p in parts)
        bodies = "".join(p[1] for p in parts)
        qpos = " ".join(p[2] for p in parts)
        self.objects = {o.name: o for o, _ in objects}
        self.model = mujoco.MjModel.from_xml_string(scene_xml(self.cfg, bodies, qpos, assets))
        self.data = mujoco.MjData(self.model)
        self._periodic: list[_Periodic] = []
        self.reset()
        gripper = self.model.body("gripper").id
        ids = [b for b in range(self.model.nbody) if self._is_descendant(b, gripper)]
        self.gripper_geoms = np.flatnonzero(np.isin(self.model.geom_bodyid, ids))
        self.is_gripper_geom = np.zeros(self.model.ngeom, bool)  # a lookup table: this runs every tick
        self.is_gripper_geom[self.gripper_geoms] = True

    def _is_descendant(self, body: int, ancestor: int) -> bool:
        while body != 0:
            if body == ancestor:
                return True
            body = int(self.model.body_parentid[body])
        return False

    def reset(self) -> None:
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("home").id)
        mujoco.mj_forward(self.model, self.data)
        for p in self._periodic:
            p.next_t = self.t

    @property
    def t(self) -> float:
        return float(self.data.time)

    def every(self, period: float, fn: Callable[[], None]) -> None:
        """Call ``fn`` every ``period`` seconds of simulated time."""
        self._periodic.append(_Periodic(period, fn, self.t))

    def step(self) -> None:
        t = self.data.time + 1e-12
        for p in self._periodic:
            if t >= p.next_t:
                p.fn()
                p.next_t += p.period
        mujoco.mj_step(self.model, self.data)

    def advance(self, dt: float) -> None:
        d = self.data
        end = d.time + dt - 1e-12
        while d.time < end:
            self.step()

    def gripper_contact_force(self) -> float:
        """Largest contact normal force between the gripper and anything else (N)."""
        d = self.data
        if d.ncon == 0:
            return 0.0
        g = d.contact.geom
        mine = self.is_gripper_geom[g]
        touching = mine[:, 0] != mine[:, 1]
        if not touching.any():
            return 0.0
        # With elliptic cones the first constraint row of a contact is its normal force.
        return float(np.abs(d.efc_force[d.contact.efc_address[touching]]).max())

    def site_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        s = self.model.site(name).id
        return self.data.site_xpos[s].copy(), self.data.site_xmat[s].reshape(3, 3).copy()



