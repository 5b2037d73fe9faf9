"""A CB3 controller's state as its RTDE, dashboard and script servers (``ur_servers``) serve it:
the registers, the program's runtime state, safety modes, the RTDE watchdog, and ur_rtde's
control script run as its register protocol.

It does not interpret URScript. An uploaded program that is ur_rtde's control script (it starts
``def rtde_control():``) is recognised and its main loop emulated as ``scripts/rtde_control.script``
of ur_rtde 1.6 runs it, one loop iteration per controller cycle (the loop ends in ``sync()``):

* ``output_int_register_0`` reads 1 (ready) while ``input_int_register_0`` is 0, and 2 once a
  command has been processed; the command is processed once, until the client clears it;
* the async status in ``output_int_register_2``: op id << 24 | write count << 16 | running << 15
  | progress, written as ``write_async_progress_register`` writes it (a new operation increments
  the id; each write the count, both modulo 128);
* an asynchronous moveL (3) starts its move thread, which begins, and marks the operation
  running, on the next cycle; a synchronous one blocks the loop until the arm arrives;
* stopL (33) / stopJ (34) as ``exec_stopl_stopj``: a running move thread is killed and signalled
  finished; an asynchronous stop is an operation of its own (and sets the stop type to linear),
  a synchronous one runs stopj until an asynchronous stop has set the type once;
* setWatchdog (35) is ``rtde_set_watchdog("input_int_register_<offset>", f, "stop")``: when that
  input is not updated for 1/f s of the controller's cycles the program stops and the arm brakes
  (a pause of the emulator's process runs no cycle, so the kicks waiting in its socket are on time);
* teach mode (18 / 19) and stop script (255).

A program that ends (stop script, a safety stop, the watchdog, the dashboard's stop, a killed
script) leaves every output register as it was: a move that was running still reads running.
The clock is injectable; ``cycle()`` is called once every ``period`` s by whoever drives it.
The plant is ``UR5Plant``'s interface (``move_linear``, ``stop``, ``halt``, ``advance``, ``moving``,
``pose``, ``q``, ``speed``, ``fault``, ``clear_fault``, ``stalled``), or the twin's arm (``TwinArmPlant``).

Where the vendor's behaviour is not known from a source, the emulation chooses and says so:
a moveL in teach mode is acknowledged and ignored (the arm follows the hand).
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass, field

from .rtde_wire import INPUTS, OUTPUTS
from .ur5_plant import UR5Plant

CB3_PERIOD_S = 0.008  # a CB3 runs its control loop and RTDE at 125 Hz
VERSION = (3, 15, 7, 106331)  # PolyScope 3.15.7, the CB3's last release line

# UR's RuntimeState, SafetyMode and RobotMode codes.
STOPPED, PLAYING = 1, 2
NORMAL, REDUCED, PROTECTIVE_STOP, RECOVERY, SAFEGUARD_STOP = 1, 2, 3, 4, 5
SYSTEM_EMERGENCY_STOP, ROBOT_EMERGENCY_STOP, VIOLATION, FAULT = 6, 7, 8, 9
SAFETY_NAMES = {NORMAL: "NORMAL", REDUCED: "REDUCED", PROTECTIVE_STOP: "PROTECTIVE_STOP", RECOVERY: "RECOVERY",
                SAFEGUARD_STOP: "SAFEGUARD_STOP", SYSTEM_EMERGENCY_STOP: "SYSTEM_EMERGENCY_STOP",
                ROBOT_EMERGENCY_STOP: "ROBOT_EMERGENCY_STOP", VIOLATION: "VIOLATION", FAULT: "FAULT"}
ROBOT_MODE_RUNNING = 7
_STATUS_BIT = {NORMAL: 0, REDUCED: 1, PROTECTIVE_STOP: 2, RECOVERY: 3, SAFEGUARD_STOP: 4,
               SYSTEM_EMERGENCY_STOP: 5, ROBOT_EMERGENCY_STOP: 6, VIOLATION: 8, FAULT: 9}
STOPPING_MODES = (PROTECTIVE_STOP, SAFEGUARD_STOP, SYSTEM_EMERGENCY_STOP, ROBOT_EMERGENCY_STOP, VIOLATION, FAULT)
# Commands the script's loop treats as real-time: processed and answered "ready", never "done".
REALTIME = {24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
MOVEL, TEACH_MODE, END_TEACH_MODE, STOPL, STOPJ, SET_WATCHDOG, STOP_SCRIPT = 3, 18, 19, 33, 34, 35, 255
# The ur_rtde versions this emulation was checked against, and what each sets up on the wire
# (``tests/test_ur_rtde_version.py`` compares the installed wheel with them): the sizes of the
# control interface's input recipes in order (it assumes their ids are 1..N), and the number of
# outputs its control and receive interfaces subscribe on a 3.15 controller.
CHECKED_UR_RTDE = {
    "1.6.5": {"input_recipes": [10, 12, 26, 1, 10, 7, 5, 2, 2, 15, 1, 13, 9, 15, 2, 14, 13, 9, 3, 11, 8, 19, 2],
              "control_outputs": 13, "receive_outputs": 57},
}
UNLOCK_REFUSED = ("Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective "
                  "stop before unlocking")
_OFFSET = re.compile(r"reg_offset_int\s*=\s*(\d+)")


def safety_status_bits(mode: int) -> int:
    bits = 1 << _STATUS_BIT[mode]
    if mode in (SYSTEM_EMERGENCY_STOP, ROBOT_EMERGENCY_STOP):
        bits |= 1 << 7  # "is emergency stopped"
    if mode in STOPPING_MODES:
        bits |= 1 << 10  # "is stopped due to safety"
    return bits


@dataclass
class _Script:
    """The running control script's globals."""

    offset: int = 0
    executing: bool = False
    blocked_until_still: bool = False  # a synchronous move or stop inside process_cmd
    move_thread: str | None = None  # None, "starting" (runs next cycle) or "running"
    move_target: tuple | None = None  # (pose, speed, acceleration) the move thread runs
    stop_thread: bool = False
    stop_type: int = 0  # 0 stopj, 1 stopl
    op_id: int = 0
    wr_count: int = 0
    watchdog: tuple[str, float] | None = None  # (input variable, min frequency)


