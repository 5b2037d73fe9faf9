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

from drivers.emulated.rtde import (FACTORIES, FakeAsyncOperationStatus, FakeController, FakeDashboardClient,
                                   FakeRTDEControlInterface, FakeRTDEReceiveInterface)
from drivers.interfaces import ConnectionLost, DeviceError, MotionOutsideLimits, ProtectiveStop, SafetyState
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
    ctl = FakeController("ur5-test")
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
    with pytest.raises(ConnectionLost, match="connection is lost"):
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
