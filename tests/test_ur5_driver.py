"""The UR5 adapter against the fake controller: the fakes' methods and signatures are ur_rtde's,
every call the adapter makes exists on the installed classes, limits are checked before
anything is sent, and protective stops, lost links and a dead host are handled."""

import inspect
import math
import re
import threading
import time

import dashboard_client
import pytest
import rtde_control
import rtde_receive
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.emulated.rtde import (FACTORIES, SAFETY_FAULT, SAFETY_RECOVERY, SAFETY_REDUCED, SAFETY_SAFEGUARD_STOP,
                                   SAFETY_VIOLATION, FakeAsyncOperationStatus, FakeController, FakeDashboardClient,
                                   FakeRTDEControlInterface, FakeRTDEReceiveInterface, LinearPlant)
from drivers.interfaces import (ConnectionLost, DeviceError, MotionOutsideLimits, ProtectiveStop, SafetyState,
                                SafetyStop)
from drivers.ur5 import UR5

REAL = {FakeRTDEControlInterface: rtde_control.RTDEControlInterface,
        FakeRTDEReceiveInterface: rtde_receive.RTDEReceiveInterface,
        FakeDashboardClient: dashboard_client.DashboardClient,
        FakeAsyncOperationStatus: rtde_control.AsyncOperationStatus}
REAL_BY_NAME = {"RTDEControlInterface": rtde_control.RTDEControlInterface,
                "RTDEReceiveInterface": rtde_receive.RTDEReceiveInterface,
                "DashboardClient": dashboard_client.DashboardClient}
DOWN = [0.5, 0.0, 0.1, math.pi, 0.0, 0.0]
UP = [0.5, 0.0, 0.3, math.pi, 0.0, 0.0]


def real_parameter_lists(cls, name):
    """Parameter names of each overload, from pybind11's docstring signatures."""
    doc = getattr(cls, name).__doc__ or ""
    sigs = re.findall(rf"^(?:\d+\. )?{name}\((.*?)\) ->", doc, flags=re.M)
    return [[p.split(":")[0].strip() for p in s.split(",") if p.strip()][1:] for s in sigs]


@pytest.mark.parametrize("fake", list(REAL))
def test_fake_methods_exist_on_ur_rtde_with_the_same_parameters(fake):
    real = REAL[fake]
    names = [n for n, v in vars(fake).items() if callable(v) and not n.startswith("_")] + ["__init__"]
    names += [n for base in fake.__mro__[1:-1] for n, v in vars(base).items() if callable(v) and not n.startswith("_")]
    for name in set(names):
        assert hasattr(real, name), f"{real.__name__} has no {name}"
        mine = [p for p in inspect.signature(getattr(fake, name)).parameters][1:]
        assert mine in real_parameter_lists(real, name), f"{fake.__name__}.{name}{mine} differs from ur_rtde"


@pytest.fixture
def robot():
    ctl = FakeController("ur5-test", unlock_delay_s=0.2)  # the 5 s refusal has its own test
    yield ctl
    ctl.close()


def connect(**kw):
    arm = UR5("ur5-test", factories=FACTORIES, retry_delay_s=0.05, **kw)
    arm.connect()
    return arm


def test_moves_read_back_and_every_call_exists_on_ur_rtde(robot):
    arm = connect()
    arm.move_linear(DOWN, 0.25, 1.0)
    assert arm.tcp_pose() == pytest.approx(DOWN) and len(arm.joint_positions()) == 6
    arm.move_linear(UP, 0.25, 1.0, wait=False)
    assert arm.is_moving()
    time.sleep(0.05)
    arm.stop(2.0)
    assert not arm.is_moving() and 0.1 < arm.tcp_pose()[2] < 0.3
    robot.trigger_protective_stop()
    arm.clear_protective_stop()
    arm.close()
    for iface, method in set(robot.calls):
        assert hasattr(REAL_BY_NAME[iface], method), f"the adapter called {iface}.{method}, which ur_rtde lacks"


