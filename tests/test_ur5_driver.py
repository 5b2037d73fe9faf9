"""Unit tests of the UR5 driver that need no robot, against the Python fake of ur_rtde's classes
(``drivers.emulated.rtde``): the fakes' methods and signatures are ur_rtde's, the async status
decodes as ur_rtde's does, and what the controller emulator cannot stage cheaply (a reconnect
that fails N times, a reconnect slower than the watchdog period) is handled. Every vendor
behaviour is shown through the installed ur_rtde on the wire in ``tests/test_ur5_wire.py``."""

import inspect
import math
import re
import time

import dashboard_client
import pytest
import rtde_control
import rtde_receive
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.clock import FakeClock
from drivers.emulated.rtde import (FACTORIES, FakeAsyncOperationStatus, FakeController, FakeDashboardClient,
                                   FakeRTDEControlInterface, FakeRTDEReceiveInterface)
from drivers.interfaces import ConnectionLost, DeviceError, ProtectiveStop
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


def test_a_lost_connection_is_reconnected_or_reported(robot):
    arm = connect()
    robot.drop_connection(failed_reconnects=0)
    arm.move_linear(DOWN, 0.25, 1.0)  # reconnected transparently
    assert arm.tcp_pose()[2] == pytest.approx(0.1)
    robot.drop_connection(failed_reconnects=5)
    with pytest.raises(ConnectionLost, match="reconnecting RTDE .* failed after 5 tries"):
        arm.move_linear(UP, 0.25, 1.0)
    arm.close()


# ----- deadlines on fake time: the fake controller and the driver on the test's clock ------------

@pytest.fixture
def fake_time():
    clock = FakeClock()
    ctl = FakeController("ur5-fake-time", clock=clock)  # a CB3's 5 s unlock refusal
    yield clock, ctl
    ctl.close()


def fake_arm(clock, **kw) -> UR5:
    return UR5("ur5-fake-time", factories=FACTORIES, clock=clock, **kw)


def test_connect_retries_until_the_controller_answers(fake_time):
    clock, robot = fake_time
    robot.reachable = False
    t0 = clock.now
    with pytest.raises(ConnectionLost, match=r"UR5 at ur5-fake-time: connecting .* failed after 3 tries"):
        fake_arm(clock, connect_retries=3).connect()
    assert clock.now - t0 == pytest.approx(2.0)  # two waits of retry_delay_s between three tries
    clock.call_later(2.5, lambda: setattr(robot, "reachable", True))
    t0 = clock.now
    arm = fake_arm(clock)
    arm.connect()  # the fourth try, 3 s on
    assert arm.connected and clock.now - t0 == pytest.approx(3.0)
    arm.close()


def test_unlock_waits_out_the_controllers_five_seconds_and_restarts_the_script(fake_time):
    """The dashboard refuses an unlock for 5 s after a protective stop: the driver tries every
    0.25 s until it is released (never once it is), then waits for the script it uploads again and
    arms the watchdog in it."""
    clock, robot = fake_time
    arm = fake_arm(clock)
    arm.connect()
    arm.move_linear(DOWN, 0.25, 1.0)
    starts = robot.script_starts
    robot.trigger_protective_stop()
    t0 = clock.now
    arm.clear_protective_stop()
    assert 5.0 <= clock.now - t0 <= 5.0 + 0.25 + robot.script_start_s + 0.02
    assert not robot.protective and robot.unlocks_when_released == 0
    assert robot.script_starts == starts + 1 and robot.watchdog_hz == arm.watchdog_hz
    refused = [c for c in robot.calls if c == ("DashboardClient", "unlockProtectiveStop")]
    assert len(refused) == 21  # at 0, 0.25, ... 5.0 s: twenty refused, the last one released it
    arm.move_linear(UP, 0.25, 1.0)
    assert arm.tcp_pose()[2] == pytest.approx(0.3)
    arm.close()


def test_a_stop_that_outlasts_the_unlock_window_is_reported(fake_time):
    clock, robot = fake_time
    robot.unlock_delay_s = 60.0  # a stop nobody can clear from here
    arm = fake_arm(clock)
    arm.connect()
    robot.trigger_protective_stop()
    t0 = clock.now
    with pytest.raises(ProtectiveStop, match=r"not released within 8.0 s \(.*Cannot unlock protective stop"):
        arm.clear_protective_stop()
    assert 8.0 <= clock.now - t0 <= 8.3
    arm.close()


