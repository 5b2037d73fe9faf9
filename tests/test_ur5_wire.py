"""The UR5 driver through the installed ur_rtde wheel, against the controller emulator on the
wire (RTDE, dashboard, script port), which runs in a process of its own: every vendor behaviour
the driver handles, shown through the real client."""

import math
import os
import re
import signal
import time

import pytest

from conftest import controller_said
from drivers.emulated.rtde_wire import OUTPUTS
from drivers.emulated.ur_controller import FAULT, PLAYING, RECOVERY, REDUCED, SAFEGUARD_STOP, VIOLATION, URController
from drivers.emulated.ur_process import ControllerProcess
from drivers.interfaces import DeviceError, MotionOutsideLimits, ProtectiveStop, SafetyState, SafetyStop
from drivers.ur5 import UR5

TCP_OFFSET = 0.2
DOWN = [0.5, 0.0, 0.1, math.pi, 0.0, 0.0]
UP = [0.5, 0.0, 0.3, math.pi, 0.0, 0.0]

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def robot(loopback):
    with ControllerProcess(loopback, unlock_delay_s=0.3, tcp_offset_m=TCP_OFFSET) as emu:
        yield emu
        print(controller_said(emu.address))  # shown with a failed test's output


_OPEN: list[UR5] = []


@pytest.fixture(autouse=True)
def _close_arms():
    """A failed test still lets go of its clients (else ur_rtde goes on reconnecting in here)."""
    yield
    while _OPEN:
        _OPEN.pop().close()


def connect(emu, **kw) -> UR5:
    arm = UR5(emu.address, retry_delay_s=0.1, **kw)
    _OPEN.append(arm)
    arm.connect()
    return arm


def settled_pose(arm) -> list[float]:
    """The TCP a few cycles after a waited move returned: the receive interface's package of
    the cycle a move ends in may come a cycle after the control interface's "done"."""
    time.sleep(3 * 0.008)
    return arm.tcp_pose()


def same_pose(a, b, tol=1e-3) -> bool:
    """Positions equal and orientations equal as rotations (a rotation vector of length pi
    and its negative are the same turn), to a millimetre and a milliradian."""
    from scipy.spatial.transform import Rotation

    turn = (Rotation.from_rotvec(a[3:]).inv() * Rotation.from_rotvec(b[3:])).magnitude()
    return math.dist(a[:3], b[:3]) < tol and turn < tol


def commands(emu) -> list[int]:
    return [c for _, c in emu.state()["commands"]]


def test_moves_read_back_with_joints_and_pose_agreeing(robot):
    arm = connect(robot)
    arm.move_linear(UP, 0.25, 1.0)
    assert same_pose(settled_pose(arm), UP)
    arm.move_linear(DOWN, 0.25, 1.0)
    st = robot.state()
    assert same_pose(st["pose"], DOWN) and same_pose(settled_pose(arm), DOWN)
    assert arm.joint_positions() == pytest.approx(st["q"], abs=1e-6)
    assert 3 in commands(robot)  # moveL arrived as the script's command 3
    arm.close()
    assert robot.state()["runtime_state"] == 1  # close() stops the control script


def test_limits_are_checked_before_anything_is_sent(robot):
    arm = connect(robot)
    before = commands(robot)
    with pytest.raises(MotionOutsideLimits, match="outside the workspace"):
        arm.move_linear([1.5, 0, 0.2, math.pi, 0, 0], 0.1, 1.0)
    with pytest.raises(MotionOutsideLimits, match="speed 2.0 m/s"):
        arm.move_linear(UP, 2.0, 1.0)
    assert commands(robot).count(3) == before.count(3)
    arm.close()


def test_the_async_register_reads_not_running_until_the_script_picks_the_move_up(robot):
    import rtde_control

    c = rtde_control.RTDEControlInterface(robot.address)
    before = c.getAsyncOperationProgressEx()
    assert c.moveL(DOWN, 0.05, 1.0, True)
    first = c.getAsyncOperationProgressEx()  # right after moveL returned: not picked up yet
    assert not first.isAsyncOperationRunning() and first.operationId() == before.operationId()
    deadline = time.monotonic() + 1.0
    while not c.getAsyncOperationProgressEx().isAsyncOperationRunning():
        assert time.monotonic() < deadline
        time.sleep(0.001)
    assert c.getAsyncOperationProgressEx().operationId() == before.operationId() + 1
    c.stopL(2.0, True)
    c.stopScript()
    c.disconnect()


