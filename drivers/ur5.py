"""The lab's UR5 (CB3) over ur_rtde, behind the ``Arm`` interface.

A CB3 has no moveUntilContact, so contact stops are the caller's loop: an asynchronous moveL,
the contact detector polled at the sensor rate, ``stop()`` (stopL) - see
``trials.executor.DeviceExecutor``. This class adds what must hold for every motion whoever
calls it: the workspace box and the speed/acceleration caps checked before the command is sent,
protective and emergency stops raised as exceptions, reconnection with retries (reconnecting
right after a protective stop often fails a few times), and the RTDE watchdog, kicked from a
thread here, so the controller stops the arm if this process dies or the network drops.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from .interfaces import (Arm, ConnectionLost, DeviceError, EmergencyStop, MotionOutsideLimits, ProtectiveStop,
                         SafetyState)


@dataclass(frozen=True)
class UR5Limits:
    """TCP box ``(xmin, xmax, ymin, ymax, zmin, zmax)`` in the robot base frame (m) and caps."""

    workspace: tuple[float, float, float, float, float, float] = (0.2, 0.85, -0.4, 0.4, -0.005, 0.45)
    max_speed: float = 0.25  # m/s
    max_accel: float = 1.2  # m/s^2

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


def _ur_rtde():
    try:
        import dashboard_client
        import rtde_control
        import rtde_receive
    except ImportError as e:
        raise DeviceError(f"UR5: the ur_rtde bindings are not importable ({e}); pip install ur-rtde") from e
    return rtde_control.RTDEControlInterface, rtde_receive.RTDEReceiveInterface, dashboard_client.DashboardClient


class UR5(Arm):
    """``factories`` (control, receive, dashboard constructors) default to ur_rtde's classes;
    tests pass fakes with the same methods and signatures."""

    def __init__(self, host: str, *, limits: UR5Limits | None = None, frequency: float = 125.0,
                 connect_retries: int = 5, retry_delay_s: float = 1.0, watchdog_hz: float = 5.0, factories=None):
        self.host = host
        self.name = f"UR5 at {host}"
        self.limits = limits or UR5Limits()
        self.frequency = frequency
        self.connect_retries, self.retry_delay_s = connect_retries, retry_delay_s
        self.watchdog_hz = watchdog_hz
        self._factories = factories
        self._c = self._r = self._dash = None
        self._lock = threading.RLock()  # ur_rtde's interfaces are not documented as thread-safe
        self._kicker: threading.Thread | None = None
        self._quit = threading.Event()

    # ----- connection ------------------------------------------------------------------------
    def _retrying(self, what: str, make):
        last = None
        for attempt in range(self.connect_retries):
            try:
                return make()
            except RuntimeError as e:  # what ur_rtde raises when the controller refuses
                last = e
            if attempt + 1 < self.connect_retries:
                time.sleep(self.retry_delay_s)
        raise ConnectionLost(f"{self.name}: {what} failed after {self.connect_retries} tries ({last})")

    def connect(self) -> None:
        control, receive, dashboard = self._factories or _ur_rtde()
        self._r = self._retrying("connecting RTDE receive", lambda: receive(self.host, self.frequency))
        self._c = self._retrying("connecting RTDE control", lambda: control(self.host, self.frequency))
        self._dash = dashboard(self.host)
        self._retrying("connecting the dashboard", self._dash.connect)
        if not self._c.setWatchdog(self.watchdog_hz):
            raise DeviceError(f"{self.name}: the controller refused the RTDE watchdog")
        self._quit.clear()
        self._kicker = threading.Thread(target=self._kick, name=f"{self.name} watchdog", daemon=True)
        self._kicker.start()

    def _kick(self) -> None:
        while not self._quit.wait(0.25 / self.watchdog_hz):
            with self._lock:
                if self._c is not None and self._c.isConnected():
                    self._c.kickWatchdog()

    @property
    def connected(self) -> bool:
        return self._c is not None

    def close(self) -> None:
        self._quit.set()
        if self._kicker is not None:
            self._kicker.join(1.0)
            self._kicker = None
        with self._lock:
            if self._c is not None:
                if self._c.isConnected():
                    self._c.stopL(self.limits.max_accel)
                    self._c.stopScript()
                self._c.disconnect()
            if self._r is not None:
                self._r.disconnect()
            if self._dash is not None:
                self._dash.disconnect()
            self._c = self._r = self._dash = None

    def _live(self):
        """The control interface, after checking the link and the safety state."""
        self._require_connected()
        if not (self._c.isConnected() and self._r.isConnected()):
            if not (self._c.reconnect() and self._r.reconnect()):
                raise ConnectionLost(f"{self.name}: the RTDE connection is lost and reconnecting failed")
            self._c.setWatchdog(self.watchdog_hz)  # the restarted control script starts without one
        self._raise_if_stopped()
        return self._c

    def _raise_if_stopped(self) -> None:
        state = self.safety_state()
        if state is SafetyState.EMERGENCY_STOP:
            raise EmergencyStop(f"{self.name}: emergency stop is engaged; release it on the pendant")
        if state is SafetyState.PROTECTIVE_STOP:
            raise ProtectiveStop(f"{self.name}: protective stop (clear it with clear_protective_stop())")

    # ----- Arm -------------------------------------------------------------------------------
    def tcp_pose(self) -> list[float]:
        self._require_connected()
        with self._lock:
            return list(self._r.getActualTCPPose())

    def joint_positions(self) -> list[float]:
        self._require_connected()
        with self._lock:
            return list(self._r.getActualQ())

    def move_linear(self, pose, speed: float, accel: float, *, wait: bool = True) -> None:
        """Always an asynchronous moveL; ``wait=True`` polls it to the end, so the watchdog keeps
        being kicked and a protective stop during the move is raised rather than slept through."""
        self.limits.check(self.name, pose, speed, accel)
        with self._lock:
            ok = self._live().moveL([float(v) for v in pose], speed, accel, True)
        if not ok:
            self._raise_if_stopped()
            with self._lock:
                running = self._c.isProgramRunning()
            why = "" if running else " (the RTDE control script is not running: the watchdog or the pendant stopped it)"
            raise DeviceError(f"{self.name}: the controller refused moveL to {list(pose)}{why}")
        while wait and self.is_moving():
            time.sleep(1.0 / self.frequency)

    def stop(self, decel: float = 2.0) -> None:
        self._require_connected()
        with self._lock:
            self._c.stopL(min(decel, 10.0))

    def is_moving(self) -> bool:
        """True while an asynchronous move runs; a protective stop or a lost link mid-move raises."""
        with self._lock:
            c = self._live()
            return c.getAsyncOperationProgressEx().isAsyncOperationRunning()

    def safety_state(self) -> SafetyState:
        self._require_connected()
        with self._lock:
            if self._r.isEmergencyStopped():
                return SafetyState.EMERGENCY_STOP
            if self._r.isProtectiveStopped():
                return SafetyState.PROTECTIVE_STOP
            return SafetyState.NORMAL

    def freedrive(self, on: bool) -> None:
        """Hand-guiding (teach mode), for touching calibration points; switch it off before moving."""
        with self._lock:
            c = self._live()
            ok = c.teachMode() if on else c.endTeachMode()
        if not ok:
            raise DeviceError(f"{self.name}: the controller refused {'teachMode' if on else 'endTeachMode'}")

    def clear_protective_stop(self) -> None:
        """Unlock through the dashboard (the controller refuses it for 5 s after the stop), then
        restart the RTDE control script, which the stop ended."""
        self._require_connected()

        def unlock():
            with self._lock:
                self._dash.unlockProtectiveStop()
                if self._r.isProtectiveStopped():
                    raise RuntimeError("still in protective stop")

        self._retrying("unlocking the protective stop", unlock)
        with self._lock:
            if not self._c.isProgramRunning() and not self._c.reuploadScript():
                raise ConnectionLost(f"{self.name}: the RTDE control script did not restart")