def test_a_move_that_makes_no_progress_times_out_and_is_stopped(fake_time):
    clock, robot = fake_time
    arm = fake_arm(clock)
    arm.connect()
    robot.plant.held = True  # the arm does not get anywhere
    t0 = clock.now
    with pytest.raises(DeviceError, match=r"the move to .* did not end within \d+\.\d s \(no progress\)"):
        arm.move_linear(DOWN, 0.25, 1.0)
    expect = 0.2 / 0.25 + 2 * 0.25 / 1.0  # the move's own time: its deadline is 1.5 x that + 1.5 s
    assert 1.5 * expect + 1.5 <= clock.now - t0 <= 1.5 * expect + 1.5 + 0.02
    assert robot.stop_calls and robot.stop_calls[-1] >= t0 + 1.5 * expect + 1.5
    arm.close()


def test_a_move_counts_as_moving_from_the_moment_it_is_sent(fake_time):
    clock, robot = fake_time
    robot.pickup_s = 0.1
    arm = fake_arm(clock)
    arm.connect()
    arm.move_linear(DOWN, 0.25, 1.0, wait=False)
    assert arm.is_moving()  # the script has not picked it up yet, but it will move
    while arm.is_moving():
        clock.sleep(0.005)
    assert arm.tcp_pose()[2] == pytest.approx(0.1)
    arm.move_linear(UP, 0.25, 1.0)  # a waited move returns at its end, not before it starts
    assert arm.tcp_pose()[2] == pytest.approx(0.3)
    arm.close()


# ----- ur_rtde's own behaviour, as its control script and client have it ------------------------

@settings(max_examples=300, deadline=None)
@given(st.integers(-2 ** 31, 2 ** 31 - 1))
def test_the_fake_async_status_decodes_the_register_as_ur_rtde_does(v):
    real, fake = rtde_control.AsyncOperationStatus(v), FakeAsyncOperationStatus(v)
    assert (fake.value(), fake.isAsyncOperationRunning(), fake.operationId(), fake.progress(), fake.changeCount()) == \
        (real.value(), real.isAsyncOperationRunning(), real.operationId(), real.progress(), real.changeCount())
    assert fake.equals(FakeAsyncOperationStatus(v)) and not fake.equals(FakeAsyncOperationStatus(v ^ 1))


def test_ur_rtde_runtime_errors_become_device_errors(robot):
    arm = connect()
    robot.drop_connection(failed_reconnects=100)
    for call in (arm.stop, arm.tcp_pose, arm.safety_state, lambda: arm.move_linear(UP, 0.1, 1.0)):
        with pytest.raises(DeviceError) as info:
            call()
        assert isinstance(info.value, DeviceError) and "UR5 at ur5-test" in str(info.value)
    arm.close()


def test_a_receive_drop_reconnects_only_receive_and_the_kicker_keeps_kicking(robot):
    # A slow reconnect: four watchdog periods at 2 Hz. At 5 Hz (0.8 s, 200 ms periods) a suite
    # run on the loaded 2-core machine tripped the watchdog with the kicker not blocked at all:
    # its thread waited past the 150 ms margin for a core (a suite run of 2026-12-24).
    robot.call_delay_s["reconnect"] = 2.0
    arm = connect(watchdog_hz=2.0)
    starts = robot.script_starts
    arm.move_linear(DOWN, 0.08, 1.0, wait=False)  # 2.5 s: the move outlasts the reconnect
    time.sleep(0.1)
    robot.drop_link("RTDEReceiveInterface")
    while arm.is_moving():
        time.sleep(0.01)
    assert robot.script_starts == starts  # the control script was not re-uploaded mid-move
    assert not robot.watchdog_tripped  # the kicker did not wait behind the receive reconnect
    assert arm.tcp_pose()[2] == pytest.approx(0.1)
    arm.close()


def test_the_watchdog_kicker_is_an_ordinary_thread_even_where_device_time_is_allowed(robot):
    """ur_rtde's sendCommand waits for the script's ready state in a loop without a sleep, on
    a state its own receive thread updates: a real-time kicker's spin kept that thread off its
    core on a loaded machine, the kick came late and the watchdog stopped the control script
    (a suite run with the kicker under SCHED_RR: 9 emulated episodes aborted so)."""
    import os
    import threading

    from drivers.priority import realtime_allowed

    if not realtime_allowed():
        pytest.skip("this process may not run real-time threads, so no thread of it can be one")
    arm = connect(watchdog_hz=5.0)
    try:
        kicker = next(t for t in threading.enumerate() if t.name == f"{arm.name} watchdog")
        assert os.sched_getscheduler(kicker.native_id) == os.sched_getscheduler(0) == os.SCHED_OTHER
    finally:
        arm.close()


