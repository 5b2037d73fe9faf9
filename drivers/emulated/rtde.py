# long: the Python fake of ur_rtde's classes for the driver's unit tests, one class per ur_rtde interface
"""A fake UR controller behind fakes of ur_rtde's ``RTDEControlInterface``,
``RTDEReceiveInterface`` and ``DashboardClient``, with the same constructor and method names and
parameters (``tests/test_ur5_driver.py`` checks them against the installed ur_rtde). Only the
unit tests of ``tests/test_ur5_driver.py`` use it, for what needs no robot; every other test,
benchmark and backend drives the installed ur_rtde against the controller emulator on the wire
(``drivers.emulated.ur_servers``).

The controller is found by hostname, as the real classes find the robot. It moves a plant
(``LinearPlant``: the TCP at the commanded speed in wall time, or the twin's arm through
``sim_twin.lab_peers``) and behaves as ur_rtde 1.6's control script (``scripts/rtde_control.script``)
and C++ client (``src/rtde_control_interface.cpp``, ``src/dashboard_client.cpp``) do:

* an asynchronous moveL returns at once; the script picks the command up a couple of RTDE cycles
  later, and only then does the async register (output int register 2: operation id in bits
  24-30, write count 16-23, running bit 15, progress 0-14) show the operation running;
* a script that dies without a protective stop (pendant stop, watchdog, a fault) leaves that
  register as it was: a move that was running still reads running;
* a synchronous stopL runs ``stopj`` until an asynchronous stop has once set the stop type to
  linear (``exec_stopl_stopj``); an asynchronous stop is an operation of its own on the register;
* every script start (constructor, ``reconnect``, ``reuploadScript``, ur_rtde's own reconnect
  after a lost link) runs a script without the watchdog; ``reuploadScript`` returns before the
  script runs; ``reconnect`` of the control interface kills a running script and uploads a new one;
* safety modes and status bits as ``getSafetyMode``/``getSafetyStatusBits`` report them;
* the dashboard refuses to unlock a protective stop for 5 s after it and throws unless the reply
  is "Protective stop releasing";
* failures of the link raise ``RuntimeError``, as pybind11 turns ur_rtde's C++ exceptions.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..clock import SYSTEM_CLOCK, Clock
from .ur_controller import (NORMAL, PROTECTIVE_STOP, RECOVERY, REDUCED, ROBOT_EMERGENCY_STOP, SAFEGUARD_STOP,
                            STOPPING_MODES, SYSTEM_EMERGENCY_STOP, UNLOCK_REFUSED, safety_status_bits)

CONTROLLERS: dict[str, "FakeController"] = {}
CB3_RTDE_HZ = 125.0  # a CB3 controller sends an RTDE package every 8 ms

# getSafetyMode() values (UR's SafetyMode) and the status bits of each: the controller emulator's.
SAFETY_NORMAL, SAFETY_REDUCED, SAFETY_PROTECTIVE_STOP, SAFETY_RECOVERY, SAFETY_SAFEGUARD_STOP = (
    NORMAL, REDUCED, PROTECTIVE_STOP, RECOVERY, SAFEGUARD_STOP)
SAFETY_SYSTEM_EMERGENCY_STOP, SAFETY_ROBOT_EMERGENCY_STOP = SYSTEM_EMERGENCY_STOP, ROBOT_EMERGENCY_STOP
_STOPPED_BY_SAFETY = STOPPING_MODES


class LinearPlant:
    """The TCP moving along a line at the commanded speed (wall time); orientation follows the
    same fraction of the way. ``q()`` is a plausible joint vector whose wrist 3 follows the tool's
    yaw, which is all callers use it for. ``held = True`` holds it where it is (a joint that does
    not get anywhere): a move then runs for ever."""

    def __init__(self, pose=(0.5, 0.0, 0.3, math.pi, 0.0, 0.0), clock=time.monotonic):
        self.clock = clock
        self.held = False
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
        self._dur = math.inf if self.held else float(np.linalg.norm(self._to[:3] - start[:3])) / speed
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


@dataclass
class _PendingMove:
    pose: list
    speed: float
    accel: float
    pick_up_at: float


class FakeController:
    """One emulated robot controller at ``host``; ``close()`` unregisters it.

    ``pickup_s`` is how long the script takes to pick up a command (two RTDE cycles on a CB3),
    ``script_start_s`` how long an uploaded script takes to run, ``unlock_delay_s`` how long the
    dashboard refuses to unlock a protective stop (5 s on a real controller)."""

    def __init__(self, host: str = "ur5-emulated", plant=None, *, unlock_delay_s: float = 5.0,
                 pickup_s: float = 0.016, script_start_s: float = 0.1, clock: Clock = SYSTEM_CLOCK):
        if host in CONTROLLERS:
            raise RuntimeError(f"fake controller: {host} is already taken")
        self.host = host
        self.clock = clock
        self.plant = plant or LinearPlant(clock=clock.monotonic)
        self.unlock_delay_s, self.pickup_s, self.script_start_s = unlock_delay_s, pickup_s, script_start_s
        self.safety_mode = SAFETY_NORMAL
        self.program_running = False
        self.script_starts = 0  # scripts started: every start runs without the watchdog
        self.reachable = True
        self.failed_reconnects_left = 0
        self.watchdog_hz: float | None = None
        self.watchdog_tripped = False
        self.teach = False  # freedrive: the arm follows the operator's hand and refuses motion commands
        self.calls: list[tuple[str, str]] = []
        self.stop_calls: list[float] = []  # monotonic times stopL was called
        self.stops: list[str] = []  # "stopl" or "stopj", as the script ran them
        self.unlocks_when_released = 0
        self.call_delay_s: dict[str, float] = {}  # method -> extra seconds it takes (a slow link)
        # The receive interface is its own RTDE connection with its own thread: on a busy host its
        # latest package can trail the control interface's by more than a cycle. ``receive_lag_s``
        # makes getActualTCPPose give the pose of that long ago.
        self.receive_lag_s = 0.0
        self._poses: list[tuple[float, list[float]]] = []
        self._stop_type = 0  # the script's global: 0 stopj, 1 stopl
        self._op_id = self._wr_count = 0
        self._running = False
        self._pending: _PendingMove | None = None
        self._moving = False
        self._script_due: float | None = None
        self._stopped_at = 0.0
        self._last_kick = self.clock.monotonic()
        self._connected: set[int] = set()
        self._ifaces: dict[int, str] = {}
        self.lock = threading.RLock()
        self.started = self.clock.monotonic()  # getTimestamp counts from here
        self._quit = threading.Event()
        # the controller's own cycle, finer than the CB3's 8 ms RTDE cycle
        self._monitor = clock.loop(f"fake controller {host}", self._watch, self._quit, period_s=0.005)
        CONTROLLERS[host] = self

    def received_pose(self) -> list[float]:
        """The TCP pose as the receive interface has it: of ``receive_lag_s`` ago (the controller's
        cycle records the poses while a lag is set)."""
        if self.receive_lag_s <= 0:
            return self.plant.pose()
        cut = self.clock.monotonic() - self.receive_lag_s
        old = [p for t, p in self._poses if t <= cut]
        return list(old[-1] if old else self._poses[0][1] if self._poses else self.plant.pose())

    # ----- the async register, as the script writes it --------------------------------------------
    def _write_async(self, value: int) -> None:
        self._wr_count = (self._wr_count + 1) % 128
        if value == 0:
            self._op_id = (self._op_id + 1) % 128
        self._running = value >= 0

    def async_register(self) -> int:
        reg = self._op_id << 24 | self._wr_count << 16
        return reg | (1 << 15) if self._running else reg

    # ----- what a test or an emulated lab does to the robot -------------------------------------
    @property
    def protective(self) -> bool:
        return self.safety_mode == SAFETY_PROTECTIVE_STOP

    @property
    def emergency(self) -> bool:
        return self.safety_mode in (SAFETY_SYSTEM_EMERGENCY_STOP, SAFETY_ROBOT_EMERGENCY_STOP)

    def trigger_protective_stop(self) -> None:
        self.set_safety_mode(SAFETY_PROTECTIVE_STOP)

    def set_safety_mode(self, mode: int) -> None:
        """Any stopping mode halts the arm and ends the control script (a safeguard stop pauses
        it, which ur_rtde's isProgramRunning also reads as not running); reduced mode only slows."""
        with self.lock:
            self.safety_mode = mode
            if mode in _STOPPED_BY_SAFETY:
                self._halt_script()
                self._stopped_at = self.clock.monotonic()

    def kill_script(self) -> None:
        """The script ends without a safety stop (the pendant's stop button, an unreachable pose):
        the arm halts, and the async register keeps whatever it last said."""
        with self.lock:
            self._halt_script()

    def _halt_script(self) -> None:
        self.plant.stop(10.0)
        self._pending, self._moving, self.program_running, self._script_due = None, False, False, None
        self.watchdog_hz = None  # the watchdog is the script's: it ends with it

    def drop_connection(self, failed_reconnects: int = 0) -> None:
        """The network drops: every interface is disconnected and the script stops;
        ``failed_reconnects`` tries fail."""
        with self.lock:
            self._connected.clear()
            self.failed_reconnects_left = failed_reconnects
            self._halt_script()

    def restart_script_internally(self) -> None:
        """What ur_rtde's receive thread does when it loses the link for a moment: it reconnects
        and uploads the control script again, which starts without the watchdog."""
        with self.lock:
            self._halt_script()
            self._start_script(self.script_start_s)

    def close(self) -> None:
        self._quit.set()
        self._monitor.join(1.0)
        CONTROLLERS.pop(self.host, None)

    # ----- the controller's own loop ------------------------------------------------------------
    def _start_script(self, delay_s: float = 0.0) -> None:
        if delay_s <= 0:
            self.program_running, self.script_starts, self.watchdog_hz = True, self.script_starts + 1, None
            self._stop_type, self._op_id, self._wr_count, self._running = 0, 0, 0, False
            self._last_kick = self.clock.monotonic()
        else:
            self._script_due = self.clock.monotonic() + delay_s

    def _watch(self) -> bool:
        with self.lock:
            now = self.clock.monotonic()
            if self.receive_lag_s > 0:
                self._poses = [(t, p) for t, p in self._poses if t > now - self.receive_lag_s - 0.1]
                self._poses.append((now, self.plant.pose()))
            if self._script_due is not None and now >= self._script_due and self.safety_mode in (
                    SAFETY_NORMAL, SAFETY_REDUCED):
                self._script_due = None
                self._start_script()
            if self.plant.protective_stop_reason() and not self.protective:
                self.trigger_protective_stop()
            if self.program_running and self._pending is not None and now >= self._pending.pick_up_at:
                self._pick_up()
            if self.program_running and self._moving and not self.plant.moving():
                self._moving = False
                self._write_async(-1)
            hz = self.watchdog_hz
            if self.program_running and hz and now - self._last_kick > 1.0 / hz:
                self._halt_script()
                self.watchdog_tripped = True
        return True

    def _pick_up(self) -> None:
        p, self._pending = self._pending, None
        self.plant.move(p.pose, p.speed, p.accel)
        self._moving = True
        self._write_async(0)

    # ----- used by the fake interfaces ----------------------------------------------------------
    def attach(self, who: int, iface: str) -> None:
        with self.lock:
            if not self.reachable:
                raise RuntimeError(f"fake controller {self.host}: connection refused")
            self._connected.add(who)
            self._ifaces[who] = iface

    def drop_link(self, iface: str) -> None:
        """One interface's link drops (``"RTDEReceiveInterface"`` or ``"RTDEControlInterface"``);
        a receive link carries no commands, so the script and the arm go on."""
        with self.lock:
            self._connected -= {who for who, name in self._ifaces.items() if name == iface}
            if iface == "RTDEControlInterface":
                self._halt_script()

    def reconnect(self, who: int) -> None:
        with self.lock:
            if self.failed_reconnects_left > 0 or not self.reachable:
                self.failed_reconnects_left -= 1
                raise RuntimeError(f"ur_rtde: could not connect to {self.host} (connection refused)")
            self._connected.add(who)

    def is_connected(self, who: int) -> bool:
        return who in self._connected

    def record(self, iface: str, method: str) -> None:
        self.calls.append((iface, method))
        delay = self.call_delay_s.get(method)
        if delay:
            self.clock.sleep(delay)

    def kick(self) -> None:
        self._last_kick = self.clock.monotonic()

    def can_move(self) -> bool:
        return self.program_running and self.safety_mode in (SAFETY_NORMAL, SAFETY_REDUCED) and not self.teach

    def move(self, pose, speed: float, accel: float) -> None:
        self._pending = _PendingMove(list(pose), speed, accel, self.clock.monotonic() + self.pickup_s)

    def stop(self, a: float, asynchronous: bool) -> None:
        """``exec_stopl_stopj`` for stopL: the move thread is killed (signalled finished), then
        an asynchronous stop runs as an operation of its own with the stop type set to linear,
        a synchronous one by the stop type the script has."""
        if self._pending is not None:  # the script reads the moveL before this stop
            self._pick_up()
        if self._moving:
            self._moving = False
            self._write_async(-1)
        if asynchronous:
            self._stop_type = 1
            self._write_async(0)
        self.stops.append("stopl" if self._stop_type == 1 else "stopj")
        self.plant.stop(a)
        if asynchronous:
            self._write_async(-1)


def _controller(hostname: str) -> FakeController:
    c = CONTROLLERS.get(hostname)
    if c is None:
        raise RuntimeError(f"ur_rtde: could not connect to {hostname} (no robot there)")
    return c


class _Interface:
    _iface = "interface"

    def __init__(self, hostname: str):
        self._ctl = _controller(hostname)
        self._ctl.attach(id(self), self._iface)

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
        self._ctl.reconnect(id(self))
        return True

    def disconnect(self) -> None:
        self._ctl.record(self._iface, "disconnect")
        self._ctl._connected.discard(id(self))


class FakeAsyncOperationStatus:
    """ur_rtde's ``AsyncOperationStatus`` over the script's register value (the tests check it
    against the installed class for every kind of value)."""

    def __init__(self, arg0: int):
        self._value = arg0 & 0xFFFFFFFF

    def value(self) -> int:
        return self._value

    def isAsyncOperationRunning(self) -> bool:
        return bool(self._value >> 15 & 1)

    def operationId(self) -> int:
        return self._value >> 24 & 0x7F

    def changeCount(self) -> int:
        return self._value >> 16 & 0xFF

    def progress(self) -> int:
        return self._value & 0x7FFF if self.isAsyncOperationRunning() else -1

    def equals(self, other: "FakeAsyncOperationStatus") -> bool:
        return self._value == other._value


class FakeRTDEControlInterface(_Interface):
    _iface = "RTDEControlInterface"

    def __init__(self, hostname: str, frequency: float = -1.0, flags: int = 1, ur_cap_port: int = 50002,
                 rt_priority: int = 0):
        super().__init__(hostname)
        with self._ctl.lock:
            if self._ctl.safety_mode not in (SAFETY_NORMAL, SAFETY_REDUCED):
                raise RuntimeError("ur_rtde: Failed to start control script, before timeout of 5 seconds")
            if self._ctl.program_running:
                self._ctl._halt_script()  # "A script was running on the controller, killing it!"
            self._ctl._start_script()

    def reconnect(self) -> bool:
        """ur_rtde's reconnect: the link comes back and the control script is uploaded again,
        killing one that was running."""
        ok = super().reconnect()
        with self._ctl.lock:
            self._ctl._halt_script()
            self._ctl._start_script()
        return ok

    def _command(self, method: str):
        """sendCommand: refused (False) while the script is not running or a safety stop holds."""
        ctl = self._call(method)
        return ctl if ctl.can_move() else None

    def moveL(self, pose: list[float], speed: float = 0.25, acceleration: float = 1.2, asynchronous: bool = False) -> bool:
        ctl = self._command("moveL")
        if ctl is None:
            return False
        with ctl.lock:
            ctl.move(pose, speed, acceleration)
        if asynchronous:
            return True
        while True:
            with ctl.lock:
                if not ctl.can_move():
                    return False
                if ctl._pending is None and not ctl._moving:
                    return True
            ctl.clock.sleep(0.002)

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None:
        self._ctl.stop_calls.append(self._ctl.clock.monotonic())
        ctl = self._command("stopL")
        if ctl is not None:
            with ctl.lock:
                ctl.stop(a, asynchronous)

    def getAsyncOperationProgressEx(self) -> FakeAsyncOperationStatus:
        ctl = self._call("getAsyncOperationProgressEx")
        with ctl.lock:
            return FakeAsyncOperationStatus(ctl.async_register())

    def setWatchdog(self, min_frequency: float = 10.0) -> bool:
        ctl = self._command("setWatchdog")
        if ctl is None:
            return False
        ctl.watchdog_hz = min_frequency
        ctl.kick()
        return True

    def kickWatchdog(self) -> bool:
        ctl = self._command("kickWatchdog")
        if ctl is None:
            return False
        ctl.kick()
        return True

    def teachMode(self) -> bool:
        ctl = self._command("teachMode")
        if ctl is None:
            return False
        with ctl.lock:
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
        """Kills a running script and sends the script again; returns before it runs."""
        ctl = self._call("reuploadScript")
        with ctl.lock:
            if ctl.program_running:
                ctl._halt_script()
            ctl._start_script(ctl.script_start_s)
        return True

    def stopScript(self) -> None:
        ctl = self._call("stopScript")
        with ctl.lock:
            ctl._halt_script()


class _FileRecording:
    """The rows of ``startFileRecording`` as ur_rtde writes them (``RTDEReceiveInterface::
    recordCallback``): a thread of its own that, once a cycle, writes the latest state the
    receive thread holds (every double ``std::fixed``, 6 decimals) and then waits out the rest
    of the cycle from its own start (``RTDEUtility::waitPeriod``), never catching up. Its cycles
    drift by their own running time, so now and then a package is skipped, and a row can repeat
    the package of the one before."""

    VECTORS = {"actual_TCP_pose": lambda plant: plant.pose(), "actual_q": lambda plant: plant.q()}

    def __init__(self, filename: str, names: list[str], ctl: "FakeController", period: float):
        unknown = [n for n in names if n != "timestamp" and n not in self.VECTORS]
        if unknown:
            raise RuntimeError(f"ur_rtde RTDEReceiveInterface: cannot record {unknown} (this emulation records "
                               f"timestamp, {', '.join(self.VECTORS)})")
        self.names, self.ctl, self.period = names, ctl, period
        self.file = open(filename, "w")
        head = [n if n == "timestamp" else f"{n}_{k}" for n in names for k in (range(1) if n == "timestamp" else range(6))]
        self.file.write(",".join(head) + "\n")
        self._quit = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ur_rtde file recording", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        ctl, period = self.ctl, self.period
        while not self._quit.is_set():
            t_start = time.monotonic()  # the recording thread runs on the wall clock only
            k = math.floor((t_start - ctl.started) / period)  # the package the receive thread has now
            with ctl.lock:
                values = {n: f(ctl.plant) for n, f in self.VECTORS.items() if n in self.names}
            row = [f"{k * period:.6f}" if n == "timestamp" else ",".join(f"{v:.6f}" for v in values[n]) for n in self.names]
            self.file.write(",".join(row) + "\n")
            rest = t_start + period - time.monotonic()
            if rest > 0:
                self._quit.wait(rest)

    def close(self) -> None:
        self._quit.set()
        self._thread.join(1.0)
        self.file.close()


class FakeRTDEReceiveInterface(_Interface):
    _iface = "RTDEReceiveInterface"

    def __init__(self, hostname: str, frequency: float = -1.0, variables: list[str] = [], verbose: bool = False,
                 use_upper_range_registers: bool = False, rt_priority: int = 0):
        super().__init__(hostname)
        self._period = 1.0 / (frequency if frequency > 0 else CB3_RTDE_HZ)

    def startFileRecording(self, filename: str, variables: list[str] = []) -> bool:
        """As ur_rtde does (``_FileRecording``): a header of ``timestamp`` and each vector
        variable as ``NAME_0..NAME_5``, then a row a cycle of its recorder thread."""
        ctl = self._call("startFileRecording")
        self.stopFileRecording()
        names = list(variables) or ["timestamp", "actual_TCP_pose", "actual_q"]
        self._recording = _FileRecording(filename, names, ctl, self._period)
        return True

    def stopFileRecording(self) -> bool:
        rec, self._recording = getattr(self, "_recording", None), None
        if rec is not None:
            rec.close()
        return True

    def getActualTCPPose(self) -> list[float]:
        ctl = self._call("getActualTCPPose")
        with ctl.lock:
            return ctl.received_pose()

    def getActualQ(self) -> list[float]:
        ctl = self._call("getActualQ")
        with ctl.lock:
            return ctl.plant.q()

    def isProtectiveStopped(self) -> bool:
        return self._call("isProtectiveStopped").protective

    def isEmergencyStopped(self) -> bool:
        return self._call("isEmergencyStopped").emergency

    def getSafetyMode(self) -> int:
        return self._call("getSafetyMode").safety_mode

    def getSafetyStatusBits(self) -> int:
        return safety_status_bits(self._call("getSafetyStatusBits").safety_mode)


class FakeDashboardClient:
    """The dashboard server (port 29999): connect, then plain commands."""

    _iface = "DashboardClient"

    def __init__(self, hostname: str, port: int = 29999, verbose: bool = False):
        self._ctl = _controller(hostname)
        self._up = False

    def connect(self, timeout_ms: int = 2000) -> None:
        self._ctl.record(self._iface, "connect")
        if not self._ctl.reachable:
            raise RuntimeError("Timeout connecting to UR dashboard server.")
        self._up = True

    def disconnect(self) -> None:
        self._ctl.record(self._iface, "disconnect")
        self._up = False

    def unlockProtectiveStop(self) -> None:
        ctl = self._ctl
        ctl.record(self._iface, "unlockProtectiveStop")
        if not self._up:
            raise RuntimeError("Failed to send request to UR dashboard server, are you connected?")
        with ctl.lock:
            if not ctl.protective:
                ctl.unlocks_when_released += 1
                return
            if ctl.clock.monotonic() - ctl._stopped_at < ctl.unlock_delay_s:
                raise RuntimeError(f"Unlock protective stop failure: {UNLOCK_REFUSED}")
            ctl.plant.clear_protective_stop()
            ctl.safety_mode = SAFETY_NORMAL


FACTORIES = (FakeRTDEControlInterface, FakeRTDEReceiveInterface, FakeDashboardClient)
