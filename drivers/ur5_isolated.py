"""The UR5 driver with ur_rtde in a child process, so that what ur_rtde does cannot take the
trial with it.

Two things of ur_rtde's make this necessary (both seen with the installed 1.6.5 against the
controller emulator, ``tests/test_ur5_wire.py``): after an RTDE link drop its control interface
reconnects by itself from its receive thread, again and again, until the process dies with
SIGSEGV; and its constructors hold the GIL for their whole run (125 ms for the control interface
against the emulator), and so do its destructors, which call ``disconnect()`` again with its
fixed 500 ms sleep (an in-process close froze the FSR reader for 1.0 s), which freezes every
Python thread beside them (the FSR and FT300 readers, the watchdog kicker). In a child process
the crash ends only the child, and the GIL it holds is only the child's.

The parent sees the same ``Arm`` as ``UR5``. A child that dies or stops answering turns into a
``ConnectionLost`` naming the arm, the call and the cause; the parent stops the program (and
so the arm) with the dashboard's ``stop`` over a plain socket, and where that fails the control
script's RTDE watchdog, which the child's kicker no longer feeds, stops it. A waited move is an
asynchronous move polled from here, so no single call to the child outlasts a poll.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import threading
import time
from multiprocessing.connection import Connection

from .child_process import exit_cause, spawn
from .interfaces import Arm, ConnectionLost, DeviceError, NotConnectedError, SafetyState
from .priority import set_timer_slack
from .ur5 import UR5, UR5Limits

CALL_TIMEOUT_S = 5.0  # a call the child has not answered by then has hung
DASHBOARD_PORT = 29999
# ur_rtde's receive threads (one per interface) poll their socket with a 100 us sleep between
# tries, 6,000 wake-ups a second each, and RTDE brings a package every 8 ms: woken at a 1 ms
# grain they see each package at most 1 ms later.
UR_RTDE_TIMER_SLACK_S = 0.001


# What ur_rtde prints when an RTDE link drops (and it starts reconnecting on its own).
LINK_DROPPED = ("Could not receive data from robot", "Robot is disconnected", "RTDEReceiveInterface boost system "
                "Exception", "Reconnecting")


class _LinkWatch:
    """ur_rtde reports a dropped link only on its standard streams, and then reconnects by
    itself, re-uploading the control script: a move under way ends without a word to the
    caller, and the cached state may read "running" meanwhile. In the child, fds 1 and 2 go
    through this reader, which passes every line on and remembers the first that says the link
    dropped, so the next call fails with it."""

    def __init__(self):
        self.dropped: str | None = None
        out = os.dup(2)
        r, w = os.pipe()
        os.dup2(w, 1)
        os.dup2(w, 2)
        os.close(w)
        threading.Thread(target=self._read, args=(r, out), daemon=True, name="ur_rtde output").start()

    def _read(self, r: int, out: int) -> None:
        with os.fdopen(r, "rb", buffering=0) as pipe:
            for line in pipe:
                os.write(out, line)
                text = line.decode(errors="replace").strip()
                if self.dropped is None and any(m in text for m in LINK_DROPPED):
                    self.dropped = text

    def take(self) -> str | None:
        what, self.dropped = self.dropped, None
        return what


def _serve(fd: int) -> None:
    """The child: one UR5, one call at a time; a call (seq, name, args, kwargs) is answered
    (seq, "ok", value) or (seq, "err", exception)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    conn = Connection(fd)
    host, kwargs = conn.recv()
    set_timer_slack(UR_RTDE_TIMER_SLACK_S)
    watch = _LinkWatch()
    arm = UR5(host, **kwargs)
    while True:
        try:
            seq, name, args, kw = conn.recv()
        except EOFError:  # the parent is gone: stop the arm and the script
            arm.close(disconnect=False)
            os._exit(0)
        try:
            dropped = watch.take() if name not in ("connect", "close") else None
            if dropped:
                try:
                    arm.stop()
                except DeviceError:
                    pass  # a re-uploaded script has halted the arm already
                raise ConnectionLost(f"{arm.name}: the RTDE link dropped during the last call (ur_rtde: "
                                     f"{dropped!r}); ur_rtde reconnected by itself, so the move it ran was ended")
            if name == "close":  # the script and the arm stopped; the exit closes the sockets at once
                arm.close(disconnect=False)
                conn.send((seq, "ok", None))
                os._exit(0)
            value = getattr(arm, name)(*args, **kw) if name != "attr" else getattr(arm, args[0])
            conn.send((seq, "ok", value))
        except BaseException as e:
            conn.send((seq, "err", e))