def test_a_half_turn_reported_with_either_sign_is_no_turn_at_all():
    from drivers.ur5 import tool_turn

    assert tool_turn(UP, [0.5, 0.0, 0.3, -math.pi, 0.0, 0.0]) == pytest.approx(0.0, abs=1e-9)
    assert tool_turn(UP, [0.5, 0.0, 0.3, 0.0, math.pi, 0.0]) == pytest.approx(math.pi, abs=1e-9)


_ROTVEC = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(
    lambda v: [c * math.pi * 1.8 for c in v])  # rotation vectors up to beyond a half turn (norm up to 1.8 pi * sqrt 3)


@settings(max_examples=300, deadline=None)
@given(_ROTVEC, _ROTVEC, st.floats(0.0, 1e-4))
def test_the_turn_between_two_orientations_is_scipys_everywhere(a, b, near):
    """By hand (the ur_rtde child imports no scipy), so held to scipy's rotation algebra: on
    random pairs, on nearly equal ones and at a half turn apart."""
    from scipy.spatial.transform import Rotation

    from drivers.ur5 import tool_turn

    def scipy_turn(u, v):
        return (Rotation.from_rotvec(u).inv() * Rotation.from_rotvec(v)).magnitude()

    close = [a[0] + near, a[1], a[2]]
    half = (Rotation.from_rotvec(a) * Rotation.from_rotvec([0.0, 0.0, math.pi - near])).as_rotvec()
    for u, v in ((a, b), (a, close), (a, half), (b, b)):
        assert tool_turn([0, 0, 0, *u], [0, 0, 0, *v]) == pytest.approx(scipy_turn(u, v), abs=1e-9)


def test_a_receive_interface_that_trails_the_done_is_waited_for_and_a_move_that_ended_short_is_not(fake_time):
    """ur_rtde's receive interface is an RTDE connection of its own: beside a busy core its
    latest pose trailed the control interface's "done" and a finished move read "ended 181 mm
    from its target" (two emulated episodes aborted in a stress run). The pose gets
    ARRIVAL_WAIT_S to catch up, also when it trails by less than the arrival tolerance: a
    lab check's 2 mm move read 0.6 mm up beside a busy core and the check failed; a move that
    really ended short (the script restarted under it) is still an error."""
    from drivers.ur5 import ARRIVAL_SETTLED_M, ARRIVAL_WAIT_S

    clock, robot = fake_time
    arm = fake_arm(clock)
    arm.connect()
    robot.receive_lag_s = 0.2  # < ARRIVAL_WAIT_S
    arm.move_linear(DOWN, 0.25, 1.0)
    assert arm.tcp_pose()[2] == pytest.approx(DOWN[2], abs=ARRIVAL_SETTLED_M)  # caught up, not a read from the way
    small = [*DOWN[:2], DOWN[2] + 0.002, *DOWN[3:]]
    robot.receive_lag_s = 0.01  # the last of the way: within the tolerance, but not there
    arm.move_linear(small, 0.02, 0.5)
    assert arm.tcp_pose()[2] == pytest.approx(small[2], abs=ARRIVAL_SETTLED_M)
    robot.receive_lag_s = 0.2
    robot.receive_lag_s = ARRIVAL_WAIT_S + 1.0  # as good as a pose that never arrives
    with pytest.raises(DeviceError, match=r"the move ended \d+ mm from its target"):
        arm.move_linear(UP, 0.25, 1.0)
    arm.close()


def test_a_protective_stop_between_the_safety_look_and_the_script_check_is_reported_as_one(fake_time):
    """is_moving looks at the safety state, then asks whether the script runs: a protective stop
    landing between the two ended the script and read as "the control script stopped" (seen in
    test_ur5_wire beside a busy core) instead of the ProtectiveStop it is."""
    clock, robot = fake_time
    arm = fake_arm(clock)
    arm.connect()
    arm.move_linear(DOWN, 0.05, 1.0, wait=False)
    clock.sleep(0.1)
    robot.call_delay_s["isProgramRunning"] = 0.02  # the stop lands while this answer is on its way
    clock.call_later(0.01, robot.trigger_protective_stop)
    with pytest.raises(ProtectiveStop, match="protective stop"):
        while arm.is_moving():
            clock.sleep(0.008)
    arm.close()
