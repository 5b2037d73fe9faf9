# long: the arm's ur_rtde-shaped interface on the twin with its motion, contact-stop and fault model in one class
"""The twin's UR5: Cartesian linear moves through IK onto joint position servos at 125 Hz,
asynchronous moves that ``stop()`` interrupts, and a protective stop when the gripper presses
on anything harder than the configured force over a controller cycle, which blocks motion until
cleared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from drivers.interfaces import Arm, DeviceError, ProtectiveStop, SafetyState

from .sim import TwinSim

CONTROL_DT = 0.008  # CB3 RTDE rate
COAST_PATH_STEP = 0.002  # m of gripper motion between the poses a coasted path is checked at
COAST_IK_STEP = 0.03  # m of it between the IK's waypoints along a coasted path
COAST_RETRY_S = 0.1  # a move that could not coast tries again after this long
COAST_REACH = 0.3  # m, more than any gripper point's distance from the TCP: spaces a turning path's poses
MONITOR_MIN_S = 0.05  # a monitored stretch that could coast for less than this is stepped
SETTLED_LAGS = 8  # servo lags after the speed ramp: the joints' lag behind the target is steady by then


def _quat(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def _rotvec(r: np.ndarray) -> list[float]:
    """The rotation vector of a rotation matrix, through MuJoCo's quaternion: the emulated
    controller reads the TCP pose at 500 Hz, and scipy's Rotation costs about 20 times as much
    per call (112 against 6 us here)."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, float).ravel())
    w, v = q[0], q[1:]
    if w < 0:
        w, v = -w, -v
    n = math.sqrt(float(v @ v))
    if n < 1e-12:
        return [2.0 * float(x) for x in v]
    k = 2.0 * math.atan2(n, w) / n
    return [k * float(x) for x in v]


