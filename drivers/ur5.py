# long: one driver's connection, motion, stop and recovery protocol against ur_rtde; split, its locks and state would be shared across files
"""The lab's UR5 (CB3) over ur_rtde, behind the ``Arm`` interface.

A CB3 has no moveUntilContact, so contact stops are the caller's loop: an asynchronous moveL,
the contact detector polled at the sensor rate, ``stop()`` - see
``trials.executor.DeviceExecutor``. This class adds what must hold for every motion whoever
calls it, written against ur_rtde 1.6's control script and client:

* the workspace box and the speed/acceleration caps, checked before a command is sent;
* the start of an asynchronous move: the async register reads "not running" until the script
  picks the command up, so a move counts as started only once the register's operation id
  changes (a move too short to be seen running still changes it);
* a script that dies without a protective stop leaves the register reading "running": every
  poll also asks ``isProgramRunning()``, every move has a deadline from its length and speed,
  and a move that ends away from its target (the script was restarted under it) is an error;
* stops are asynchronous stopL calls polled until they end (a synchronous stopL runs the
  script's joint-space stopj until an asynchronous stop has set the stop type to linear);
* every safety mode the controller reports (protective, safeguard and emergency stops, faults,
  violations, recovery and reduced mode) refuses motion with its own error;
* the RTDE watchdog, which lives in the control script: armed after every script start
  (connect, our reconnect, the unlock's re-upload, and ur_rtde's own reconnect, which the
  kicker notices as the script running again) and re-armed every ``rearm_s`` besides;
* each interface reconnected alone (reconnecting the control interface re-uploads the script,
  which would kill a running move), and one lock per interface, so the watchdog kicker never
  waits behind a slow call on another interface;
* ur_rtde's ``RuntimeError`` turned into this project's ``DeviceError`` subclasses.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

from .clock import SYSTEM_CLOCK, Clock
from .interfaces import (Arm, ConnectionLost, DeviceError, EmergencyStop, MotionOutsideLimits, ProtectiveStop,
                         SafetyState, SafetyStop)


# The most ur_rtde 1.6 lets moveL ask for (rtde_control_interface.h: UR_TOOL_VELOCITY_MAX,
# UR_TOOL_ACCELERATION_MAX); it refuses more with an exception, after the motion was planned.
UR_TOOL_SPEED_MAX = 3.0  # m/s
UR_TOOL_ACCEL_MAX = 150.0  # m/s^2


@dataclass(frozen=True)
class UR5Limits:
    """TCP box ``(xmin, xmax, ymin, ymax, zmin, zmax)`` in the robot base frame (m) and caps.
    The defaults are the lab's (``trials.limits.MotionLimits`` and lab.toml take them from here)."""

    workspace: tuple[float, float, float, float, float, float] = (0.2, 0.85, -0.4, 0.4, -0.005, 0.45)
    max_speed: float = 0.25  # m/s
    max_accel: float = 1.0  # m/s^2

    def __post_init__(self):
        if not 0 < self.max_speed <= UR_TOOL_SPEED_MAX:
            raise ValueError(f"max_speed {self.max_speed} m/s outside (0, {UR_TOOL_SPEED_MAX}] (ur_rtde's moveL bound)")
        if not 0 < self.max_accel <= UR_TOOL_ACCEL_MAX:
            raise ValueError(f"max_accel {self.max_accel} m/s^2 outside (0, {UR_TOOL_ACCEL_MAX}] (ur_rtde's moveL bound)")

    def check(self, name: str, pose, speed: float, accel: float) -> None:
        x0, x1, y0, y1, z0, z1 = self.workspace
        if len(pose) != 6:
            raise MotionOutsideLimits(f"{name}: a pose is [x, y, z, rx, ry, rz], got {len(pose)} values")
        x, y, z = pose[:3]
        if not (x0 <= x <= x1 and y0 <= y <= y1 and z0 <= z <= z1):
            raise MotionOutsideLimits(f"{name}: TCP target ({x:.3f}, {y:.3f}, {z:.3f}) m is outside the workspace "
                                      f"{self.workspace}")
        if not 0 < speed <= self.max_speed:
            raise MotionOutsideLimits(f"{name}: speed {speed} m/s outside (0, {self.max_speed}]")
        if not 0 < accel <= self.max_accel:
            raise MotionOutsideLimits(f"{name}: acceleration {accel} m/s^2 outside (0, {self.max_accel}]")

    def contains(self, pose) -> bool:
        x0, x1, y0, y1, z0, z1 = self.workspace
        return x0 <= pose[0] <= x1 and y0 <= pose[1] <= y1 and z0 <= pose[2] <= z1


