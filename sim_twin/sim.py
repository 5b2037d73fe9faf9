# long: the MuJoCo loop with its kinematic free-space stepping and clearance checks, which share one state
"""The twin's simulation core: one MuJoCo model and data, advanced in simulated time.

Nothing here runs on its own thread. Every blocking call of a twin device (a move with
``wait=True``, a sensor read with a timeout) advances the simulation instead of sleeping, so
trial code written against the device interfaces runs unchanged and faster than real time.
Controllers (the arm's 125 Hz servo loop, the gripper's) run at their own periods.

Most of an episode's simulated time is the arm moving through free space, and a physics step
there computes nothing a sensor could notice. So while the gripper's collision geoms are clear
of every other collision geom, nothing else moves and the fingers are neither moving nor
commanded, the twin steps kinematically: the arm joints follow their servo targets through the
servos' own first-order lag, updated once per controller period; the rest of the state stays;
the wrist wrench is the static one for the pose (no inertial forces). Clearance is checked
between oriented bounding boxes (separating face normals) after every update, with a margin
plus twice the last update's motion, so the gripper reaches nothing in a kinematic step: every
contact is simulated. ``SceneConfig.kinematic_free_space=False`` turns this off.

A waited-for move whose whole remaining path is clear (``path_clear``: the same boxes, traced
along the path) coasts: the arm's IK follows the path in a few steps and the twin jumps to the
move's end (``coast``), running the time-driven callbacks on the way, but not the arm's and
gripper's idle ticks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import mujoco
import numpy as np

from .scene import SceneConfig, scene_xml


FREE_MARGIN = 0.002  # m of clearance beyond the bounding boxes, on top of the motion allowance
COAST_MARGIN = 0.005  # m more for a coasted path: the lagging arm strays a little from its line
REST_SPEED = 1e-3  # m/s or rad/s: all joints but the arm's slower than this are at rest
MAX_CLEAR_BACKOFF = 4  # failed clearance checks in a row before they are tried every 8th period


@dataclass
class _Periodic:
    period: float
    fn: Callable[[], None]
    next_t: float = 0.0
    idle_in_coast: bool = False  # a controller with nothing to do in a coast (see every())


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
        self.mover = None  # the arm, which can coast a monitored move (TwinArm.monitor_window)
        self.reset()
        gripper = self.model.body("gripper").id
        ids = [b for b in range(self.model.nbody) if self._is_descendant(b, gripper)]
        self.gripper_geoms = np.flatnonzero(np.isin(self.model.geom_bodyid, ids))
        self.is_gripper_geom = np.zeros(self.model.ngeom, bool)  # a lookup table: this runs every tick
        self.is_gripper_geom[self.gripper_geoms] = True
        self._is_gripper_list = self.is_gripper_geom.tolist()
        # How many contacts involve the gripper, counted by MuJoCo in its step: zero on most steps,
        # where nothing more need be looked at (reading MjData's contacts costs tens of microseconds).
        self._gripper_contacts = int(self.model.sensor("gripper_contacts").adr[0])
        # A view of that count that stays valid (MjData keeps its buffers): the binding's
        # attribute lookups cost as much as the rest of a step's bookkeeping.
        self._contact_count = self.data.sensordata[self._gripper_contacts:self._gripper_contacts + 1]
        d = self.data  # the same for the state the free-space steps read and write every period
        self._qpos_arm, self._qvel_arm, self._ctrl_arm = d.qpos[:6], d.qvel[:6], d.ctrl[:6]
        self._qpos_other, self._qvel_other, self._ctrl_other = d.qpos[6:], d.qvel[6:], d.ctrl[6:]
        self._init_free_space()

    def _is_descendant(self, body: int, ancestor: int) -> bool:
        while body != 0:
            if body == ancestor:
                return True
            body = int(self.model.body_parentid[body])
        return False

    def _init_free_space(self) -> None:
        m = self.model
        collides = (m.geom_contype != 0) | (m.geom_conaffinity != 0)
        self._probe_geoms = np.flatnonzero(collides & self.is_gripper_geom)
        self._obstacle_geoms = np.flatnonzero(collides & ~self.is_gripper_geom)
        arm = [m.actuator(f"joint{k}") for k in range(1, 7)]
        if [a.id for a in arm] != list(range(6)) or [m.jnt_qposadr[a.trnid[0]] for a in arm] != list(range(6)):
            raise ValueError("twin scene: the arm's actuators and joints must come first, in order")
        # Position servo kp, kv plus joint damping: at steady speed the joint lags (kv + b) / kp.
        kp, kv = m.actuator_gainprm[0, 0], -m.actuator_biasprm[0, 2]
        self._servo_tau = float((kv + m.dof_damping[0]) / kp)
        self.kinematic_steps = self.physics_steps = self.coasts = 0
        self.coast_moves = True  # a viewer turns this off: it would see the arm jump
        self._gripper_body = m.body("gripper").id
        self._gripper_xpos = self.data.xpos[self._gripper_body]
        self._gripper_xmat = self.data.xmat[self._gripper_body].reshape(3, 3)
        self._free = False
        self._prev_pose = self._prev_other_ctrl = None
        self._next_try = self._next_due = self._next_clear_try = -math.inf
        self._clear_fails = 0
        self._update_dt = 0.008 - 1e-9
        self._sensors_stale = False
        self._force_sum, self._force_steps = 0.0, 0

    def reset(self) -> None:
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("home").id)
        mujoco.mj_forward(self.model, self.data)
        self._free, self._prev_pose, self._sensors_stale, self._next_try = False, None, False, -math.inf
        self._next_clear_try, self._clear_fails = -math.inf, 0
        for p in self._periodic:
            p.next_t = self.t
        self._next_due = -math.inf

    @property
    def t(self) -> float:
        return float(self.data.time)

    def every(self, period: float, fn: Callable[[], None], *, idle_in_coast: bool = False) -> _Periodic:
        """Call ``fn`` every ``period`` seconds of simulated time. ``idle_in_coast``: a
        controller whose ticks change nothing while the twin coasts (the arm, at rest at its
        target; the gripper, whose fingers in free space are at rest and at theirs); its ticks
        in a coast are skipped. Returns the schedule entry (the arm reads its tick times)."""
        p = _Periodic(period, fn, self.t, idle_in_coast)
        self._periodic.append(p)
        self._next_due = -math.inf
        # Kinematic updates come with the fastest controller, and at least every 8 ms.
        self._update_dt = min(self._update_dt, period - 1e-9)
        return p

    def _run_due(self) -> None:
        t = self.data.time + 1e-12
        for p in self._periodic:
            if t >= p.next_t:
                p.fn()
                p.next_t += p.period
        self._next_due = min((p.next_t for p in self._periodic), default=math.inf)

    def step(self) -> None:
        d = self.data
        if d.time + 1e-12 >= self._next_due:  # one comparison on most steps (500 Hz reads)
            self._run_due()
        if self._free:
            if d.time < self._next_update:
                d.time += self._dt
                self.kinematic_steps += 1
                return
            if self._free_step():
                return
        mujoco.mj_step(self.model, d)
        self._sensors_stale = False
        self.physics_steps += 1
        if self._contact_count[0]:
            self._force_sum += self.gripper_contact_force()
        self._force_steps += 1
        # Here the twin is not in free space; _may_go_free looks again once per controller period.
        if d.time >= self._next_try and self.cfg.kinematic_free_space:
            self._free = self._may_go_free()

    # ----- kinematic steps in free space ------------------------------------------------------
    def _geom_boxes(self, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Oriented bounding boxes (centre, rotation, half size) of geoms, in the world."""
        d, box = self.data, self.model.geom_aabb[geoms]
        rot = d.geom_xmat[geoms].reshape(-1, 3, 3)
        return d.geom_xpos[geoms] + (rot * box[:, None, :3]).sum(-1), rot, box[:, 3:].copy()

    def _gripper_boxes(self, pos=None, rot=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The gripper geoms' boxes with the gripper at ``pos``, ``rot`` (default: now), from
        their fixed boxes in the gripper's frame (the fingers do not move in free space)."""
        if pos is None:
            d, b = self.data, self._gripper_body
            pos, rot = d.xpos[b], d.xmat[b].reshape(3, 3)
        return pos + self._grip_c @ rot.T, rot @ self._grip_r, self._grip_h

    def _fix_gripper_boxes(self) -> None:
        d, b = self.data, self._gripper_body
        rot, org = d.xmat[b].reshape(3, 3), d.xpos[b]
        c, r, h = self._geom_boxes(self._probe_geoms)
        self._grip_c, self._grip_r, self._grip_h = (c - org) @ rot, rot.T @ r, h
        self._grip_reach = float(np.linalg.norm(self._grip_c, axis=1).max() + np.linalg.norm(h, axis=1).max())

    def _clearance(self, pos=None, rot=None) -> float:
        """A lower bound on the distance between the gripper's boxes (the gripper at ``pos``,
        ``rot``; default: now) and the obstacles' (m): the largest gap along one of each pair's
        face normals, least over the pairs."""
        c0, r0, h0 = self._gripper_boxes(pos, rot)
        c1, r1, h1 = self._obstacles
        d = c1[None] - c0[:, None]  # (gripper, obstacle, 3)
        r01 = np.abs(np.matmul(r0.transpose(0, 2, 1)[:, None], r1[None]))  # |R0^T R1|
        sep0 = np.abs(np.matmul(d[..., None, :], r0[:, None])[..., 0, :]) - h0[:, None] - (r01 @ h1[None, :, :, None])[..., 0]
        sep1 = np.abs(np.matmul(d[..., None, :], r1[None])[..., 0, :]) - h1[None] - (h0[:, None, None, :] @ r01)[..., 0, :]
        return float(np.maximum(sep0.max(-1), sep1.max(-1)).min())

    def _still_clear(self, prev, now) -> bool:
        """Whether the gripper, having moved from pose ``prev`` to ``now``, is still farther from
        everything than the margin plus twice that motion (the next update moves about as far).
        Motion is accumulated since the last clearance computation, which is redone only when
        the accumulated motion has used up its slack."""
        step = self._motion(prev, now)
        self._travel += step
        if self._travel + 2 * step < self._slack:
            return True
        self._slack, self._travel = self._clearance() - FREE_MARGIN, 0.0
        return self._slack > 2 * step

    def _motion(self, prev, now) -> float:
        """The farthest any gripper point moved between two gripper poses (m)."""
        cos = (float(np.sum(prev[1] * now[1])) - 1) / 2
        angle = math.acos(min(max(cos, -1.0), 1.0))
        dx = now[0] - prev[0]
        return math.sqrt(float(dx @ dx)) + angle * self._grip_reach

    def _gripper_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self._gripper_xpos.copy(), self._gripper_xmat.copy()

    def _may_go_free(self) -> bool:
        """Tried once per controller period while simulating (step() checks the time); the
        gripper's motion over the last period is the allowance for the next kinematic update."""
        d = self.data
        self._next_try = d.time + self._update_dt
        other_ctrl = self._ctrl_other.tolist()
        steady, self._prev_other_ctrl = other_ctrl == self._prev_other_ctrl, other_ctrl
        prev, self._prev_pose = self._prev_pose, self._gripper_pose()
        if not steady or prev is None:
            return False
        if self._contact_count[0]:
            return False
        if np.abs(self._qvel_other).max(initial=0.0) > REST_SPEED or d.time < self._next_clear_try:
            return False
        self._fix_gripper_boxes()
        self._obstacles = self._geom_boxes(self._obstacle_geoms)
        self._slack, self._travel = -math.inf, 0.0
        if not self._still_clear(prev, self._prev_pose):
            # Too close to something: the clearance is worth computing again only as the gripper
            # draws away, so it is tried less often the longer it stays close (up to every 64 ms).
            # Simulating a few more steps than needed costs time, never accuracy.
            self._clear_fails = min(self._clear_fails + 1, MAX_CLEAR_BACKOFF)
            self._next_clear_try = d.time + (2 ** (self._clear_fails - 1) - 1) * self._update_dt
            return False
        self._clear_fails = 0
        self._frozen = (self._qpos_other.tolist(), other_ctrl)
        self._u, self._u_t, self._pose = self._ctrl_arm.copy(), d.time, self._prev_pose
        self._next_update, self._dt = d.time + self._update_dt, self.model.opt.timestep
        return True

    def _free_step(self) -> bool:
        """The kinematic step that updates the arm (once per controller period: nothing changes
        a target between controller ticks); False, out of free space with the state brought up
        to date, where this step must be simulated instead."""
        d = self.data
        if (self._qpos_other.tolist(), self._ctrl_other.tolist()) != self._frozen:  # something else moved
            self._leave()
            return False
        self._follow()
        self._u = self._ctrl_arm.copy()
        prev, self._pose = self._pose, self._gripper_pose()
        if not self._still_clear(prev, self._pose):
            self._leave()
            return False
        d.time += self._dt
        self.kinematic_steps += 1
        return True

    def _follow(self) -> None:
        """The arm joints' first-order response to the target held since the last update."""
        d = self.data
        k = math.exp(-(d.time - self._u_t) / self._servo_tau)
        q = self._u + (self._qpos_arm - self._u) * k
        self._qpos_arm[:] = q
        self._qvel_arm[:] = (self._u - q) / self._servo_tau
        self._qvel_other[:] = 0.0
        self._u_t = d.time
        self._next_update = d.time + self._update_dt
        mujoco.mj_kinematics(self.model, d)
        self._sensors_stale = True

    @property
    def in_free_space(self) -> bool:
        """Stepping kinematically now: the gripper touches nothing."""
        return self._free

    def sync(self) -> None:
        """Bring the arm's joints up to now before they are read (kinematic steps update them
        only with the controller)."""
        if self._free:
            self._follow()

    @property
    def servo_lag_s(self) -> float:
        """How far (s) the arm joints lag their servo targets at steady speed."""
        return self._servo_tau

    def path_clear(self, site: int, positions: np.ndarray, rotations: np.ndarray) -> bool:
        """Whether the gripper, its fingers as they are, stays farther than FREE_MARGIN plus
        COAST_MARGIN from everything while site ``site`` (on the gripper) passes through these
        poses (world, in order, close together) and between them. Only in free space (the
        fingers' boxes are fixed there)."""
        return self.clear_fraction(site, positions, rotations) >= 1.0

    def clear_fraction(self, site: int, positions: np.ndarray, rotations: np.ndarray) -> float:
        """How much of this path (0 to 1, by the distance gripper points move) is clear as
        ``path_clear`` means it: sphere tracing on the box clearance. From a pose with
        clearance c no gripper point reaches anything before it has moved c, so the next pose
        checked is the last within c of it. 0 where the twin is not in free space."""
        if not self._free or not self.coast_moves:
            return 0.0
        d, b = self.data, self._gripper_body
        rs = d.site_xmat[site].reshape(3, 3)
        rel_r = rs.T @ d.xmat[b].reshape(3, 3)
        rel_p = rs.T @ (d.xpos[b] - d.site_xpos[site])
        reach = float(np.linalg.norm(self._grip_c @ rel_r.T + rel_p, axis=1).max() + np.linalg.norm(self._grip_h, axis=1).max())
        rotations = np.asarray(rotations, float)
        pos_g = np.asarray(positions, float) + rotations @ rel_p
        rot_g = rotations @ rel_r
        cos = (np.einsum("nij,nij->n", rotations[:-1], rotations[1:]) - 1) / 2
        moved = np.linalg.norm(np.diff(positions, axis=0), axis=1) + np.arccos(np.clip(cos, -1, 1)) * reach
        along = np.concatenate([[0.0], np.cumsum(moved)])
        i, last = 0, len(along) - 1
        total = max(float(along[last]), 1e-12)
        while True:
            c = self._clearance(pos_g[i], rot_g[i]) - FREE_MARGIN - COAST_MARGIN
            if c <= 0:
                return float(along[i]) / total if i else 0.0
            if along[last] - along[i] < c:
                return 1.0
            j = int(np.searchsorted(along, along[i] + c, side="right")) - 1
            if j == i:  # closer than one pose spacing: leave it to the steps
                return float(along[i] + c) / total
            i = j

    def coast(self, t_end: float, q_arm) -> None:
        """Jump through free space to ``t_end`` (rounded up to a step) with the arm joints
        already at ``q_arm``, at rest: where a move whose path ``path_clear`` passed ends. The
        controllers still run at their due times on the way; nothing else is computed."""
        if not self._free:
            raise RuntimeError("twin: coast() only in free space")
        d, dt = self.data, self._dt
        q = np.asarray(q_arm, float)
        d.qpos[:6] = d.ctrl[:6] = q
        d.qvel[:6] = 0.0
        self._u = q.copy()
        mujoco.mj_kinematics(self.model, d)
        self._sensors_stale = True
        t0 = d.time
        n = max(math.ceil((t_end - t0) / dt - 1e-6), 0)
        last = t0 + (n - 1) * dt + 1e-12
        for p in self._periodic:
            if p.idle_in_coast and p.next_t <= last:
                p.next_t += (math.floor((last - p.next_t) / p.period) + 1) * p.period
        self._next_due = min((p.next_t for p in self._periodic), default=math.inf)
        while self._next_due <= last:  # what step() would have run, in order
            k = max(math.ceil((self._next_due - 1e-12 - t0) / dt), 0)
            if t0 + k * dt + 1e-12 < self._next_due:  # rounding
                k += 1
            d.time = t0 + k * dt
            self._run_due()
        d.time = t0 + n * dt
        self.kinematic_steps += n
        self.coasts += 1
        self._u_t, self._next_update = d.time, d.time
        self._pose, self._slack = self._gripper_pose(), -math.inf

    def coast_through(self, t_end: float, ticker: _Periodic) -> tuple[list[float], list[float]]:
        """Step on through free space to the step time ``t_end`` with the arm still moving,
        scheduling as ``step()`` would (the same times, step by step) but computing nothing:
        the other callbacks run at their due steps, idle controllers are skipped, and
        ``ticker``'s (the arm's) ticks are not run but returned, with the times of the
        kinematic updates on the way. The arm then sets where they leave it
        (``set_arm_motion``). Only where nothing can be touched on the way (the arm checks
        its path)."""
        if not self._free:
            raise RuntimeError("twin: coast_through() only in free space")
        d, dt = self.data, self._dt
        t, next_update = float(d.time), self._next_update
        ticks: list[float] = []
        updates: list[float] = []
        n = 0
        while t < t_end - 1e-12:
            if t + 1e-12 >= self._next_due:  # what _run_due() would run at this step
                for p in self._periodic:
                    if t + 1e-12 >= p.next_t:
                        if p is ticker:
                            ticks.append(t)
                        elif not p.idle_in_coast:
                            d.time = t
                            p.fn()
                        p.next_t += p.period
                self._next_due = min((p.next_t for p in self._periodic), default=math.inf)
            if t >= next_update:  # a kinematic update (_free_step) at this step
                updates.append(t)
                next_update = t + self._update_dt
            t += dt
            n += 1
        d.time = t
        self.kinematic_steps += n
        self.coasts += 1
        return ticks, updates

    def set_arm_motion(self, q, qvel, u_held, ctrl, last_update: float) -> None:
        """The arm's joints moving as the kinematic steps would have left them now: at ``q``
        with ``qvel``, following the target ``u_held`` taken at the update at ``last_update``,
        its servos commanded ``ctrl``; the next update keeps the steps' schedule."""
        d = self.data
        d.qpos[:6], d.qvel[:6], d.ctrl[:6] = q, qvel, ctrl
        self._u = np.array(u_held, float)
        self._u_t = float(d.time)
        self._next_update = last_update + self._update_dt
        mujoco.mj_kinematics(self.model, d)
        self._sensors_stale = True
        self._pose, self._slack = self._gripper_pose(), -math.inf

    def _leave(self) -> None:
        self._follow()
        self._free, self._prev_pose = False, None

    def sensordata(self) -> np.ndarray:
        """The sensors' readings now; after kinematic steps, the static ones for the pose."""
        m, d = self.model, self.data
        if self._sensors_stale:
            mujoco.mj_comPos(m, d)
            mujoco.mj_comVel(m, d)
            d.qacc[:] = 0.0
            mujoco.mj_rnePostConstraint(m, d)
            mujoco.mj_sensorAcc(m, d)
            self._sensors_stale = False
        return d.sensordata

    def advance(self, dt: float) -> None:
        d = self.data
        end = d.time + dt - 1e-12
        while d.time < end:
            self.step()

    def gripper_contact_force(self) -> float:
        """Largest contact normal force between the gripper and anything else (N)."""
        d = self.data
        if not self._contact_count[0] or d.ncon == 0:
            return 0.0
        # A plain loop: a dozen contacts, and numpy's per-call cost is most of this otherwise.
        c, mine, efc, best = d.contact, self._is_gripper_list, d.efc_force, 0.0
        for (a, b), adr in zip(c.geom.tolist(), c.efc_address.tolist()):
            if mine[a] != mine[b]:
                # With elliptic cones the first constraint row of a contact is its normal force.
                f = abs(efc[adr])
                if f > best:
                    best = f
        return float(best)

    def warnings(self) -> dict[str, int]:
        """MuJoCo's warnings since the last reset, by kind ("BADQACC": 3), none when healthy. A
        run with any is not trusted blindly: the trial logs them per episode and the bench
        counts them."""
        return {mujoco.mjtWarning(k).name.removeprefix("mjWARN_"): int(w.number)
                for k, w in enumerate(self.data.warning) if w.number}

    def cycle_contact_force(self) -> float:
        """The gripper's contact force (N) averaged over the physics steps since the last call:
        what a controller sampling once per cycle can estimate from its joint currents. A single
        step's impulse (a tipped object landing back against a finger: 190 N for 2 ms, 5 N
        around it) is not a force the arm could have felt, nor one a UR stops on."""
        n, self._force_steps = self._force_steps, 0
        total, self._force_sum = self._force_sum, 0.0
        return total / n if n else 0.0

    def site_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        self.sync()
        s = self.model.site(name).id
        return self.data.site_xpos[s].copy(), self.data.site_xmat[s].reshape(3, 3).copy()