@dataclass
class Event:
    t: float
    what: str
    detail: dict = field(default_factory=dict)


class URController:
    """One emulated CB3. ``lock`` guards everything; the servers take it for each package."""

    def __init__(self, plant=None, *, clock=time.monotonic, period: float = CB3_PERIOD_S,
                 unlock_delay_s: float = 5.0, script_start_s: float = 0.1):
        self.plant = plant or UR5Plant()
        self.clock, self.period = clock, period
        self.unlock_delay_s, self.script_start_s = unlock_delay_s, script_start_s
        self.lock = threading.RLock()
        self.started = clock()
        self.cycles = 0  # control cycles run; the RTDE timestamp counts them, exactly a period apart
        self.inputs = {name: _zero(t) for name, t in INPUTS.items()}
        self.input_updated = {name: 0.0 for name in INPUTS}  # on the controller's clock (``cycle_time``)
        self.input_arrived = {name: self.started for name in INPUTS}  # on ``clock``, for the event log
        self.int_out, self.double_out = [0] * 48, [0.0] * 48
        self.runtime_state = STOPPED
        self.safety_mode = NORMAL
        self.teach = False
        self.script: _Script | None = None
        self.script_starts = 0
        self.loaded_program = "<unnamed>"  # the dashboard's programState names it
        self._script_due: tuple[float, int] | None = None
        self._stopped_at = -1e9  # when the last protective stop happened
        self.events: list[Event] = []
        self.commands: list[tuple[float, int]] = []  # (time, id) of every command the script processed
        self.arrivals: list[tuple[float, int]] = []  # (time, id) of every command as it arrived on the wire
        self._samples: dict[str, tuple[int, object]] = {}  # plant reads of the current cycle

    # ----- what the servers and the control channel do ------------------------------------------
    def log(self, what: str, **detail) -> None:
        self.events.append(Event(self.clock(), what, detail))

    def set_inputs(self, values: dict) -> None:
        now = self.clock()
        reg = f"input_int_register_{self.script.offset if self.script else 0}"
        if values.get(reg, 0) and values[reg] != self.inputs[reg]:
            self.arrivals.append((now, values[reg]))
        ct = self.cycle_time()
        for name, v in values.items():
            self.inputs[name] = v
            self.input_updated[name], self.input_arrived[name] = ct, now

    def cycle_time(self) -> float:
        """The controller's clock: its cycles run, a period each (the RTDE timestamp)."""
        return self.cycles * self.period

    def output(self, name: str):
        """The value of an RTDE output variable now."""
        if name == "timestamp":
            return self.cycle_time()
        if name in ("actual_q", "target_q"):
            return self._sampled("q", self.plant.q)
        if name in ("actual_TCP_pose", "target_TCP_pose"):
            return self._sampled("pose", self.plant.pose)
        if name == "runtime_state":
            return self.runtime_state
        if name in ("safety_mode", "safety_status"):
            return self.safety_mode
        if name == "safety_status_bits":
            return safety_status_bits(self.safety_mode)
        if name == "robot_status_bits":  # power on, program running, teach button
            return 1 | (self.runtime_state == PLAYING) << 1 | self.teach << 2
        if name == "robot_mode":
            return ROBOT_MODE_RUNNING
        if name in ("speed_scaling", "target_speed_fraction"):
            return 1.0
        if name in ("actual_main_voltage", "actual_robot_voltage"):
            return 48.0
        if name == "joint_mode":
            return [253] * 6  # JOINT_RUNNING_MODE
        if name.startswith("output_int_register_"):
            return self.int_out[int(name.rsplit("_", 1)[1])]
        if name.startswith("output_double_register_"):
            return self.double_out[int(name.rsplit("_", 1)[1])]
        if name.startswith("input_") and name in self.inputs:
            return self.inputs[name]
        return _zero(OUTPUTS[name])

    def output_reader(self, name: str):
        """A callable that reads output variable ``name`` as ``output`` does. A client's recipe is
        read every cycle (ur_rtde's receive recipe has 57 variables, at 125 Hz), and most of its
        variables never change here: those are read once, when the recipe is set up (the receive
        recipe's package took 178 us to build, 119 us so)."""
        if name in _CHANGING or name.startswith(("output_int_register_", "output_double_register_", "input_")):
            return lambda: self.output(name)
        value = self.output(name)
        return lambda: value

    def _sampled(self, key: str, read):
        """The plant read once per control cycle, as the controller samples its joints: every
        recipe and client of a cycle gets the same value (and a twin plant is not read four times)."""
        got = self._samples.get(key)
        if got is None or got[0] != self.cycles:
            self._samples[key] = got = (self.cycles, read())
        return got[1]

    def upload(self, program: str) -> None:
        """A program arrived on the script port: it replaces the running one and starts
        ``script_start_s`` later (if the safety state allows a program to run)."""
        if self.runtime_state == PLAYING:
            self.end_program("replaced by a newly uploaded program")
        if not program.lstrip().startswith("def rtde_control():"):
            self.log("program ignored", head=program[:40])
            return
        m = _OFFSET.search(program)
        self._script_due = (self.clock() + self.script_start_s, int(m.group(1)) if m else 0)

    def end_program(self, why: str) -> None:
        """The program stops; the arm brakes; the registers keep what they held."""
        self._script_due = None
        if self.runtime_state == PLAYING:
            self.log("program stopped", why=why)
        self.runtime_state = STOPPED
        self.script = None
        self.plant.halt()

    def set_safety_mode(self, mode: int, why: str = "injected") -> None:
        self.safety_mode = mode
        self.log("safety mode", mode=SAFETY_NAMES[mode], why=why)
        if mode in STOPPING_MODES:
            self.end_program(f"safety: {SAFETY_NAMES[mode]}")
            if mode == PROTECTIVE_STOP:
                self._stopped_at = self.clock()

    def unlock_protective_stop(self) -> str:
        """The dashboard's reply to ``unlock protective stop``."""
        if self.safety_mode != PROTECTIVE_STOP:
            self.log("unlock of a released robot")
            return "Protective stop releasing"  # a released robot answers as if it released
        if self.clock() - self._stopped_at < self.unlock_delay_s:
            return UNLOCK_REFUSED
        self.safety_mode = NORMAL
        self.plant.clear_fault()
        self.log("protective stop released")
        return "Protective stop releasing"

    # ----- the controller's cycle --------------------------------------------------------------
    def cycle(self) -> None:
        with self.lock:
            self.cycles += 1
            now = self.clock()
            if self._script_due is not None and now >= self._script_due[0]:
                if self.safety_mode in (NORMAL, REDUCED):
                    self._start_script(self._script_due[1])
                self._script_due = None
            if self.teach:
                self.plant.halt()
            else:
                self.plant.advance(self.period)
            if self.plant.fault and self.safety_mode not in STOPPING_MODES:
                self.set_safety_mode(PROTECTIVE_STOP, why=self.plant.fault)
            s = self.script
            if s is None:
                return
            self._watchdog(s, now)
            if self.script is not None:
                self._threads(s)
                self._loop(s)

    def _start_script(self, offset: int) -> None:
        self.script = s = _Script(offset=offset)
        self.runtime_state = PLAYING
        self.script_starts += 1
        self.log("program started", offset=offset)
        self._write_async(s, -1)  # reset_async_progress()
        self.int_out[offset] = 1  # signal_ready()

    def _watchdog(self, s: _Script, now: float) -> None:
        if s.watchdog is None:
            return
        var, hz = s.watchdog
        gap = self.cycle_time() - self.input_updated[var]
        if gap > 1.0 / hz:
            last = self.input_arrived[var]
            self.log("watchdog", variable=var, min_hz=hz, last_update=last, stopped_at=now,
                     gap_s=gap, wall_gap_s=now - last)
            self.end_program(f"RTDE watchdog: {var} not updated for {gap:.3f} s")

    def _write_async(self, s: _Script, value: int) -> None:
        s.wr_count = (s.wr_count + 1) % 128
        if value == 0:
            s.op_id = (s.op_id + 1) % 128
        reg = s.op_id << 24 | s.wr_count << 16
        if value >= 0:
            reg |= 1 << 15 | (value & 0x7FFF)
        self.int_out[s.offset + 2] = reg

    def _threads(self, s: _Script) -> None:
        """The script's move and stop threads, run between two loop iterations."""
        if s.move_thread == "starting":
            s.move_thread = "running"
            self._write_async(s, 0)
            self.plant.move_linear(*s.move_target)
        elif s.move_thread == "running" and not self.plant.moving():
            s.move_thread = None
            self._write_async(s, -1)
        if s.stop_thread and not self.plant.moving():
            s.stop_thread = False
            self._write_async(s, -1)

    def _loop(self, s: _Script) -> None:
        off = s.offset
        cmd = self.inputs[f"input_int_register_{off}"]
        if s.blocked_until_still:
            if self.plant.moving():
                return
            s.blocked_until_still = False
            self.int_out[off] = 2  # signal_done_with_cmd()
            return
        if cmd in REALTIME:
            self.commands.append((self.clock(), cmd))
            self.log("unsupported real-time command", cmd=cmd)
            self.int_out[off] = 1
        elif cmd == 0:
            s.executing = False
            self.int_out[off] = 1
        elif not s.executing:
            s.executing = True
            self.commands.append((self.clock(), cmd))
            if self._process(s, cmd) and not s.blocked_until_still:
                self.int_out[off] = 2

    def _reg(self, s: _Script, kind: str, k: int):
        return self.inputs[f"input_{kind}_register_{k + s.offset}"]

    def _kill_move_thread(self, s: _Script) -> None:
        if s.move_thread is not None:
            if s.move_thread == "running":
                self._write_async(s, -1)
            s.move_thread = None

    def _process(self, s: _Script, cmd: int) -> bool:
        """process_cmd; False when the command ended the program."""
        if cmd == MOVEL:
            pose = [self._reg(s, "double", k) for k in range(6)]
            speed, accel = self._reg(s, "double", 6), self._reg(s, "double", 7)
            self._kill_move_thread(s)
            if self.teach:
                return True
            if self._reg(s, "int", 1) == 1:
                s.move_target = (pose, speed, accel)
                s.move_thread = "starting"
            else:
                self.plant.move_linear(pose, speed, accel)
                s.blocked_until_still = True
        elif cmd in (STOPL, STOPJ):
            decel, asynchronous = self._reg(s, "double", 0), self._reg(s, "int", 1) == 1
            if s.stop_thread:
                s.stop_thread = False
                self._write_async(s, -1)
            self._kill_move_thread(s)
            if asynchronous:
                s.stop_type = 1 if cmd == STOPL else 0
            # The stop thread, and a synchronous stop, run stopl or stopj by the stop type.
            kind = "stopl" if s.stop_type == 1 else "stopj"
            self.log("stop", kind=kind, decel=decel, asynchronous=asynchronous, speed=self.plant.speed())
            if asynchronous:
                self._write_async(s, 0)
                s.stop_thread = True
                self.plant.stop(decel)
            else:
                self.plant.stop(decel)
                s.blocked_until_still = True
        elif cmd == SET_WATCHDOG:
            s.watchdog = (f"input_int_register_{s.offset}", self._reg(s, "double", 0))
            self.input_updated[s.watchdog[0]] = self.cycle_time()
            self.input_arrived[s.watchdog[0]] = self.clock()
            self.log("watchdog set", min_hz=s.watchdog[1])
        elif cmd == TEACH_MODE:
            self.teach = True
        elif cmd == END_TEACH_MODE:
            self.teach = False
        elif cmd == STOP_SCRIPT:
            self.end_program("stop script command")
            return False
        else:
            self.log("unsupported command", cmd=cmd)
        return True


# The output variables whose values ``output`` reads from the controller's state.
_CHANGING = frozenset({"timestamp", "actual_q", "target_q", "actual_TCP_pose", "target_TCP_pose", "runtime_state",
                       "safety_mode", "safety_status", "safety_status_bits", "robot_status_bits"})


def _zero(kind: str):
    if kind.startswith("VECTOR"):
        n = 3 if kind == "VECTOR3D" else 6
        return [0.0 if kind.endswith("D") else 0] * n
    if kind == "DOUBLE":
        return 0.0
    if kind == "BOOL":
        return False
    return 0
