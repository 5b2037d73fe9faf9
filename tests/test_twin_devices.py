"""The twin's arm and gripper behave like the devices they stand in for."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.interfaces import DeviceError, NotConnectedError, ProtectiveStop, SafetyState
from sim_twin.arm import TwinArm
from sim_twin.gripper import TwinGripper
from sim_twin.objects import KnownGrasp, Part, TwinObject
from sim_twin.sim import TwinSim


BOX = TwinObject("box", (Part("body", "box", (0.04, 0.025, 0.02), (0, 0, 0.02)),), 0.2, "grasp the box",
                KnownGrasp(0.0, 0.0, 0.012, math.pi / 2, 0.09))


def top_down(x, y, z, yaw):
    """TCP pose for a top-down grasp whose closing axis has world yaw ``yaw``."""
    r = Rotation.from_euler("z", yaw + math.pi / 2) * Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))
    return [x, y, z, *r.as_rotvec()]


def rig(objects=()):
    sim = TwinSim(objects=objects)
    arm, grip = TwinArm(sim), TwinGripper(sim)
    arm.connect()
    grip.connect()
    grip.activate()
    return sim, arm, grip


def test_linear_move_is_straight_and_accurate():
    sim, arm, _ = rig()
    start = np.array(arm.tcp_pose())
    target = top_down(0.45, -0.05, 0.12, 0.3)
    arm.move_linear(target, 0.2, 1.0, wait=False)
    worst = 0.0
    a, b = start[:3], np.array(target[:3])
    while arm.is_moving():
        sim.advance(0.04)
        p = np.array(arm.tcp_pose()[:3])
        u = np.clip((p - a) @ (b - a) / np.dot(b - a, b - a), 0, 1)
        worst = max(worst, float(np.linalg.norm(p - (a + u * (b - a)))))
    sim.advance(0.2)
    end = arm.tcp_pose()
    assert np.linalg.norm(np.array(end[:3]) - b) < 1e-3
    assert (Rotation.from_rotvec(end[3:]) * Rotation.from_rotvec(target[3:]).inv()).magnitude() < math.radians(1)
    assert worst < 0.003


def test_stop_interrupts_an_asynchronous_move():
    sim, arm, _ = rig()
    start = np.array(arm.tcp_pose())
    target = start.copy()
    target[1] += 0.3
    arm.move_linear(target, 0.1, 0.5, wait=False)
    sim.advance(0.8)
    assert arm.is_moving()
    arm.stop(decel=2.0)
    while arm.is_moving():
        sim.advance(0.008)
    sim.advance(0.3)
    travelled = arm.tcp_pose()[1] - start[1]
    # 0.2 s accelerating to 0.1 m/s, 0.6 s cruising, 2.5 mm of braking: about 72 mm, far from 300.
    assert 0.06 < travelled < 0.085


def test_driving_into_the_table_is_a_protective_stop():
    sim, arm, _ = rig()
    cur = arm.tcp_pose()
    with pytest.raises(ProtectiveStop, match="protective stop"):
        arm.move_linear([cur[0], cur[1], -0.05, *cur[3:]], 0.1, 0.5)
    assert arm.safety_state() is SafetyState.PROTECTIVE_STOP
    with pytest.raises(ProtectiveStop):
        arm.move_linear(cur, 0.1, 0.5)
    arm.clear_protective_stop()
    arm.move_linear(cur, 0.1, 0.5)
    assert abs(arm.tcp_pose()[2] - cur[2]) < 1e-3


def test_commands_need_a_connection_and_sane_limits():
    sim = TwinSim()
    arm = TwinArm(sim)
    with pytest.raises(NotConnectedError, match="twin arm"):
        arm.tcp_pose()
    arm.connect()
    with pytest.raises(DeviceError, match="speed"):
        arm.move_linear(arm.tcp_pose(), 5.0, 1.0)
    grip = TwinGripper(sim)
    grip.connect()
    with pytest.raises(DeviceError, match="not activated"):
        grip.move(0.05)
    grip.activate()
    with pytest.raises(DeviceError, match="width"):
        grip.move(0.2)


def test_gripper_reaches_widths_and_detects_a_held_box():
    sim, arm, grip = rig([(BOX, (0.5, 0.1, 0.0))])
    st = grip.move(0.06, 0.1, 50)
    assert abs(st.width_m - 0.06) < 0.002 and not st.object_detected
    grip.move(0.09, 0.1, 50)
    arm.move_linear(top_down(0.5, 0.1, 0.15, math.pi / 2), 0.25, 1.0)
    arm.move_linear(top_down(0.5, 0.1, 0.012, math.pi / 2), 0.1, 0.5)
    st = grip.move(0.0, 0.05, 60)
    assert st.object_detected and abs(st.width_m - 0.05) < 0.004  # the box is 50 mm across y
    z0 = sim.data.body("box").xpos[2]
    arm.move_linear(top_down(0.5, 0.1, 0.062, math.pi / 2), 0.1, 0.5)
    sim.advance(0.5)
    assert sim.data.body("box").xpos[2] - z0 > 0.048  # lifted 5 cm and still held
    assert grip.state().object_detected


def test_wrench_senses_a_descent_onto_the_top():
    from drivers.contact import ContactDetector
    from sim_twin.sensors import TwinWrench

    sim, arm, grip = rig([(BOX, (0.55, 0.1, 0.0))])
    ft = TwinWrench(sim)
    det = ContactDetector()
    grip.move(0.0, 0.1, 50)  # closed fingers land on the box top
    arm.move_linear(top_down(0.55, 0.1, 0.10, 0.0), 0.25, 1.0)
    det.tare(wrench=ft.read())
    arm.move_linear(top_down(0.55, 0.1, 0.0, 0.0), 0.03, 0.5, wait=False)
    event = None
    while arm.is_moving() and event is None:
        w = ft.read(0.05)
        if w is not None and (event := det.update_wrench(w)):
            arm.stop(3.0)
    assert event is not None and event.kind == "vertical"
    while arm.is_moving():
        sim.advance(0.008)
    assert abs(arm.tcp_pose()[2] - 0.04) < 0.004  # stopped on the 40 mm top
    assert arm.safety_state() is SafetyState.NORMAL


def test_sensors_at_rest_stay_below_the_thresholds():
    from drivers.contact import ContactDetector
    from sim_twin.sensors import TwinFSR, TwinWrench

    sim, _, _ = rig()
    fsr, ft = TwinFSR(sim), TwinWrench(sim)
    det = ContactDetector()
    det.tare(fsr.read(), ft.read())
    t0 = sim.t
    for _ in range(500):
        assert det.update_fsr(fsr.read()) is None
    assert abs(sim.t - t0 - 1.0) < 0.01  # 500 samples at 500 Hz: one second of sim time
    for _ in range(100):
        assert det.update_wrench(ft.read()) is None