class IsolatedUR5(Arm):
    """``UR5`` (same arguments, less ``factories``) whose ur_rtde lives in a child process."""

    def __init__(self, host: str, *, limits: UR5Limits | None = None, call_timeout_s: float = CALL_TIMEOUT_S,
                 **kwargs):
        self.host, self.name = host, f"UR5 at {host}"
        self.limits = limits or UR5Limits()
        self.frequency = kwargs.get("frequency", 125.0)
        self.watchdog_hz = kwargs.get("watchdog_hz", 5.0)
        self.call_timeout_s = call_timeout_s
        self._kwargs = {"limits": self.limits, **kwargs}
        # A connect runs ur_rtde's constructors with their retries; an unlock waits out the
        # controller's refusal and the script's restart.
        retries = kwargs.get("connect_retries", 5) * (kwargs.get("retry_delay_s", 1.0) + 6.0)
        self._timeouts = {"connect": 10.0 + retries,
                          "clear_protective_stop": kwargs.get("unlock_window_s", 8.0) + 15.0,
                          "close": 5.0}
        self._proc = self._conn = None
        self._seq = 0  # each call's number, which its answer carries
        self._dead: str | None = None

    # ----- the child --------------------------------------------------------------------------
    def _call(self, name: str, *args, **kw):
        if self._dead:
            raise ConnectionLost(f"{self.name}: {name} refused: {self._dead}")
        if self._conn is None:
            raise NotConnectedError(f"{self.name} is not connected")
        self._seq += 1
        try:
            self._conn.send((self._seq, name, args, kw))
        except OSError:
            self._lost(name, self._exit_cause())
        limit = self._timeouts.get(name, self.call_timeout_s)
        deadline = time.monotonic() + limit
        while True:
            while not self._conn.poll(0.05):
                if self._proc.poll() is not None:
                    self._lost(name, self._exit_cause())
                if time.monotonic() > deadline:
                    self._proc.kill()
                    self._lost(name, f"no answer within {limit:.1f} s (hung; killed)")
            try:
                seq, status, value = self._conn.recv()
            except (EOFError, OSError):
                self._lost(name, self._exit_cause())
            if seq == self._seq:
                break
            # The answer to a call that was given up on (Ctrl-C while it waited): read as this
            # call's, it would answer every call after it one late (a stop's None for a safety state).
        if status == "err":
            if isinstance(value, ConnectionLost):  # the link is bad: ur_rtde's own stop may not reach the arm
                raise ConnectionLost(f"{value}; {self._dashboard_stop()}") from None
            raise value
        return value

    def _exit_cause(self) -> str:
        return exit_cause(self._proc)

    def _lost(self, name: str, why: str):
        self._dead = f"the ur_rtde client process died during {name} ({why}); {self._dashboard_stop()}"
        raise ConnectionLost(f"{self.name}: {self._dead}")

    def _dashboard_stop(self) -> str:
        """Stop the program, and so the arm, through the dashboard over a plain socket (no
        ur_rtde): sooner than the watchdog, which stays the stop of last resort."""
        try:
            with socket.create_connection((self.host, DASHBOARD_PORT), timeout=0.5) as s:
                f = s.makefile("rw")
                f.readline()  # the welcome line
                f.write("stop\n")
                f.flush()
                reply = f.readline().strip()
            return f"the arm was stopped through the dashboard ({reply!r})"
        except OSError as e:
            return (f"the dashboard's stop failed ({e}): the controller's RTDE watchdog ({self.watchdog_hz} Hz) "
                    "stops the arm")

    def connect(self) -> None:
        """Start the child (a fresh interpreter: nothing of this process runs again in it) and
        connect its UR5."""
        self._proc, self._conn = spawn("drivers.ur5_isolated", "_serve")
        self._dead = None
        try:
            self._conn.send((self.host, self._kwargs))
            self._call("connect")
        except BaseException:
            self._reap()
            raise

    def _reap(self) -> None:
        if self._proc is not None:
            try:
                self._proc.wait(2.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(1.0)
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None

    @property
    def connected(self) -> bool:
        return self._conn is not None and not self._dead

    @property
    def child_pid(self) -> int | None:
        """The ur_rtde client's process id (tests kill it to see the trial survive)."""
        return self._proc.pid if self._proc is not None else None

    def close(self) -> None:
        """Stop the arm and the script and end the child; closing never throws."""
        if self._conn is None:
            return
        if not self._dead:
            try:
                self._call("close")
            except Exception:
                pass  # the child is killed below; the watchdog stops the arm
        self._reap()

    # ----- Arm (each a call on the child's UR5) -------------------------------------------------
    def tcp_pose(self) -> list[float]:
        return self._call("tcp_pose")

    def joint_positions(self) -> list[float]:
        return self._call("joint_positions")

    def move_linear(self, pose, speed: float, accel: float, *, wait: bool = True) -> None:
        self.limits.check(self.name, pose, speed, accel)
        self._call("move_linear", list(pose), speed, accel, wait=False)
        try:
            while wait and self._call("is_moving"):
                time.sleep(1.0 / self.frequency)
        except BaseException:  # Ctrl-C, a dead script, a lost link: the arm must not go on alone
            self._halt()
            raise

    def _halt(self) -> None:
        if self._dead:
            return
        try:
            self._call("stop", self.limits.max_accel)
        except Exception:
            pass  # the failure being raised is what gets reported

    def is_moving(self) -> bool:
        return self._call("is_moving")

    def stop(self, decel: float = 2.0) -> None:
        self._call("stop", decel)

    def safety_state(self) -> SafetyState:
        return self._call("safety_state")

    def clear_protective_stop(self) -> None:
        self._call("clear_protective_stop")

    def freedrive(self, on: bool) -> None:
        self._call("freedrive", on)

    def program_running(self) -> bool:
        return self._call("program_running")

    def start_recording(self, path) -> None:
        self._call("start_recording", str(path))

    def stop_recording(self) -> None:
        if self.connected:
            self._call("stop_recording")

    @property
    def watchdog_arms(self) -> int:
        return self._call("attr", "watchdog_arms")

    @property
    def kick_error(self):
        return self._call("attr", "kick_error")
