"""A UR5 arm as its controller moves it, for the controller emulator: UR's DH kinematics (the
joints and the TCP pose always agree), the joint limits, and moveL's trapezoid in tool space
(accelerate, cruise, decelerate along the line; the orientation slerped by the same fraction).
A stop decelerates along the path at the stop's rate, as stopl does.

Time is the controller's: ``advance(dt)`` is called once a controller cycle, so the plant runs
on whatever clock drives the controller.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..ur5 import UR5_DH

JOINT_LIMIT_RAD = 2 * math.pi  # every UR5 joint turns +-360 degrees
# A tool pointing down above the table in front of the base, elbow up.
HOME_Q = (math.pi, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)


def _frames(q, tcp_offset: float) -> list[np.ndarray]:
    """Base-to-joint transforms (standard DH), the last one the TCP ``tcp_offset`` along the
    flange's z."""
    t, out = np.eye(4), [np.eye(4)]
    for (d, a, alpha), th in zip(UR5_DH, q):
        ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(alpha), math.sin(alpha)
        t = t @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d],
                          [0, 0, 0, 1.0]])
        out.append(t)
    tool = np.eye(4)
    tool[2, 3] = tcp_offset
    out[-1] = t @ tool
    return out


def forward(q, tcp_offset: float) -> np.ndarray:
    return _frames(q, tcp_offset)[-1]


def pose_of(t: np.ndarray) -> np.ndarray:
    return np.concatenate([t[:3, 3], Rotation.from_matrix(t[:3, :3]).as_rotvec()])


def _error(t: np.ndarray, target_pos: np.ndarray, target_rot: np.ndarray) -> np.ndarray:
    """Position and orientation error (rotation vector of target * current^-1)."""
    r = target_rot @ t[:3, :3].T
    c = min(max((np.trace(r) - 1.0) / 2.0, -1.0), 1.0)
    angle = math.acos(c)
    if angle > 3.0:  # near a half turn the skew part vanishes: let scipy find the axis
        w = Rotation.from_matrix(r).as_rotvec()
    else:
        k = 0.5 if angle < 1e-9 else angle / (2.0 * math.sin(angle))
        w = k * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return np.concatenate([target_pos - t[:3, 3], w])


def inverse(pose, q_seed, tcp_offset: float, iters: int = 20, tol: float = 1e-12) -> np.ndarray | None:
    """Joints that put the TCP at ``pose``, found from ``q_seed`` by Newton steps on the
    geometric Jacobian (the seed is the previous cycle's joints, so one or two steps usually
    suffice); None if it does not converge, as get_inverse_kin fails on the controller."""
    q, target = np.array(q_seed, float), np.asarray(pose, float)
    target_rot = Rotation.from_rotvec(target[3:]).as_matrix()
    jac = np.empty((6, 6))
    for _ in range(iters):
        frames = np.array(_frames(q, tcp_offset))
        e = _error(frames[-1], target[:3], target_rot)
        if e @ e < tol:
            return q
        z, o = frames[:6, :3, 2], frames[:6, :3, 3]
        jac[:3] = np.cross(z, frames[-1, :3, 3] - o).T
        jac[3:] = z.T
        q = q + np.linalg.solve(jac.T @ jac + 1e-9 * np.eye(6), jac.T @ e)
    return None


class UR5Plant:
    """The arm behind the emulated controller. ``move_linear`` starts a moveL; ``advance`` moves
    it one cycle; ``stop`` decelerates. A target outside the reach or past a joint limit halts
    the arm with the controller's reason (``fault``)."""

    def __init__(self, q=HOME_Q, tcp_offset: float = 0.0):
        self.tcp_offset = tcp_offset
        self._q = np.array(q, float)
        self._seg: tuple | None = None  # (start pose, target pose, slerp, length, v, a)
        self._s = self._v = 0.0
        self._decel: float | None = None
        self.fault: str | None = None
        self.stalled = False  # a jammed joint or a held brake: the move never gets anywhere

    def pose(self) -> list[float]:
        return list(pose_of(forward(self._q, self.tcp_offset)))

    def q(self) -> list[float]:
        return list(self._q)

    def speed(self) -> float:
        return self._v if self._seg is not None else 0.0

    def moving(self) -> bool:
        return self._seg is not None

    def move_linear(self, pose, speed: float, accel: float) -> None:
        start = np.array(self.pose())
        target = np.asarray(pose, float)
        rots = Rotation.from_rotvec([start[3:], target[3:]])
        # The path's length in metres; a turn counts as the arc of a point 0.1 m off the tool
        # axis (the emulator's choice), so a pure rotation takes time too.
        turn = (rots[0].inv() * rots[1]).magnitude()
        length = max(float(np.linalg.norm(target[:3] - start[:3])), 0.1 * float(turn))
        self._seg = (start, target, Slerp([0.0, 1.0], rots), length, speed, accel)
        self._s, self._v, self._decel, self.fault = 0.0, 0.0, None, None

    def stop(self, decel: float) -> None:
        if self.stalled:  # it was not moving: there is nothing to brake
            self.halt()
        elif self._seg is not None:
            self._decel = max(decel, 1e-3)

    def clear_fault(self) -> None:
        """The protective stop's cause is gone once the stop is unlocked."""
        self.fault = None

    def halt(self) -> None:
        """An immediate stop (a safety stop, the program killed): the arm brakes where it is."""
        self._seg, self._v, self._decel = None, 0.0, None

    def advance(self, dt: float) -> None:
        if self._seg is None or self.stalled:
            return
        start, target, slerp, length, vmax, accel = self._seg
        if self._decel is not None:
            v = max(self._v - self._decel * dt, 0.0)
        else:
            to_go = length - self._s
            v_brake = math.sqrt(max(2 * accel * to_go, 0.0))
            v = min(self._v + accel * dt, vmax, v_brake)
            if to_go > 0 and v <= 0:
                v = min(accel * dt, to_go / dt)
        self._s = min(self._s + 0.5 * (self._v + v) * dt, length)
        self._v = v
        u = 1.0 if length <= 1e-9 else self._s / length
        pose = np.concatenate([start[:3] + u * (target[:3] - start[:3]), slerp([u])[0].as_rotvec()])
        q = inverse(pose, self._q, self.tcp_offset)
        if q is None or np.any(np.abs(q) > JOINT_LIMIT_RAD):
            self.fault = ("the target is out of reach" if q is None else
                          f"joint {int(np.argmax(np.abs(q) > JOINT_LIMIT_RAD))} would pass its limit")
            self.halt()
            return
        self._q = q
        if u >= 1.0 or (self._decel is not None and v <= 0):
            self._seg, self._v, self._decel = None, 0.0, None