def test_limits_are_checked_before_anything_is_sent(robot):
    arm = connect()
    robot.calls.clear()
    with pytest.raises(MotionOutsideLimits, match="outside the workspace"):
        arm.move_linear([1.5, 0, 0.2, math.pi, 0, 0], 0.1, 1.0)
    with pytest.raises(MotionOutsideLimits, match="speed 2.0 m/s"):
        arm.move_linear(UP, 2.0, 1.0)
    with pytest.raises(MotionOutsideLimits, match="acceleration"):
        arm.move_linear(UP, 0.1, 50.0)
    assert ("RTDEControlInterface", "moveL") not in robot.calls
    arm.close()


def test_a_protective_stop_mid_move_raises_and_can_be_cleared(robot):
    robot.unlock_delay_s = 0.2  # the controller refuses to unlock at first
    arm = connect()
    arm.move_linear(DOWN, 0.05, 1.0, wait=False)
    time.sleep(0.05)
    robot.trigger_protective_stop()
    with pytest.raises(ProtectiveStop, match="protective stop"):
        arm.is_moving()
    with pytest.raises(ProtectiveStop):
        arm.move_linear(UP, 0.1, 1.0)
    assert arm.safety_state() is SafetyState.PROTECTIVE_STOP
    arm.clear_protective_stop()
    assert arm.safety_state() is SafetyState.NORMAL
    assert robot.calls.count(("DashboardClient", "unlockProtectiveStop")) >= 2
    arm.move_linear(UP, 0.25, 1.0)
    assert arm.tcp_pose()[2] == pytest.approx(0.3)
    arm.close()


def test_a_lost_connection_is_reconnected_or_reported(robot):
    arm = connect()
    robot.drop_connection(failed_reconnects=0)
    arm.move_linear(DOWN, 0.25, 1.0)  # reconnected transparently
    assert arm.tcp_pose()[2] == pytest.approx(0.1)
    robot.drop_connection(failed_reconnects=5)
    with pytest.raises(ConnectionLost, match="reconnecting RTDE .* failed after 5 tries"):
        arm.move_linear(UP, 0.25, 1.0)
    arm.close()


def test_connect_retries_until_the_controller_answers(robot):
    robot.reachable = False
    with pytest.raises(ConnectionLost, match=r"UR5 at ur5-test: connecting .* failed after 3 tries"):
        UR5("ur5-test", factories=FACTORIES, connect_retries=3, retry_delay_s=0.01).connect()
    threading.Timer(0.1, lambda: setattr(robot, "reachable", True)).start()
    arm = connect(connect_retries=20)
    assert arm.connected
    arm.close()


def test_the_watchdog_stops_the_arm_when_the_host_stops_kicking(robot):
    arm = connect(watchdog_hz=5.0)
    arm.move_linear(DOWN, 0.01, 1.0, wait=False)
    time.sleep(0.4)
    assert not robot.watchdog_tripped  # kicked while alive
    arm._quit.set()  # the host process hangs or dies: no more kicks
    time.sleep(0.5)
    assert robot.watchdog_tripped and not robot.plant.moving()
    z = robot.plant.pose()[2]
    time.sleep(0.05)
    assert robot.plant.pose()[2] == z


def test_freedrive_blocks_motion_until_it_is_switched_off(robot):
    arm = connect()
    arm.freedrive(True)
    with pytest.raises(DeviceError, match="refused moveL"):
        arm.move_linear(DOWN, 0.25, 1.0)
    arm.freedrive(False)
    arm.move_linear(DOWN, 0.25, 1.0)
    assert arm.tcp_pose()[2] == pytest.approx(0.1)
    arm.close()


# ----- ur_rtde's own behaviour, as its control script and client have it ------------------------