def test_stop_is_an_asynchronous_stopl_polled_to_its_end(robot):
    arm = connect(robot)
    arm.move_linear(UP, 0.25, 1.0)
    arm.move_linear(DOWN, 0.05, 1.0, wait=False)
    time.sleep(0.3)
    arm.stop(2.0)
    stops = robot.events("stop")
    assert [e["kind"] for e in stops] == ["stopl"] and stops[0]["asynchronous"]
    st = robot.state()
    assert not st["moving"] and 0.1 < st["pose"][2] < 0.3 and not arm.is_moving()
    arm.close()


def test_a_protective_stop_mid_move_raises_and_is_cleared_through_the_dashboard(robot):
    arm = connect(robot)
    starts = robot.state()["script_starts"]
    arm.move_linear(DOWN, 0.05, 1.0, wait=False)
    time.sleep(0.1)
    robot.call("protective_stop")
    with pytest.raises(ProtectiveStop, match="protective stop"):
        while arm.is_moving():
            time.sleep(0.008)
    assert arm.safety_state() is SafetyState.PROTECTIVE_STOP
    arm.clear_protective_stop()
    assert arm.safety_state() is SafetyState.NORMAL
    unlocks = [e for e in robot.events("dashboard") if e["command"] == "unlock protective stop"]
    assert len(unlocks) >= 2  # refused for unlock_delay_s, then released
    st = robot.state()
    assert st["script_starts"] == starts + 1 and st["watchdog"] == ["input_int_register_0", 5.0]
    arm.move_linear(UP, 0.25, 1.0)
    assert settled_pose(arm)[2] == pytest.approx(0.3, abs=1e-3)
    arm.close()


def test_a_script_that_dies_without_a_stop_ends_the_move_with_an_error(robot):
    arm = connect(robot)
    arm.move_linear(DOWN, 0.02, 1.0, wait=False)
    time.sleep(0.2)
    robot.call("kill_script")  # the pendant's stop button: no safety stop
    import rtde_control

    assert rtde_control.AsyncOperationStatus(0).isAsyncOperationRunning() is False
    with pytest.raises(DeviceError, match="control script stopped"):
        while arm.is_moving():
            time.sleep(0.008)
    arm.close()


def test_a_move_that_makes_no_progress_times_out_and_is_stopped(robot):
    arm = connect(robot)
    arm.move_linear(UP, 0.25, 1.0)
    robot.call("stall")
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="did not end within") as e:
        arm.move_linear([0.5, 0.0, 0.25, math.pi, 0.0, 0.0], 0.25, 1.0)
    took = time.monotonic() - t0
    said = float(re.search(r"within (\d+\.\d) s", str(e.value)).group(1))
    assert said <= took < 2 * said  # the move's allowance, a duration (not the monotonic deadline it ended at)
    assert robot.events("stop")  # the arm was told to stop
    arm.close()


def test_the_watchdog_stops_the_arm_when_the_host_stops_kicking(robot):
    arm = connect(robot, watchdog_hz=5.0)
    arm.move_linear(DOWN, 0.01, 1.0, wait=False)
    time.sleep(0.5)
    assert not robot.events("watchdog")  # kicked while alive
    arm._quit.set()  # the host hangs: no more kicks
    st = robot.wait_for(lambda s: s["runtime_state"] == 1, 2.0, "the watchdog's stop")
    (trip,) = robot.events("watchdog")
    assert 0.2 <= trip["gap_s"] <= 0.2 + 0.1 and not st["moving"]  # the emulator checks once a cycle, late when starved


