"""A fake UR controller behind fakes of ur_rtde's ``RTDEControlInterface``,
``RTDEReceiveInterface`` and ``DashboardClient``, with the same constructor and method names and
parameters (``tests/test_ur5_driver.py`` checks them against the installed ur_rtde), so the UR5
adapter is tested as it will talk to the robot.

The controller is found by hostname, as the real classes find the robot. It moves a plant
(``LinearPlant``: the TCP at the commanded speed in wall time, or the twin's arm through
``sim_twin.emulated``) and keeps what a CB3 keeps: protective and emergency stops that end the
control script and make commands fail, a dashboard unlock refused for a while after a stop,
reconnects that fail a set number of times, and the RTDE watchdog, which stops the arm when the
host stops kicking it.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

CONTROLLERS: dict[str, "FakeController"] = {}


class LinearPlant:
    """The TCP moving along a line at the commanded speed (wall time); orientation follows the
    same fraction of the way. ``q()`` is a plausible joint vector whose wrist 3 follows the tool's
    yaw, which is all callers use it for."""

    def __init__(self, pose=(0.5, 0.0, 0.3, math.pi, 0.0, 0.0), clock=time.monotonic):
        self.clock = clock
        self._from = self._to = np.asarray(pose, float)
        self._t0, self._dur = clock(), 0.0
        self._frozen: np.ndarray | None = self._from

    def _fraction(self) -> float:
        return 1.0 if self._dur <= 0 else min((self.clock() - self._t0) / self._dur, 1.0)

    def pose(self) -> list[float]:
        if self._frozen is not None:
            return list(self._frozen)
        return list(self._from + self._fraction() * (self._to - self._from))

    def move(self, pose, speed: float, accel: float) -> None:
        start = np.asarray(self.pose())
        self._from, self._to = start, np.asarray(pose, float)
        self._dur = float(np.linalg.norm(self._to[:3] - start[:3])) / speed
        self._t0, self._frozen = self.clock(), None

    def stop(self, decel: float) -> None:
        self._frozen = np.asarray(self.pose())

    def moving(self) -> bool:
        if self._frozen is None and self._fraction() >= 1.0:
            self._frozen = self._to.copy()
        return self._frozen is None

    def q(self) -> list[float]:
        from scipy.spatial.transform import Rotation

        yaw = Rotation.from_rotvec(self.pose()[3:]).as_euler("zyx")[0]
        return [math.pi, -1.6, 1.6, -1.57, -1.57, float(-yaw)]

    def protective_stop_reason(self) -> str | None:
        """This plant never stops itself (tests trigger stops on the controller)."""
        return None

    def clear_protective_stop(self) -> None:
        """Nothing latches in this plant; the controller's own flag is cleared by the unlock."""


