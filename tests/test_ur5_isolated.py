"""The UR5 with ur_rtde in a child process (``IsolatedUR5``), against the controller emulator:
ur_rtde's crash after a link drop, a hang or a kill of its process ends the move with a
``ConnectionLost`` in the trial's process, which lives on; the controller's watchdog stops the
arm; and ur_rtde's GIL-holding constructors no longer freeze this process's threads."""

import math
import os
import signal
import threading
import time

import pytest

from drivers.emulated.ur_process import ControllerProcess
from drivers.interfaces import ConnectionLost, DeviceError
from drivers.stream import DEFAULT_STALL_S
from drivers.priority import set_timer_slack, timer_slack
from drivers.ur5_isolated import UR_RTDE_TIMER_SLACK_S, IsolatedUR5

DOWN = [0.5, 0.0, 0.1, math.pi, 0.0, 0.0]
UP = [0.5, 0.0, 0.3, math.pi, 0.0, 0.0]
WATCHDOG_HZ = 5.0
CYCLE = 0.008

pytestmark = pytest.mark.timeout(90)


@pytest.fixture
def robot(loopback):
    with ControllerProcess(loopback, unlock_delay_s=0.3, tcp_offset_m=0.2) as emu:
        yield emu


@pytest.fixture
def arm(robot):
    a = IsolatedUR5(robot.address, retry_delay_s=0.1, watchdog_hz=WATCHDOG_HZ)
    a.connect()
    a.move_linear(UP, 0.25, 1.0)
    yield a
    a.close()


def _moving_until_it_raises(arm, within_s: float):
    deadline = time.monotonic() + within_s
    with pytest.raises(DeviceError) as info:
        while True:
            arm.is_moving()
            assert time.monotonic() < deadline, "the move went on"
            time.sleep(CYCLE)
    return info.value


@pytest.mark.parametrize("sig", [signal.SIGSEGV, signal.SIGKILL])
def test_a_client_that_dies_mid_move_is_a_connection_lost_and_the_watchdog_stops_the_arm(robot, arm, sig):
    arm.move_linear(DOWN, 0.02, 1.0, wait=False)
    time.sleep(0.2)
    os.kill(arm.child_pid, sig)
    e = _moving_until_it_raises(arm, 2.0)
    assert isinstance(e, ConnectionLost) and sig.name in str(e) and "UR5 at" in str(e)
    assert "stopped through the dashboard ('Stopped')" in str(e)
    st = robot.state()
    assert st["runtime_state"] == 1 and not st["moving"]
    (stop,) = [x for x in robot.events("program stopped") if x["why"] == "dashboard stop"]
    with pytest.raises(ConnectionLost, match="refused"):
        arm.tcp_pose()  # every later call says why, at once
    arm.connect()  # a new client: the trial's --resume starts here
    arm.move_linear(UP, 0.25, 1.0)
    time.sleep(3 * CYCLE)  # the receive package of the move's last cycle may come a cycle late
    assert arm.tcp_pose()[2] == pytest.approx(0.3, abs=1e-3)


def test_without_the_dashboard_the_watchdog_stops_the_arm_of_a_dead_client(robot, arm, monkeypatch):
    monkeypatch.setattr("drivers.ur5_isolated.DASHBOARD_PORT", 1)  # nothing listens there
    arm.move_linear(DOWN, 0.02, 1.0, wait=False)
    time.sleep(0.2)
    os.kill(arm.child_pid, signal.SIGKILL)
    e = _moving_until_it_raises(arm, 2.0)
    assert "watchdog" in str(e)
    st = robot.wait_for(lambda s: s["runtime_state"] == 1, 1.0, "the watchdog's stop")
    (trip,) = robot.events("watchdog")  # the time from the host's last kick to the arm's stop
    assert 1 / WATCHDOG_HZ <= trip["gap_s"] <= 1 / WATCHDOG_HZ + 0.1 and not st["moving"]


def test_a_hung_client_is_killed_after_its_call_timeout(robot, arm):
    arm.call_timeout_s = 0.5
    arm.move_linear(DOWN, 0.02, 1.0, wait=False)
    os.kill(arm.child_pid, signal.SIGSTOP)
    e = _moving_until_it_raises(arm, 3.0)
    assert isinstance(e, ConnectionLost) and "hung" in str(e)
    st = robot.state()
    assert st["runtime_state"] == 1 and not st["moving"]


def test_a_link_drop_mid_move_ends_the_move_and_the_arm_stops(robot, arm):
    """ur_rtde reconnects by itself (and may crash doing so): whichever happens, the move ends
    with an error here and the arm stands still."""
    arm.move_linear(DOWN, 0.02, 1.0, wait=False)
    time.sleep(0.2)
    robot.call("drop", link="rtde")
    _moving_until_it_raises(arm, 3.0)
    st = robot.wait_for(lambda s: not s["moving"], 1.0, "the arm standing still")
    assert st["pose"][2] > 0.25  # stopped near where it was, not driven on to the target


def test_the_parents_threads_run_on_while_ur_rtde_connects_and_moves(robot):
    """ur_rtde's constructors hold the GIL; in the child they cannot stall a reader here."""
    gaps, quit_ = [], threading.Event()

    def ticker():
        last = time.monotonic()
        while not quit_.wait(0.001):
            now = time.monotonic()
            gaps.append(now - last)
            last = now

    t = threading.Thread(target=ticker)
    t.start()
    try:
        arm = IsolatedUR5(robot.address, retry_delay_s=0.1)
        arm.connect()
        arm.move_linear(UP, 0.25, 1.0)
        arm.move_linear(DOWN, 0.25, 1.0, wait=False)
        time.sleep(0.1)
        arm.stop(2.0)
        arm.close()
    finally:
        quit_.set()
        t.join()
    assert max(gaps) < DEFAULT_STALL_S / 2, f"the longest gap was {max(gaps) * 1000:.0f} ms"


def test_a_call_given_up_on_never_answers_the_next_one(arm):
    """Ctrl-C while a call waits for the child's answer: that answer still comes, and read as
    the next call's it would answer every call after it one late (the stop after a Ctrl-C got
    the move's answer, the safety state the stop's None, and the trial's abort crashed)."""
    from drivers.interfaces import SafetyState

    poll, interrupts = arm._conn.poll, [KeyboardInterrupt()]

    def ctrl_c_once(timeout):
        if interrupts:
            raise interrupts.pop()
        return poll(timeout)

    arm._conn.poll = ctrl_c_once
    with pytest.raises(KeyboardInterrupt):
        arm.tcp_pose()
    assert arm.safety_state() is SafetyState.NORMAL
    assert arm.tcp_pose()[2] == pytest.approx(UP[2], abs=1e-3)


def test_ur_rtdes_threads_wake_at_a_millisecond_grain(arm):
    """ur_rtde's receive threads poll with a 100 us sleep; the child sets a 1 ms timer slack
    before ur_rtde starts them (they inherit it), which took the idle child from 17 % of a core
    to 6.5 %. The slack of the child's main thread is what its threads were started with."""
    with open(f"/proc/{arm.child_pid}/timerslack_ns") as f:
        assert int(f.read()) == round(UR_RTDE_TIMER_SLACK_S * 1e9)
    got, before = [], timer_slack()

    def started_after():
        assert set_timer_slack(0.002)
        inner = threading.Thread(target=lambda: got.append(timer_slack()))
        inner.start()
        inner.join()

    t = threading.Thread(target=started_after)
    t.start()
    t.join()
    assert got == [0.002]  # a thread started after the call has the slack
    assert timer_slack() == before  # and the caller's own thread is left as it was