def test_a_pause_of_the_emulators_process_is_not_held_against_the_client(robot):
    """A real controller never pauses; the emulator's process can (a loaded machine, a garbage
    collection). Stopped for four watchdog periods while the client goes on kicking, it runs no
    cycles and so counts no controller time: the script still runs afterwards (the kicks waited
    in the socket), and the pause is in the emulator's log."""
    arm = connect(robot, watchdog_hz=5.0)
    time.sleep(0.3)
    os.kill(robot.proc.pid, signal.SIGSTOP)
    try:
        time.sleep(0.8)
    finally:
        os.kill(robot.proc.pid, signal.SIGCONT)
    time.sleep(0.5)
    assert not robot.events("watchdog") and robot.state()["runtime_state"] == PLAYING
    assert max(e["behind_s"] for e in robot.events("emulator paused")) >= 0.7
    arm.move_linear(UP, 0.25, 1.0)  # and the arm still moves
    arm.close()


def test_the_watchdog_counts_controller_cycles_so_the_emulators_own_pause_trips_nothing():
    """The race a loaded machine plays in the emulator's process: after a pause of it, the
    cycle may run before the kicks that waited in the socket are read. On the controller's clock
    (its cycles) no time passed during the pause, so nothing trips; cycles run without a kick
    trip it after 1/f s of cycles."""
    t = [0.0]
    ctl = URController(clock=lambda: t[0], script_start_s=0.0)

    def run(seconds: float) -> None:
        for _ in range(round(seconds / ctl.period)):
            t[0] += ctl.period
            ctl.cycle()

    ctl.upload("def rtde_control():\n  reg_offset_int = 0\n")
    run(0.016)
    ctl.set_inputs({"input_double_register_0": 5.0, "input_int_register_0": 35})  # setWatchdog(5 Hz)
    run(0.016)
    ctl.set_inputs({"input_int_register_0": 0})
    run(0.016)
    assert ctl.script.watchdog == ("input_int_register_0", 5.0)
    t[0] += 1.0  # the emulator's process stood still for a second
    run(ctl.period)  # its cycle comes first
    ctl.set_inputs({"input_int_register_0": 0})  # then the kick that waited
    run(0.1)
    assert ctl.runtime_state == PLAYING and not [e for e in ctl.events if e.what == "watchdog"]
    run(0.3)  # no more kicks
    (trip,) = [e for e in ctl.events if e.what == "watchdog"]
    assert ctl.runtime_state != PLAYING and 0.2 < trip.detail["gap_s"] <= 0.2 + 1.5 * ctl.period


def test_every_script_start_gets_the_watchdog_again(robot):
    arm = connect(robot, watchdog_hz=5.0)
    assert robot.state()["watchdog"] == ["input_int_register_0", 5.0]
    arm._ctl("reuploadScript")  # a script start nobody asked the driver for
    robot.wait_for(lambda s: s["script_starts"] == 2 and s["watchdog"], 2.0, "the re-armed watchdog")
    arm.close()


@pytest.mark.parametrize("mode, state", [(SAFEGUARD_STOP, SafetyState.SAFEGUARD_STOP), (FAULT, SafetyState.FAULT),
                                         (VIOLATION, SafetyState.VIOLATION), (RECOVERY, SafetyState.RECOVERY),
                                         (REDUCED, SafetyState.REDUCED)])
def test_every_safety_mode_is_reported_and_refuses_motion(robot, mode, state):
    arm = connect(robot)
    robot.call("safety_mode", mode=mode)
    deadline = time.monotonic() + 1.0  # the next RTDE package carries it
    while arm.safety_state() is not state:
        assert time.monotonic() < deadline, f"still {arm.safety_state()}"
        time.sleep(0.005)
    with pytest.raises(SafetyStop, match=state.value.replace("_", " ")):
        arm.move_linear(DOWN, 0.25, 1.0)
    arm.close()


def test_freedrive_blocks_motion_until_it_is_switched_off(robot):
    arm = connect(robot)
    arm.freedrive(True)
    assert robot.state()["teach"]
    arm.move_linear(UP, 0.25, 1.0, wait=False)
    time.sleep(0.1)
    assert not robot.state()["moving"]  # the arm follows the hand, not the command
    arm.freedrive(False)
    arm.move_linear(UP, 0.25, 1.0)
    assert settled_pose(arm)[2] == pytest.approx(0.3, abs=1e-3)
    arm.close()