# getSafetyStatusBits(): bit -> state, the most severe first.
_SAFETY_BITS = ((5, SafetyState.EMERGENCY_STOP), (6, SafetyState.EMERGENCY_STOP), (7, SafetyState.EMERGENCY_STOP),
                (8, SafetyState.VIOLATION), (9, SafetyState.FAULT), (2, SafetyState.PROTECTIVE_STOP),
                (4, SafetyState.SAFEGUARD_STOP), (3, SafetyState.RECOVERY), (1, SafetyState.REDUCED),
                (0, SafetyState.NORMAL))
_SAFETY_HINT = {
    SafetyState.SAFEGUARD_STOP: "a safeguard input (light curtain, door) is open; close it and reset on the pendant",
    SafetyState.FAULT: "the controller reports a fault; read the pendant's log and restart the arm",
    SafetyState.VIOLATION: "a safety limit was violated; read the pendant's log and restart the arm",
    SafetyState.RECOVERY: "the arm is in recovery mode (a joint past its limit); move it back on the pendant",
    SafetyState.REDUCED: "reduced mode (a safety plane or the reduced-mode input) changes the speed limits the "
                         "contact stop is tuned for; leave it first",
}
ARRIVAL_TOL_M = 0.005  # a finished move must end this close to its target
ARRIVAL_SETTLED_M = 0.001  # a finished move read farther than this from its target may be a trailing read
ARRIVAL_WAIT_S = 0.5  # how long the receive interface's pose may trail a finished move

# UR5 CB3 standard DH (m, rad): d, a, alpha per joint (UR's published parameters).
UR5_DH = (
    (0.089159, 0.0, math.pi / 2),
    (0.0, -0.425, 0.0),
    (0.0, -0.39225, 0.0),
    (0.10915, 0.0, math.pi / 2),
    (0.09465, 0.0, -math.pi / 2),
    (0.0823, 0.0, 0.0),
)
# The shoulder-to-wrist-1 distance at full stretch is |a2| + |a3| = 0.817 m; 7 mm short of it
# the arm is still clear of the elbow singularity.
UR5_REACH_M = 0.81


def wrist_reach(x: float, y: float, z: float, flange_to_tip: float) -> float:
    """How far wrist 1 is from the shoulder axis (m) with the tool pointing straight down and
    its tip at base-frame ``(x, y, z)``: wrist 2 sits ``d6`` above the flange, wrist 1 ``d5``
    nearer the base and ``d4`` beside the arm's plane."""
    d1, d4, d5, d6 = UR5_DH[0][0], UR5_DH[3][0], UR5_DH[4][0], UR5_DH[5][0]
    r = math.hypot(x, y)
    planar = math.sqrt(max(r * r - d4 * d4, 0.0)) - d5
    return math.hypot(planar, z + flange_to_tip + d6 - d1)


def reach_radius(z: float, flange_to_tip: float, reach: float = UR5_REACH_M) -> float:
    """The farthest horizontal distance from the base axis a straight-down tool tip at height
    ``z`` can go (0 if the height itself is out of reach)."""
    d1, d4, d5, d6 = UR5_DH[0][0], UR5_DH[3][0], UR5_DH[4][0], UR5_DH[5][0]
    h = z + flange_to_tip + d6 - d1
    if abs(h) >= reach:
        return 0.0
    return math.hypot(math.sqrt(reach * reach - h * h) + d5, d4)