def _quat_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit (w, x, y, z) quaternions, shape (n, 3, 3)."""
    w, x, y, z = q.T
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1).reshape(-1, 3, 3)


def _slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    dot = float(q0 @ q1)
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + u * (q1 - q0)
        return q / np.linalg.norm(q)
    th = math.acos(dot)
    return (math.sin((1 - u) * th) * q0 + math.sin(u * th) * q1) / math.sin(th)


@dataclass
class _Segment:
    """A straight line with a trapezoidal speed profile (distance along the path vs time)."""

    p0: np.ndarray
    p1: np.ndarray
    q0: np.ndarray  # orientations as (w, x, y, z) quaternions
    q1: np.ndarray
    length: float
    speed: float
    accel: float
    t0: float
    stop_from: tuple[float, float, float] | None = None  # (t, s, v) where a stop began
    decel: float = 0.0

    def _s_nominal(self, tau: float) -> tuple[float, float]:
        v, a, L = self.speed, self.accel, self.length
        ta = v / a
        if L < v * ta:  # triangular
            ta = math.sqrt(L / a)
            v = a * ta
        tc = max(L - v * ta, 0.0) / v if v > 0 else 0.0
        if tau <= ta:
            return 0.5 * a * tau * tau, a * tau
        if tau <= ta + tc:
            return 0.5 * a * ta * ta + v * (tau - ta), v
        td = min(tau - ta - tc, ta)
        s = 0.5 * a * ta * ta + v * tc + v * td - 0.5 * a * td * td
        return min(s, L), max(v - a * td, 0.0)

    def at(self, t: float) -> tuple[float, float, bool]:
        """Distance, speed and whether the segment is finished, at time t."""
        if self.stop_from is not None:
            ts, ss, vs = self.stop_from
            dt = t - ts
            if dt >= vs / self.decel:
                return min(ss + vs * vs / (2 * self.decel), self.length), 0.0, True
            return min(ss + vs * dt - 0.5 * self.decel * dt * dt, self.length), vs - self.decel * dt, False
        s, v = self._s_nominal(t - self.t0)
        return s, v, s >= self.length - 1e-12 and v <= 1e-9

    def duration(self) -> float:
        """Seconds from t0 to the end of the nominal profile."""
        v, a, L = self.speed, self.accel, self.length
        ta = v / a
        if L < v * ta:
            return 2 * math.sqrt(L / a)
        return 2 * ta + (L - v * ta) / v

    def poses(self, s0: float, n: int, s1: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``n`` poses (positions, (w, x, y, z) quaternions) evenly along the path from distance
        s0 to s1 (default: its end)."""
        u1 = 1.0 if s1 is None or self.length <= 0 else min(s1 / self.length, 1.0)
        u = np.linspace(s0 / self.length if self.length > 0 else 1.0, u1, n)
        pos = self.p0 + u[:, None] * (self.p1 - self.p0)
        if self.q0 is self.q1:
            return pos, np.repeat(self.q0[None], n, axis=0)
        q0, q1 = self.q0, self.q1 if self.q0 @ self.q1 >= 0 else -self.q1
        th = math.acos(min(float(q0 @ q1), 1.0))
        if th < 1e-3:
            q = q0 + u[:, None] * (q1 - q0)
        else:
            q = (np.sin((1 - u) * th)[:, None] * q0 + np.sin(u * th)[:, None] * q1) / math.sin(th)
        return pos, q / np.linalg.norm(q, axis=1, keepdims=True)

    def pose(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        u = 0.0 if self.length <= 0 else min(max(s / self.length, 0.0), 1.0)
        if self.q0 is self.q1:  # no rotation
            return self.p0 + u * (self.p1 - self.p0), self.q0
        return self.p0 + u * (self.p1 - self.p0), _slerp(self.q0, self.q1, u)


class TwinArm(Arm):
    """Implements :class:`drivers.interfaces.Arm` on the twin."""

    name = "twin arm"
    rot_length = 0.2  # metres of path per radian of pure rotation, for the speed profile

    def __init__(self, sim: TwinSim, *, force_limit_n: float = 80.0, max_speed: float = 1.0,
                 max_accel: float = 3.0):
        self.sim = sim
        self.force_limit_n = force_limit_n
        self.max_speed = max_speed
        self.max_accel = max_accel
        self._connected = False
        self._seg: _Segment | None = None
        self._settle: tuple[np.ndarray, np.ndarray, int] | None = None  # final pose, ticks left
        self._fault: str | None = None
        self._safety = SafetyState.NORMAL
        self._ik = mujoco.MjData(sim.model)
        self._tcp = sim.model.site("tcp").id
        # Views into the IK's MjData, which keeps its buffers: the binding's lookups cost as much
        # as the arithmetic at 125 Hz.
        self._ik_views = (self._ik.qpos[:6], self._ik.site_xmat[self._tcp], self._ik.site_xpos[self._tcp])
        self._q_cmd = sim.data.qpos[:6].copy()
        self._ctrl = sim.data.ctrl[:6]  # a kept view: written every tick
        self._jac = np.zeros((6, sim.model.nv))
        self._damping = 1e-6 * np.eye(6)
        self._q_lo, self._q_hi = sim.model.jnt_range[:6, 0].copy(), sim.model.jnt_range[:6, 1].copy()
        self._cur_q, self._rot_err, self._werr = np.zeros(4), np.zeros(3), np.zeros(3)
        self._err, self._a, self._x = np.zeros(6), np.zeros((6, 6)), np.zeros(6)
        self._jac_age = 1 << 30  # nothing factored yet
        self._coast_try_t = self._settled_t = math.inf
        self._ticker = sim.every(CONTROL_DT, self._tick, idle_in_coast=True)
        sim.mover = self

    # ----- Device -------------------------------------------------------------------------
    def connect(self) -> None:
        self._connected = True
        self._q_cmd = self.sim.data.qpos[:6].copy()

    def close(self) -> None:
        if self._connected and self.is_moving():
            self.stop()
        self._connected = False

    @property
    def connected(self) -> bool:
        return self._connected

    # ----- Arm ----------------------------------------------------------------------------
    def tcp_pose(self) -> list[float]:
        self._require_connected()
        p, r = self.sim.site_pose("tcp")
        return [*map(float, p), *_rotvec(r)]

    def joint_positions(self) -> list[float]:
        self._require_connected()
        self.sim.sync()
        return [float(q) for q in self.sim.data.qpos[:6]]

    def move_linear(self, pose, speed: float, accel: float, *, wait: bool = True) -> None:
        self._require_connected()
        self._check_safety()
        if not (0 < speed <= self.max_speed and 0 < accel <= self.max_accel):
            raise DeviceError(f"{self.name}: speed {speed} m/s / accel {accel} m/s^2 outside "
                              f"(0, {self.max_speed}] / (0, {self.max_accel}]")
        pose = np.asarray(pose, float)
        if pose.shape != (6,) or not np.isfinite(pose).all():
            raise DeviceError(f"{self.name}: pose must be 6 finite numbers [x, y, z, rx, ry, rz]")
        p0, q0 = self._commanded_pose()
        q1 = _quat(Rotation.from_rotvec(pose[3:]))
        angle = 2 * math.acos(min(abs(float(q0 @ q1)), 1.0))
        if angle < 1e-6:
            q1 = q0
        length = max(float(np.linalg.norm(pose[:3] - p0)), angle * self.rot_length)
        self._seg = _Segment(p0, pose[:3].copy(), q0, q1, length, speed, accel, self.sim.t)
        self._settle = None
        self._coast_try_t = self.sim.t
        if wait:
            while self.is_moving():
                if self._coast():
                    continue
                self.sim.advance(CONTROL_DT)
                self._check_safety()
            self._check_fault()

    def _coast(self) -> bool:
        """Finish a waited-for move at once where the twin is in free space and the rest of
        its path is clear of everything (``TwinSim.path_clear``, from a little behind the
        commanded point: the joints lag it): the IK follows the path in COAST_IK_STEP steps,
        with the damped least squares that tracks it at 125 Hz (so the joints end on the same
        branch), and the twin jumps to the move's end with the arm there at rest. A stepped
        move ends the same but for the servo lag's last millimetre, which it works off over
        the next tenth of a second. False, with nothing changed, where that cannot be done."""
        seg, sim = self._seg, self.sim
        if seg is None or seg.stop_from is not None or not sim.in_free_space or sim.t < self._coast_try_t:
            return False
        t_end = seg.t0 + seg.duration()
        if t_end - sim.t < 2 * CONTROL_DT:
            return False
        s_now, _, _ = seg.at(sim.t)
        s_back = max(s_now - 3 * sim.servo_lag_s * seg.speed, 0.0)
        left = (seg.length - s_back) / max(seg.length, 1e-9)
        turn = 2 * math.acos(min(abs(float(seg.q0 @ seg.q1)), 1.0))
        span = left * (float(np.linalg.norm(seg.p1 - seg.p0)) + turn * COAST_REACH)
        pos, quats = seg.poses(s_back, max(math.ceil(span / COAST_PATH_STEP), 1) + 1)
        if not sim.path_clear(self._tcp, pos, _quat_matrices(quats)):
            self._coast_try_t = sim.t + COAST_RETRY_S
            return False
        saved = self._q_cmd.copy()
        for p, q in zip(*seg.poses(s_now, max(math.ceil(span / COAST_IK_STEP), 1) + 1)):
            self._ik_step(p, q)
        self._jac_age = 1 << 30
        for _ in range(40):
            if self._ik_step(seg.p1, seg.q1) < 1e-5:
                break
        else:  # let the stepped move find and report what stops it
            self._q_cmd = saved
            return False
        self._seg, self._settle = None, (seg.p1, seg.q1, 40)
        sim.coast(t_end, self._q_cmd)
        return True

    def monitor_window(self) -> float | None:
        """The latest time a monitored move (a sweep, a guarded descent: not waited for, its
        sensor read sample by sample) may coast to from now, for a stream that can hand over
        the samples on the way (``TwinStream.read_until``): within the move's constant-speed
        stretch, once the servo lag has settled after the ramp, and only as far as
        ``TwinSim.clear_fraction`` proves the path clear (so nothing is touched on the way and
        every sample is the sensor's at rest). None where it may not."""
        seg, sim = self._seg, self.sim
        now = sim.t
        if seg is None or seg.stop_from is not None or self._settle is not None or now < self._coast_try_t \
                or not sim.in_free_space:
            return None
        v, a = seg.speed, seg.accel
        ta = v / a
        if seg.length <= v * ta or seg.q0 is not seg.q1:  # no constant-speed stretch, or the tool turns
            self._coast_try_t = math.inf
            return None
        # The stretch may start anywhere, but must reach where the joints' lag is steady (see
        # coast_monitored) and end before the ramp down.
        self._settled_t = seg.t0 + ta + SETTLED_LAGS * sim.servo_lag_s
        t_lo = max(self._settled_t, now + MONITOR_MIN_S)
        t_hi = seg.t0 + seg.duration() - ta - 2 * CONTROL_DT
        if t_hi < t_lo:
            self._coast_try_t = math.inf
            return None
        s_now, s_hi = seg.at(now)[0], seg.at(t_hi)[0]
        s_back = max(s_now - 3 * sim.servo_lag_s * v, 0.0)  # the joints lag the command
        pos, quats = seg.poses(s_back, max(math.ceil((s_hi - s_back) / COAST_PATH_STEP), 1) + 1, s_hi)
        s_clear = s_back + sim.clear_fraction(self._tcp, pos, _quat_matrices(quats)) * (s_hi - s_back)
        # The commanded point may go as far as the path is clear: the joints follow behind it.
        t_end = min(t_hi, seg.t0 + ta + (s_clear - v * ta / 2) / v)
        if t_end < t_lo:
            self._coast_try_t = now + COAST_RETRY_S
            return None
        return t_end

    def coast_monitored(self, t_end: float) -> None:
        """Coast the monitored move to ``t_end`` (within ``monitor_window``'s answer, a step
        time) with the arm where the 125 Hz loop and the servos would have it; a stretch
        stopped before the lag is steady, or very short, is stepped instead. The twin's
        schedule is replayed (``TwinSim.coast_through``); the targets of the last ticks are
        the IK's solutions at their waypoints (reached along the path, so the joints stay on
        their branch); the joints follow them as a first-order servo behind a target moving at
        constant speed does: ``q = w - (w - w_prev) / (1 - exp(-dt / lag))`` at an update,
        relaxing towards ``w`` since. What differs from the steps is the IK's per-tick
        tracking error (its one iteration a tick) and the ramp's curvature in joint space:
        micrometres."""
        seg, sim = self._seg, self.sim
        if t_end < max(self._settled_t, sim.t + MONITOR_MIN_S):
            # Stopped early in the stretch (its samples are handed over; the steps take none):
            # where the lag is not yet steady, the steps bring the arm there, exactly.
            sim.advance(t_end - sim.t)
            return
        ticks, updates = sim.coast_through(t_end, self._ticker)
        if len(updates) < 2 or not ticks or ticks[0] > updates[-2] + 1e-12:
            raise RuntimeError("twin arm: a monitored coast too short to set the joints (see MONITOR_MIN_S)")

        def target_at(t: float) -> float:  # the latest tick at or before t (a tick runs before an update)
            return max(x for x in ticks if x <= t + 1e-12)

        t_prev, t_held, t_last = target_at(updates[-2]), target_at(updates[-1]), ticks[-1]
        s_from = seg.at(t_prev)[0]
        s_was = seg.at(ticks[0] - CONTROL_DT)[0]
        n = max(math.ceil((s_from - s_was) / COAST_IK_STEP), 1) + 1
        for p, q in zip(*seg.poses(s_was, n, s_from)):
            self._ik_step(p, q)
        self._jac_age = 1 << 30
        targets = {}
        for t in sorted({t_prev, t_held, t_last}):
            p, q = seg.pose(seg.at(t)[0])
            for _ in range(40):
                if self._ik_step(p, q) < 1e-10:
                    break
            targets[t] = self._q_cmd.copy()
        w_prev, w = targets[t_prev], targets[t_held]
        tau = sim.servo_lag_s
        e = math.exp(-(updates[-1] - updates[-2]) / tau)
        q_update = w - (w - w_prev) / (1.0 - e)
        q = w + (q_update - w) * math.exp(-(sim.t - updates[-1]) / tau)
        self._q_cmd = targets[t_last]
        self._jac_age = 1 << 30
        sim.set_arm_motion(q, (w - q) / tau, w, self._q_cmd, updates[-1])

    def stop(self, decel: float = 2.0) -> None:
        seg = self._seg
        if seg is None or seg.stop_from is not None:
            return
        s, v, done = seg.at(self.sim.t)
        if done:
            return
        seg.stop_from, seg.decel = (self.sim.t, s, v), max(decel, 1e-3)

    def is_moving(self) -> bool:
        return self._seg is not None or self._settle is not None

    def _check_fault(self) -> None:
        if self._fault is not None:
            msg, self._fault = self._fault, None
            raise DeviceError(f"{self.name}: {msg}")

    def safety_state(self) -> SafetyState:
        return self._safety

    def clear_protective_stop(self) -> None:
        if self._safety is SafetyState.PROTECTIVE_STOP:
            self._safety = SafetyState.NORMAL
            self._q_cmd = self.sim.data.qpos[:6].copy()

    # ----- the servo loop -----------------------------------------------------------------
    def _check_safety(self) -> None:
        self._check_fault()
        if self._safety is SafetyState.PROTECTIVE_STOP:
            raise ProtectiveStop(f"{self.name}: protective stop (gripper contact over "
                                 f"{self.force_limit_n:.0f} N); clear it before moving")

    def _commanded_pose(self) -> tuple[np.ndarray, np.ndarray]:
        d = self._ik
        d.qpos[:] = self.sim.data.qpos
        d.qpos[:6] = self._q_cmd
        mujoco.mj_kinematics(self.sim.model, d)
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, d.site_xmat[self._tcp])
        return d.site_xpos[self._tcp].copy(), q

    def _ik_step(self, p: np.ndarray, q: np.ndarray, iters: int = 2, jac_reuse: int = 0) -> float:
        """Damped least squares from the last command towards the waypoint (warm-started at
        125 Hz, so two iterations converge); returns the remaining pose error, joint limits
        respected. ``jac_reuse``: ticks a factored Jacobian may be reused for while tracking
        (the joints move little per tick and the error is fed back, so it still converges)."""
        m, d = self.sim.model, self._ik
        cur_q, rot_err, err, tcp = self._cur_q, self._rot_err, self._err, self._tcp
        a, x = self._a, self._x
        qpos, xmat, xpos = self._ik_views
        err_norm = math.inf
        for _ in range(iters):
            qpos[:] = self._q_cmd
            mujoco.mj_kinematics(m, d)
            mujoco.mju_mat2Quat(cur_q, xmat)
            mujoco.mju_subQuat(rot_err, q, cur_q)
            np.subtract(p, xpos, out=err[:3])
            # mju_subQuat gives the rotation in the current frame; the Jacobian wants it in the world's
            mujoco.mju_rotVecQuat(self._werr, rot_err, cur_q)
            err[3:] = self._werr
            err_norm = math.sqrt(err @ err)
            if err_norm < 1e-7:
                break
            j = self._jac[:, :6]
            if self._jac_age >= jac_reuse:
                mujoco.mj_comPos(m, d)
                mujoco.mj_jacSite(m, d, self._jac[:3], self._jac[3:], tcp)
                np.matmul(j, j.T, out=a)
                a += self._damping
                mujoco.mju_cholFactor(a, 0.0)
                self._jac_age = 0
            else:
                self._jac_age += 1
            mujoco.mju_cholSolve(x, a, err)
            q_new = self._q_cmd + j.T @ x
            np.maximum(q_new, self._q_lo, out=q_new)
            self._q_cmd = np.minimum(q_new, self._q_hi, out=q_new)
        return err_norm

    def _tick(self) -> None:
        force = self.sim.cycle_contact_force()  # read every tick: it averages since the last one
        if self._safety is SafetyState.NORMAL and force > self.force_limit_n:
            self._safety = SafetyState.PROTECTIVE_STOP
            self._seg = self._settle = None
            self._q_cmd = self.sim.data.qpos[:6].copy()
        seg = self._seg
        if seg is not None:
            s, _, done = seg.at(self.sim.t)
            p, q = seg.pose(s)
            self._ik_step(p, q, iters=1, jac_reuse=3)  # the waypoint moves a little per tick: one step tracks it
            if done:
                self._seg = None
                self._settle = (p, q, 40)
        elif self._settle is not None:
            # Keep solving for the final pose until it converges (or give up and say why: a
            # joint limit or a singularity, as a real controller would refuse the move).
            p, q, left = self._settle
            err = self._ik_step(p, q)
            if err < 1e-5:
                self._settle = None
            elif left <= 1:
                self._settle = None
                self._fault = (f"could not reach the commanded pose (IK error {err:.4f}: a joint limit or a "
                               "singularity on the way)")
            else:
                self._settle = (p, q, left - 1)
        self._ctrl[:] = self._q_cmd