@settings(max_examples=300, deadline=None)
@given(st.integers(-2 ** 31, 2 ** 31 - 1))
def test_the_fake_async_status_decodes_the_register_as_ur_rtde_does(v):
    real, fake = rtde_control.AsyncOperationStatus(v), FakeAsyncOperationStatus(v)
    assert (fake.value(), fake.isAsyncOperationRunning(), fake.operationId(), fake.progress(), fake.changeCount()) == \
        (real.value(), real.isAsyncOperationRunning(), real.operationId(), real.progress(), real.changeCount())
    assert fake.equals(FakeAsyncOperationStatus(v)) and not fake.equals(FakeAsyncOperationStatus(v ^ 1))


def test_the_register_reads_not_running_until_the_script_picks_the_move_up(robot):
    robot.pickup_s = 0.5
    c = FakeRTDEControlInterface("ur5-test")
    before = c.getAsyncOperationProgressEx()
    assert c.moveL(DOWN, 0.25, 1.0, True)
    assert not c.getAsyncOperationProgressEx().isAsyncOperationRunning()  # as ur_rtde's example expects
    time.sleep(0.6)
    now = c.getAsyncOperationProgressEx()
    assert now.isAsyncOperationRunning() and now.operationId() == before.operationId() + 1


def test_a_move_counts_as_moving_from_the_moment_it_is_sent(robot):
    robot.pickup_s = 0.1
    arm = connect()
    arm.move_linear(DOWN, 0.25, 1.0, wait=False)
    assert arm.is_moving()  # the script has not picked it up yet, but it will move
    while arm.is_moving():
        time.sleep(0.005)
    assert arm.tcp_pose()[2] == pytest.approx(0.1)
    arm.move_linear(UP, 0.25, 1.0)  # a waited move returns at its end, not before it starts
    assert arm.tcp_pose()[2] == pytest.approx(0.3)
    arm.close()


def _raises_within(seconds, fn, exc=DeviceError):
    deadline = time.monotonic() + seconds
    with pytest.raises(exc) as info:
        while time.monotonic() < deadline:
            fn()
            time.sleep(0.01)
    return info.value


def test_a_script_that_dies_without_a_stop_ends_the_move_with_an_error(robot):
    arm = connect()
    arm.move_linear(DOWN, 0.02, 1.0, wait=False)
    time.sleep(0.1)
    robot.kill_script()  # the pendant's stop: no protective stop, the register still says running
    assert robot.async_register() >> 15 & 1
    e = _raises_within(1.0, arm.is_moving)
    assert "control script stopped" in str(e)
    threading.Timer(0.1, robot.kill_script).start()
    robot._start_script()
    arm._arm_watchdog()
    with pytest.raises(DeviceError, match="control script stopped"):
        arm.move_linear(DOWN, 0.02, 1.0)  # a waited move too (10 s long: the kill comes first)
    arm.close()


class StuckPlant(LinearPlant):
    """An arm that accepts a move and never gets anywhere (a jammed joint, a held brake)."""

    def move(self, pose, speed, accel):
        self._frozen = None
        self._dur = 1e9


def test_a_move_that_makes_no_progress_times_out(tmp_path):
    ctl = FakeController("ur5-stuck", StuckPlant())
    try:
        arm = UR5("ur5-stuck", factories=FACTORIES, retry_delay_s=0.05)
        arm.connect()
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match="did not end within"):
            arm.move_linear([0.5, 0.0, 0.25, math.pi, 0.0, 0.0], 0.25, 1.0)
        assert time.monotonic() - t0 < 3.0
        assert ctl.stops  # and the arm was told to stop
        arm.close()
    finally:
        ctl.close()


def test_stop_is_a_linear_stop_polled_to_its_end(robot):
    arm = connect()
    arm.move_linear(DOWN, 0.05, 1.0, wait=False)
    time.sleep(0.1)
    arm.stop(2.0)
    assert robot.stops == ["stopl"]  # a synchronous stopL would have run the script's stopj
    assert not arm.is_moving() and not robot.plant.moving()
    arm.close()