def test_connect_fails_with_the_hosts_name_when_no_controller_answers(loopback):
    from drivers.interfaces import ConnectionLost

    with pytest.raises(ConnectionLost, match=f"UR5 at {loopback}: connecting RTDE receive failed after 2 tries"):
        UR5(loopback, connect_retries=2, retry_delay_s=0.05).connect()


def test_unlock_waits_out_the_controllers_refusal_and_the_script_restart(loopback):
    """Through ur_rtde's dashboard client: refused unlocks, then the script uploaded again and the
    watchdog armed in it. The CB3's full 5 s refusal is waited out on fake time
    (``test_ur5_driver.py``); here the controller refuses for 1 s."""
    with ControllerProcess(loopback, unlock_delay_s=1.0, tcp_offset_m=TCP_OFFSET) as emu:
        arm = UR5(emu.address)  # the driver's defaults
        _OPEN.append(arm)
        arm.connect()
        arm.move_linear(UP, 0.25, 1.0)
        emu.call("protective_stop")
        t0 = time.monotonic()
        while arm.safety_state() is not SafetyState.PROTECTIVE_STOP:  # as a trial sees it first
            assert time.monotonic() - t0 < 1.0
            time.sleep(0.005)
        arm.clear_protective_stop()
        assert time.monotonic() - t0 >= 1.0 and emu.state()["safety_mode"] == "NORMAL"
        refused = [e for e in emu.events("dashboard") if e["command"] == "unlock protective stop"]
        assert len(refused) >= 2  # tried while refused, then released
        assert not emu.events("unlock of a released robot")
        assert emu.state()["watchdog"] == ["input_int_register_0", arm.watchdog_hz]  # armed in the new script
        arm.move_linear(DOWN, 0.25, 1.0)
        assert same_pose(settled_pose(arm), DOWN)


def test_ur_rtdes_dashboard_client_reads_the_cb3_replies(robot):
    import dashboard_client
    import rtde_control

    d = dashboard_client.DashboardClient(robot.address)
    d.connect()
    assert (d.robotmode(), d.safetymode(), d.polyscopeVersion()) == ("Robotmode: RUNNING", "Safetymode: NORMAL",
                                                                    "3.15.7.106331")
    c = rtde_control.RTDEControlInterface(robot.address)
    assert d.running() and d.programState().startswith("PLAYING")
    d.stop()
    robot.wait_for(lambda s: s["runtime_state"] == 1, 1.0, "the dashboard's stop")
    assert not d.running()
    with pytest.raises(RuntimeError, match="Failed to execute: play"):
        d.play()  # a script sent to the script port is no loaded program
    with pytest.raises(RuntimeError, match="File not found"):
        d.loadURP("dagrd.urp")
    d.closeSafetyPopup()
    robot.call("protective_stop")
    deadline = time.monotonic() + 1.0
    while d.safetymode() != "Safetymode: PROTECTIVE_STOP":
        assert time.monotonic() < deadline
    with pytest.raises(RuntimeError, match="Cannot unlock protective stop until 5s"):
        d.unlockProtectiveStop()
    time.sleep(0.35)  # the fixture's controller refuses for 0.3 s
    d.unlockProtectiveStop()
    assert d.safetymode() == "Safetymode: NORMAL"
    c.disconnect()
    d.disconnect()


def test_a_recipes_readers_read_what_the_controller_reports_as_its_state_changes():
    """The emulator reads a client's recipe through readers set up once (most variables never
    change, and are read once): each must still give what ``output`` gives after every kind of
    change a client can see: cycles, safety mode, teach, program state, registers, inputs."""
    ctl = URController()
    readers = {name: ctl.output_reader(name) for name in OUTPUTS}

    def changes():
        yield
        for _ in range(3):
            ctl.cycle()
        yield
        ctl.set_safety_mode(REDUCED)
        yield
        ctl.teach, ctl.runtime_state = True, PLAYING
        yield
        ctl.int_out[0], ctl.double_out[3] = 7, 1.5
        ctl.inputs["input_int_register_24"] = 5
        yield

    for _ in changes():
        assert {n: r() for n, r in readers.items()} == {n: ctl.output(n) for n in OUTPUTS}