def tool_turn(a, b) -> float:
    """The angle (rad) between two poses' orientations. Their rotation vectors cannot be
    compared as vectors: near a half turn the controller reports [pi, 0, 0] or [-pi, 0, 0] for
    the same tool-down orientation (read from the wire), 2 pi apart as vectors."""
    qa, qb = _quaternion(a[3:6]), _quaternion(b[3:6])
    w = sum(x * y for x, y in zip(qa, qb))  # the relative rotation's scalar part, conj(qa) * qb
    v = (qa[0] * qb[1] - qa[1] * qb[0] - qa[2] * qb[3] + qa[3] * qb[2],
         qa[0] * qb[2] + qa[1] * qb[3] - qa[2] * qb[0] - qa[3] * qb[1],
         qa[0] * qb[3] - qa[1] * qb[2] + qa[2] * qb[1] - qa[3] * qb[0])
    return 2.0 * math.atan2(math.sqrt(sum(x * x for x in v)), abs(w))  # well conditioned at 0 and pi


def _quaternion(rotvec) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation vector; by hand, so that the ur_rtde child process, which needs
    nothing else of scipy, does not import scipy.spatial for it (half a second per arm connect)."""
    x, y, z = (float(c) for c in rotvec)
    angle = math.sqrt(x * x + y * y + z * z)
    k = 0.5 - angle * angle / 48.0 if angle < 1e-6 else math.sin(angle / 2) / angle  # sin(a/2)/a
    return math.cos(angle / 2), k * x, k * y, k * z


def _ur_rtde():
    try:
        import dashboard_client
        import rtde_control
        import rtde_receive
    except ImportError as e:
        raise DeviceError(f"UR5: the ur_rtde bindings are not importable ({e}); pip install ur-rtde") from e
    return rtde_control.RTDEControlInterface, rtde_receive.RTDEReceiveInterface, dashboard_client.DashboardClient


@dataclass
class _Move:
    target: list
    prev_op: int
    sent: float
    deadline: float
    started: bool = False
    done_at: float | None = None  # when the script said done with the pose read still off the target


RECORDED = ("timestamp", "actual_TCP_pose", "actual_q")  # RTDE output variables an episode's recording keeps


class UR5(Arm):
    """``factories`` (control, receive, dashboard constructors) default to ur_rtde's classes;
    tests pass fakes with the same methods and signatures."""

    def __init__(self, host: str, *, limits: UR5Limits | None = None, frequency: float = 125.0,
                 connect_retries: int = 5, retry_delay_s: float = 1.0, watchdog_hz: float = 5.0, factories=None,
                 start_timeout_s: float = 0.5, unlock_window_s: float = 8.0, script_start_timeout_s: float = 5.0,
                 rearm_s: float = 2.0, clock: Clock = SYSTEM_CLOCK):
        self.host = host
        self.clock = clock
        self.name = f"UR5 at {host}"
        self.limits = limits or UR5Limits()
        self.frequency = frequency
        self.connect_retries, self.retry_delay_s = connect_retries, retry_delay_s
        self.watchdog_hz = watchdog_hz
        self.start_timeout_s, self.unlock_window_s = start_timeout_s, unlock_window_s
        self.script_start_timeout_s, self.rearm_s = script_start_timeout_s, rearm_s
        self._factories = factories
        self._c = self._r = self._dash = None
        # One lock per interface (ur_rtde's are not documented as thread-safe); none is held
        # across a sleep, so the kicker waits at most for one call on the control interface.
        self._c_lock, self._r_lock, self._d_lock = threading.RLock(), threading.RLock(), threading.RLock()
        self._kicker = None  # the watchdog kicker's loop (a thread on the system clock)
        self._quit = threading.Event()
        self._move: _Move | None = None
        self.watchdog_arms = 0  # how often the watchdog was set (each script start needs one)
        self._armed_at = 0.0  # when it was last set (the kicker re-arms it every rearm_s)
        self.kick_error: Exception | None = None  # the kicker's last failure, if any
        self._was_running = True  # the script as the kicker last saw it

    # ----- calls on ur_rtde, with its RuntimeError mapped ----------------------------------------
    def _ctl(self, method: str, *args):
        return self._call(self._c_lock, self._c, "RTDEControlInterface", method, args)

    def _rcv(self, method: str, *args):
        return self._call(self._r_lock, self._r, "RTDEReceiveInterface", method, args)

    def _call(self, lock, iface, label: str, method: str, args):
        with lock:
            try:
                return getattr(iface, method)(*args)
            except DeviceError:
                raise
            except RuntimeError as e:
                raise ConnectionLost(f"{self.name}: {label}.{method} failed ({e})") from e

    # ----- connection ------------------------------------------------------------------------
    def _retrying(self, what: str, make):
        last = None
        for attempt in range(self.connect_retries):
            try:
                return make()
            except RuntimeError as e:  # what ur_rtde raises when the controller refuses
                last = e
            if attempt + 1 < self.connect_retries:
                self.clock.sleep(self.retry_delay_s)
        raise ConnectionLost(f"{self.name}: {what} failed after {self.connect_retries} tries ({last})")

    def connect(self) -> None:
        control, receive, dashboard = self._factories or _ur_rtde()
        self._r = self._retrying("connecting RTDE receive", lambda: receive(self.host, self.frequency))
        self._c = self._retrying("connecting RTDE control", lambda: control(self.host, self.frequency))
        self._dash = dashboard(self.host)
        self._retrying("connecting the dashboard", self._dash.connect)
        self._arm_watchdog()
        self._quit.clear()
        self._was_running = True
        # An ordinary thread, never a real-time one: ur_rtde's sendCommand spins without sleeping until
        # the script is ready for a command, reading a state its own receive thread updates; from a
        # SCHED_RR thread that spin kept the receive thread off its core, the kick came late and the
        # watchdog stopped the script (9 emulated episodes of one suite run).
        self._kicker = self.clock.loop(f"{self.name} watchdog", self._kick, self._quit, period_s=0.25 / self.watchdog_hz)

    def _arm_watchdog(self) -> None:
        if not self._ctl("setWatchdog", self.watchdog_hz):
            raise DeviceError(f"{self.name}: the controller refused the RTDE watchdog (is the control script running?)")
        self.watchdog_arms += 1
        self._armed_at = self.clock.monotonic()

    def _kick(self) -> bool:
        """One kick (the loop runs it at four times the watchdog's rate); arm the watchdog again
        whenever the script is seen running after it was not (a restart nobody here asked for),
        and every ``rearm_s``."""
        try:
            if not self._ctl("isConnected"):
                self._was_running = False
                return True
            running = self._ctl("isProgramRunning")
            if running and (not self._was_running or self.clock.monotonic() - self._armed_at > self.rearm_s):
                self._arm_watchdog()
            if running:
                self._ctl("kickWatchdog")
            self._was_running = running
        except DeviceError as e:
            self.kick_error = e
            self._was_running = False
        return True

    @property
    def connected(self) -> bool:
        return self._c is not None

    def close(self, *, disconnect: bool = True) -> None:
        """Stop the arm and the script and let go of every interface; closing never throws.
        ``disconnect=False`` leaves the sockets to a process that is about to exit: ur_rtde's
        disconnects sleep 500 ms each, holding the GIL in its destructors."""
        self._quit.set()
        if self._kicker is not None:
            self._kicker.join(1.0)
            self._kicker = None
        if self._c is None:
            return
        try:
            if self._ctl("isConnected") and self._ctl("isProgramRunning"):
                self._ctl("stopL", self.limits.max_accel, True)
                self._ctl("stopScript")
        except DeviceError:
            pass  # the arm halts with the script or the link anyway
        if not disconnect:
            return
        for lock, iface in ((self._c_lock, self._c), (self._r_lock, self._r), (self._d_lock, self._dash)):
            with lock:
                try:
                    iface.disconnect()
                except RuntimeError:
                    pass
        self._c = self._r = self._dash = None
        self._move = None

    def _live(self) -> None:
        """Reconnect whichever interface dropped (only that one), then check the safety state."""
        self._require_connected()
        if not self._rcv("isConnected"):
            self._retrying("reconnecting RTDE receive", lambda: self._rcv("reconnect"))
        if not self._ctl("isConnected"):
            self._retrying("reconnecting RTDE control", lambda: self._ctl("reconnect"))
            self._wait_for_script("after reconnecting")
            self._arm_watchdog()
        self._raise_if_stopped()

    def _wait_for_script(self, when: str) -> None:
        deadline = self.clock.monotonic() + self.script_start_timeout_s
        while not self._ctl("isProgramRunning"):
            if self.clock.monotonic() > deadline:
                raise ConnectionLost(f"{self.name}: the RTDE control script did not start {when} "
                                     f"(within {self.script_start_timeout_s} s)")
            self.clock.sleep(0.01)

    def _raise_if_stopped(self) -> None:
        state = self.safety_state()
        if state is SafetyState.NORMAL:
            return
        if state is SafetyState.EMERGENCY_STOP:
            raise EmergencyStop(f"{self.name}: emergency stop is engaged; release it on the pendant")
        if state is SafetyState.PROTECTIVE_STOP:
            raise ProtectiveStop(f"{self.name}: protective stop (clear it with clear_protective_stop())")
        raise SafetyStop(f"{self.name}: {state.value.replace('_', ' ')}: {_SAFETY_HINT[state]}")

    # ----- Arm -------------------------------------------------------------------------------
    def tcp_pose(self) -> list[float]:
        self._require_connected()
        return list(self._rcv("getActualTCPPose"))

    def joint_positions(self) -> list[float]:
        self._require_connected()
        return list(self._rcv("getActualQ"))

    def start_recording(self, path) -> None:
        """ur_rtde's own file recording: its C++ recorder thread writes the latest package once a
        cycle (a Python poller missed a fifth of them whenever the interpreter was busy; this one
        misses a few per hundred, by its cycle's drift, and the reader counts them)."""
        self._require_connected()
        if not self._rcv("startFileRecording", str(path), list(RECORDED)):
            raise DeviceError(f"{self.name}: RTDEReceiveInterface.startFileRecording({path}) failed")

    def stop_recording(self) -> None:
        if self._r is not None:
            self._rcv("stopFileRecording")

    def program_running(self) -> bool:
        self._require_connected()
        return bool(self._ctl("isProgramRunning"))

    def _op_id(self) -> int:
        return self._ctl("getAsyncOperationProgressEx").operationId()

    def move_linear(self, pose, speed: float, accel: float, *, wait: bool = True) -> None:
        """Always an asynchronous moveL; ``wait=True`` polls it to the end, so the watchdog keeps
        being kicked and a stop or a dead script during the move is raised rather than slept through."""
        self.limits.check(self.name, pose, speed, accel)
        self._live()
        start = self.tcp_pose()
        prev = self._op_id()
        if not self._ctl("moveL", [float(v) for v in pose], speed, accel, True):
            self._raise_if_stopped()
            why = "" if self._ctl("isProgramRunning") else \
                " (the RTDE control script is not running: the watchdog or the pendant stopped it)"
            raise DeviceError(f"{self.name}: the controller refused moveL to {list(pose)}{why}")
        dist = math.dist(start[:3], pose[:3])
        expect = dist / speed + 2 * speed / accel + tool_turn(start, pose) / 0.5
        now = self.clock.monotonic()
        self._move = _Move([float(v) for v in pose], prev, now, now + self.start_timeout_s + 1.5 * expect + 1.0)
        try:
            while wait and self.is_moving():
                self.clock.sleep(1.0 / self.frequency)
        except BaseException:  # Ctrl-C, a dead script, a lost link: the arm must not go on alone
            self._halt()
            raise

    def _halt(self) -> None:
        """Best-effort stop on the way out of a failure (the failure is what gets reported)."""
        self._move = None
        try:
            self._stop_now(self.limits.max_accel)
        except DeviceError:
            pass

    def is_moving(self) -> bool:
        """True from the moment a move is sent until it ends; raises if the script dies, a
        safety stop or a lost link interrupts it, it does not start or outlasts its deadline,
        or it ends away from its target (the pose read ``ARRIVAL_WAIT_S`` after the script said
        done)."""
        m = self._move
        if m is None:
            return False
        try:
            self._live()
            if not self._ctl("isProgramRunning"):
                self._raise_if_stopped()  # a safety stop that came after _live's look ends the script too
                raise DeviceError(f"{self.name}: the RTDE control script stopped during the move "
                                  "(the pendant, the watchdog or a controller fault ended it)")
            st = self._ctl("getAsyncOperationProgressEx")
            now = self.clock.monotonic()
            if not m.started:
                if st.operationId() == m.prev_op and not st.isAsyncOperationRunning():
                    if now - m.sent > self.start_timeout_s:
                        raise DeviceError(f"{self.name}: the control script did not start the move within "
                                          f"{self.start_timeout_s} s")
                    return True
                m.started = True
            if st.isAsyncOperationRunning():
                if now > m.deadline:
                    self._stop_now(2.0)
                    raise DeviceError(f"{self.name}: the move to {m.target[:3]} did not end within "
                                      f"{m.deadline - m.sent:.1f} s (no progress)")
                return True
            off = math.dist(self.tcp_pose()[:3], m.target[:3])
            if off > ARRIVAL_SETTLED_M:
                # The receive interface is an RTDE connection of its own: on a busy host its latest
                # package can trail the control interface's "done" by more than a cycle, and the
                # pose read then is one from the move's way (a 2 mm move read 0.6 mm up). The pose
                # gets ARRIVAL_WAIT_S to come within ARRIVAL_SETTLED_M; a move still farther than
                # ARRIVAL_TOL_M from its target then ended short.
                if m.done_at is None:
                    m.done_at = now
                if now - m.done_at < ARRIVAL_WAIT_S:
                    return True
                if off > ARRIVAL_TOL_M:
                    raise DeviceError(f"{self.name}: the move ended {off * 1000:.0f} mm from its target "
                                      "(was the control script restarted under it?)")
        except BaseException:
            self._move = None
            raise
        self._move = None
        return False

    def stop(self, decel: float = 2.0) -> None:
        """stopL as an asynchronous operation (a synchronous one may run stopj), polled until the
        script reports it done; a script that is not running has halted the arm already."""
        self._require_connected()
        self._move = None
        self._stop_now(decel)

    def _stop_now(self, decel: float) -> None:
        prev = self._op_id()
        self._ctl("stopL", min(decel, 10.0), True)
        allowed = self.limits.max_speed / max(decel, 0.1) + 1.0
        deadline = self.clock.monotonic() + allowed
        while self._ctl("isProgramRunning"):
            st = self._ctl("getAsyncOperationProgressEx")
            if st.operationId() != prev and not st.isAsyncOperationRunning():
                return
            if self.clock.monotonic() > deadline:
                raise DeviceError(f"{self.name}: stopL did not finish within {allowed:.1f} s")
            self.clock.sleep(1.0 / self.frequency)

    def safety_state(self) -> SafetyState:
        self._require_connected()
        bits = int(self._rcv("getSafetyStatusBits"))
        for bit, state in _SAFETY_BITS:
            if bits >> bit & 1:
                return state
        mode = int(self._rcv("getSafetyMode"))
        raise DeviceError(f"{self.name}: unknown safety status (bits 0x{bits:x}, mode {mode})")

    def freedrive(self, on: bool) -> None:
        """Hand-guiding (teach mode), for touching calibration points; switch it off before moving."""
        self._live()
        ok = self._ctl("teachMode") if on else self._ctl("endTeachMode")
        if not ok:
            raise DeviceError(f"{self.name}: the controller refused {'teachMode' if on else 'endTeachMode'}")

    def clear_protective_stop(self) -> None:
        """Unlock through the dashboard, which refuses for 5 s after the stop: tried until
        ``unlock_window_s``, never once the robot is released. Then the control script, which
        the stop ended, is uploaded again and waited for, and the watchdog armed in it."""
        self._require_connected()
        deadline = self.clock.monotonic() + self.unlock_window_s
        last = None
        while self._rcv("isProtectiveStopped"):
            if self.clock.monotonic() > deadline:
                raise ProtectiveStop(f"{self.name}: the protective stop was not released within "
                                     f"{self.unlock_window_s} s ({last})")
            with self._d_lock:
                try:
                    self._dash.unlockProtectiveStop()
                except RuntimeError as e:  # "Cannot unlock protective stop until 5s after occurrence..."
                    last = e
            self.clock.sleep(0.25)
        if not self._ctl("isProgramRunning"):
            if not self._ctl("reuploadScript"):
                raise ConnectionLost(f"{self.name}: the RTDE control script could not be uploaded again")
            self._wait_for_script("after the protective stop")
        self._arm_watchdog()