def test_every_script_start_gets_the_watchdog_again(robot):
    arm = connect(watchdog_hz=5.0)
    robot.restart_script_internally()  # ur_rtde reconnecting by itself after a dropped link
    assert robot.watchdog_hz is None
    deadline = time.monotonic() + 1.5  # the script starts 0.1 s later; the kicker sees it within a period
    while robot.watchdog_hz is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert robot.watchdog_hz == 5.0 and arm.watchdog_arms >= 2
    arm._quit.set()  # the host dies: the re-armed watchdog must stop the arm
    time.sleep(0.5)
    assert robot.watchdog_tripped


def test_ur_rtde_runtime_errors_become_device_errors(robot):
    arm = connect()
    robot.drop_connection(failed_reconnects=100)
    for call in (arm.stop, arm.tcp_pose, arm.safety_state, lambda: arm.move_linear(UP, 0.1, 1.0)):
        with pytest.raises(DeviceError) as info:
            call()
        assert isinstance(info.value, DeviceError) and "UR5 at ur5-test" in str(info.value)
    arm.close()


def test_unlock_waits_out_the_controllers_five_seconds_and_the_script_restart():
    ctl = FakeController("ur5-unlock")  # unlock_delay_s = 5.0, as a real controller
    try:
        arm = UR5("ur5-unlock", factories=FACTORIES)  # the adapter's defaults
        arm.connect()
        ctl.trigger_protective_stop()
        t0 = time.monotonic()
        arm.clear_protective_stop()
        assert time.monotonic() - t0 >= 5.0 and not ctl.protective
        assert ctl.unlocks_when_released == 0  # never unlocked a released robot
        assert ctl.watchdog_hz == arm.watchdog_hz  # the re-uploaded script has the watchdog
        arm.move_linear(DOWN, 0.25, 1.0)  # the next move waits for the uploaded script
        assert arm.tcp_pose()[2] == pytest.approx(0.1)
        arm.close()
    finally:
        ctl.close()


@pytest.mark.parametrize("mode, state", [(SAFETY_SAFEGUARD_STOP, SafetyState.SAFEGUARD_STOP),
                                         (SAFETY_FAULT, SafetyState.FAULT),
                                         (SAFETY_VIOLATION, SafetyState.VIOLATION),
                                         (SAFETY_RECOVERY, SafetyState.RECOVERY),
                                         (SAFETY_REDUCED, SafetyState.REDUCED)])
def test_every_safety_mode_is_reported_and_refuses_motion(robot, mode, state):
    arm = connect()
    robot.set_safety_mode(mode)
    assert arm.safety_state() is state
    with pytest.raises(SafetyStop, match=state.value.replace("_", " ")):
        arm.move_linear(DOWN, 0.25, 1.0)
    arm.close()


def test_a_receive_drop_reconnects_only_receive_and_the_kicker_keeps_kicking(robot):
    robot.call_delay_s["reconnect"] = 0.8  # a slow reconnect: four watchdog periods at 5 Hz
    arm = connect(watchdog_hz=5.0)
    starts = robot.script_starts
    arm.move_linear(DOWN, 0.1, 1.0, wait=False)
    time.sleep(0.1)
    robot.drop_link("RTDEReceiveInterface")
    while arm.is_moving():
        time.sleep(0.01)
    assert robot.script_starts == starts  # the control script was not re-uploaded mid-move
    assert not robot.watchdog_tripped  # the kicker did not wait behind the receive reconnect
    assert arm.tcp_pose()[2] == pytest.approx(0.1)
    arm.close()


def test_a_half_turn_reported_with_either_sign_is_no_turn_at_all():
    from drivers.ur5 import tool_turn

    assert tool_turn(UP, [0.5, 0.0, 0.3, -math.pi, 0.0, 0.0]) == pytest.approx(0.0, abs=1e-9)
    assert tool_turn(UP, [0.5, 0.0, 0.3, 0.0, math.pi, 0.0]) == pytest.approx(math.pi, abs=1e-9)