class FakeController:
    """One emulated robot controller at ``host``; ``close()`` unregisters it."""

    def __init__(self, host: str = "ur5-emulated", plant=None, *, unlock_delay_s: float = 0.0):
        if host in CONTROLLERS:
            raise RuntimeError(f"fake controller: {host} is already taken")
        self.host = host
        self.plant = plant or LinearPlant()
        self.unlock_delay_s = unlock_delay_s
        self.protective = False
        self.emergency = False
        self.program_running = False
        self.reachable = True
        self.failed_reconnects_left = 0
        self.watchdog_hz: float | None = None
        self.watchdog_tripped = False
        self.teach = False  # freedrive: the arm follows the operator's hand and refuses motion commands
        self.calls: list[tuple[str, str]] = []
        self.stop_calls: list[float] = []  # monotonic times stopL was called
        self._stopped_at = 0.0
        self._last_kick = time.monotonic()
        self._connected: set[int] = set()
        self._async = (False, 0)
        self.lock = threading.RLock()
        self._quit = threading.Event()
        self._monitor = threading.Thread(target=self._watch, name=f"fake controller {host}", daemon=True)
        self._monitor.start()
        CONTROLLERS[host] = self

    # ----- what a test or an emulated lab does to the robot -------------------------------------
    def trigger_protective_stop(self) -> None:
        with self.lock:
            self.plant.stop(10.0)
            self.protective, self.program_running = True, False
            self._stopped_at = time.monotonic()

    def drop_connection(self, failed_reconnects: int = 0) -> None:
        """The network drops: every interface is disconnected; ``failed_reconnects`` tries fail."""
        with self.lock:
            self._connected.clear()
            self.failed_reconnects_left = failed_reconnects
            self.plant.stop(10.0)
            self.program_running = False

    def close(self) -> None:
        self._quit.set()
        self._monitor.join(1.0)
        CONTROLLERS.pop(self.host, None)

    # ----- the controller's own loop ------------------------------------------------------------
    def _watch(self) -> None:
        while not self._quit.wait(0.005):
            with self.lock:
                reason = self.plant.protective_stop_reason()
                if reason and not self.protective:
                    self.trigger_protective_stop()
                hz = self.watchdog_hz
                if self.program_running and hz and time.monotonic() - self._last_kick > 1.0 / hz:
                    self.plant.stop(10.0)
                    self.program_running, self.watchdog_tripped = False, True

    # ----- used by the fake interfaces ----------------------------------------------------------
    def attach(self, who: int) -> None:
        with self.lock:
            if not self.reachable:
                raise RuntimeError(f"fake controller {self.host}: connection refused")
            self._connected.add(who)

    def reconnect(self, who: int) -> bool:
        with self.lock:
            if self.failed_reconnects_left > 0 or not self.reachable:
                self.failed_reconnects_left -= 1
                return False
            self._connected.add(who)
            return True

    def is_connected(self, who: int) -> bool:
        return who in self._connected

    def record(self, iface: str, method: str) -> None:
        self.calls.append((iface, method))

    def kick(self) -> None:
        self._last_kick = time.monotonic()

    def can_move(self) -> bool:
        return self.program_running and not (self.protective or self.emergency or self.teach)


def _controller(hostname: str) -> FakeController:
    c = CONTROLLERS.get(hostname)
    if c is None:
        raise RuntimeError(f"ur_rtde: could not connect to {hostname} (no robot there)")
    return c


class _Interface:
    _iface = "interface"

    def __init__(self, hostname: str):
        self._ctl = _controller(hostname)
        self._ctl.attach(id(self))

    def _call(self, method: str):
        self._ctl.record(self._iface, method)
        if not self._ctl.is_connected(id(self)):
            raise RuntimeError(f"ur_rtde {self._iface}: not connected to {self._ctl.host}")
        return self._ctl

    def isConnected(self) -> bool:
        self._ctl.record(self._iface, "isConnected")
        return self._ctl.is_connected(id(self))

    def reconnect(self) -> bool:
        self._ctl.record(self._iface, "reconnect")
        return self._ctl.reconnect(id(self))

    def disconnect(self) -> None:
        self._ctl.record(self._iface, "disconnect")
        self._ctl._connected.discard(id(self))


class FakeAsyncOperationStatus:
    """``arg0`` is the operation's id while it runs, -1 once none runs."""

    def __init__(self, arg0: int):
        self._value = arg0

    def isAsyncOperationRunning(self) -> bool:
        return self._value >= 0

    def operationId(self) -> int:
        return max(self._value, 0)


