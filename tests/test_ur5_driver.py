"""Unit tests of the UR5 driver that need no robot, against the Python fake of ur_rtde's classes
(``drivers.emulated.rtde``): the fakes' methods and signatures are ur_rtde's, the async status
decodes as ur_rtde's does, and what the controller emulator cannot stage cheaply (a reconnect
that fails N times, a reconnect slower than the watchdog period) is handled. Every vendor
behaviour is shown through the installed ur_rtde on the wire in ``tests/test_ur5_wire.py``."""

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

from drivers.emulated.rtde import (FACTORIES, FakeAsyncOperationStatus, FakeController, FakeDashboardClient,
                                   FakeRTDEControlInterface, FakeRTDEReceiveInterface)
from drivers.interfaces import ConnectionLost, DeviceError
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


def test_connect_retries_until_the_controller_answers(robot):
    robot.reachable = False
    with pytest.raises(ConnectionLost, match=r"UR5 at ur5-test: connecting .* failed after 3 tries"):
        UR5("ur5-test", factories=FACTORIES, connect_retries=3, retry_delay_s=0.01).connect()
    threading.Timer(0.1, lambda: setattr(robot, "reachable", True)).start()
    arm = connect(connect_retries=20)
    assert arm.connected
    arm.close()


# ----- ur_rtde's own behaviour, as its control script and client have it ------------------------

@settings(max_examples=300, deadline=None)
@given(st.integers(-2 ** 31, 2 ** 31 - 1))
def test_the_fake_async_status_decodes_the_register_as_ur_rtde_does(v):
    real, fake = rtde_control.AsyncOperationStatus(v), FakeAsyncOperationStatus(v)
    assert (fake.value(), fake.isAsyncOperationRunning(), fake.operationId(), fake.progress(), fake.changeCount()) == \
        (real.value(), real.isAsyncOperationRunning(), real.operationId(), real.progress(), real.changeCount())
    assert fake.equals(FakeAsyncOperationStatus(v)) and not fake.equals(FakeAsyncOperationStatus(v ^ 1))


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


def test_ur_rtde_runtime_errors_become_device_errors(robot):
    arm = connect()
    robot.drop_connection(failed_reconnects=100)
    for call in (arm.stop, arm.tcp_pose, arm.safety_state, lambda: arm.move_linear(UP, 0.1, 1.0)):
        with pytest.raises(DeviceError) as info:
            call()
        assert isinstance(info.value, DeviceError) and "UR5 at ur5-test" in str(info.value)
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