class FakeRTDEControlInterface(_Interface):
    _iface = "RTDEControlInterface"

    def __init__(self, hostname: str, frequency: float = -1.0, flags: int = 1, ur_cap_port: int = 50002,
                 rt_priority: int = 0):
        super().__init__(hostname)
        with self._ctl.lock:
            if self._ctl.protective or self._ctl.emergency:
                raise RuntimeError("ur_rtde: the control script cannot start during a safety stop")
            self._ctl.program_running = True
        self._op = 0

    def reconnect(self) -> bool:
        ok = super().reconnect()
        if ok and not (self._ctl.protective or self._ctl.emergency):
            self._ctl.program_running = True
        return ok

    def moveL(self, pose: list[float], speed: float = 0.25, acceleration: float = 1.2, asynchronous: bool = False) -> bool:
        ctl = self._call("moveL")
        with ctl.lock:
            if not ctl.can_move():
                return False
            ctl.plant.move(pose, speed, acceleration)
            self._op += 1
        if asynchronous:
            return True
        while True:
            with ctl.lock:
                if not ctl.plant.moving():
                    return ctl.can_move()
            time.sleep(0.002)

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None:
        ctl = self._call("stopL")
        ctl.stop_calls.append(time.monotonic())
        with ctl.lock:
            ctl.plant.stop(a)

    def getAsyncOperationProgressEx(self) -> FakeAsyncOperationStatus:
        ctl = self._call("getAsyncOperationProgressEx")
        with ctl.lock:
            return FakeAsyncOperationStatus(self._op if ctl.can_move() and ctl.plant.moving() else -1)

    def setWatchdog(self, min_frequency: float = 10.0) -> bool:
        ctl = self._call("setWatchdog")
        ctl.watchdog_hz = min_frequency
        ctl.kick()
        return True

    def kickWatchdog(self) -> bool:
        self._call("kickWatchdog").kick()
        return True

    def teachMode(self) -> bool:
        ctl = self._call("teachMode")
        with ctl.lock:
            if not ctl.can_move():
                return False
            ctl.plant.stop(10.0)
            ctl.teach = True
            return True

    def endTeachMode(self) -> bool:
        ctl = self._call("endTeachMode")
        with ctl.lock:
            ctl.teach = False
        return True

    def isProgramRunning(self) -> bool:
        return self._call("isProgramRunning").program_running

    def reuploadScript(self) -> bool:
        ctl = self._call("reuploadScript")
        with ctl.lock:
            if ctl.protective or ctl.emergency:
                return False
            ctl.program_running = True
            ctl.kick()
            return True

    def stopScript(self) -> None:
        self._call("stopScript").program_running = False


class FakeRTDEReceiveInterface(_Interface):
    _iface = "RTDEReceiveInterface"

    def __init__(self, hostname: str, frequency: float = -1.0, variables: list[str] = [], verbose: bool = False,
                 use_upper_range_registers: bool = False, rt_priority: int = 0):
        super().__init__(hostname)

    def getActualTCPPose(self) -> list[float]:
        ctl = self._call("getActualTCPPose")
        with ctl.lock:
            return ctl.plant.pose()

    def getActualQ(self) -> list[float]:
        ctl = self._call("getActualQ")
        with ctl.lock:
            return ctl.plant.q()

    def isProtectiveStopped(self) -> bool:
        return self._call("isProtectiveStopped").protective

    def isEmergencyStopped(self) -> bool:
        return self._call("isEmergencyStopped").emergency


class FakeDashboardClient:
    """The dashboard server (port 29999): connect, then plain commands."""

    _iface = "DashboardClient"

    def __init__(self, hostname: str, port: int = 29999, verbose: bool = False):
        self._ctl = _controller(hostname)
        self._up = False

    def connect(self, timeout_ms: int = 2000) -> None:
        self._ctl.record(self._iface, "connect")
        if not self._ctl.reachable:
            raise RuntimeError(f"dashboard: cannot connect to {self._ctl.host}")
        self._up = True

    def disconnect(self) -> None:
        self._ctl.record(self._iface, "disconnect")
        self._up = False

    def unlockProtectiveStop(self) -> None:
        ctl = self._ctl
        ctl.record(self._iface, "unlockProtectiveStop")
        if not self._up:
            raise RuntimeError("dashboard: not connected")
        with ctl.lock:
            if ctl.protective and time.monotonic() - ctl._stopped_at >= ctl.unlock_delay_s:
                ctl.plant.clear_protective_stop()
                ctl.protective = False


FACTORIES = (FakeRTDEControlInterface, FakeRTDEReceiveInterface, FakeDashboardClient)
