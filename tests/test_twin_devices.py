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


def _sweep_into_box(kinematic: bool):
    """Sweep a closed finger sideways into a box; every step, the true distance between the
    gripper and anything else (checked while stepping kinematically)."""
    import mujoco

    from drivers.contact import ContactDetector
    from sim_twin.scene import SceneConfig
    from sim_twin.sensors import TwinFSR

    sim = TwinSim(SceneConfig(kinematic_free_space=kinematic), [(BOX, (0.55, 0.0, 0.0))])
    arm, grip = TwinArm(sim), TwinGripper(sim)
    for dev in (arm, grip):
        dev.connect()
    grip.activate()
    fsr = TwinFSR(sim)
    others = [g for g in sim._obstacle_geoms]
    closest = []

    def watch():
        if sim.in_free_space:
            closest.append(min(mujoco.mj_geomDistance(sim.model, sim.data, int(a), int(b), 0.05, None)
                               for a in sim._probe_geoms for b in others))
    sim.every(0.002, watch)
    grip.move(0.0, 0.15, 20.0)
    # Finger b leads along +y at 15 mm above the table, towards the box's -y face (y = -0.025).
    arm.move_linear(top_down(0.55, -0.15, 0.015, math.pi / 2), 0.25, 1.0)
    det = ContactDetector()
    det.tare(fsr=fsr.read())
    arm.move_linear(top_down(0.55, 0.05, 0.015, math.pi / 2), 0.05, 0.5, wait=False)
    event = None
    while arm.is_moving() and event is None:
        s = fsr.read(0.05)
        if s is not None and (event := det.update_fsr(s)):
            at = arm.tcp_pose()
            arm.stop(2.0)
    while arm.is_moving():
        sim.advance(0.008)
    return sim, event, at, closest


def test_kinematic_free_space_steps_touch_nothing_and_leave_contacts_unchanged():
    sim_k, event_k, at_k, closest = _sweep_into_box(True)
    sim_p, event_p, at_p, none = _sweep_into_box(False)
    assert event_k is not None and event_p is not None and event_k.source == event_p.source
    # Most of the motion was kinematic, and never closer than the margin to anything.
    assert sim_k.kinematic_steps > 2 * sim_k.physics_steps and not none
    assert min(closest) > 0.001
    # The contact (simulated in both) stops the sweep at the same place.
    assert abs(at_k[1] - at_p[1]) < 0.001


def test_kinematic_moves_end_where_simulated_ones_do_with_the_static_wrench():
    from sim_twin.scene import SceneConfig

    ends = []
    for kinematic in (True, False):
        sim = TwinSim(SceneConfig(kinematic_free_space=kinematic))
        arm = TwinArm(sim)
        arm.connect()
        arm.move_linear(top_down(0.40, 0.10, 0.15, 0.3), 0.25, 1.0)
        sim.advance(0.5)
        ends.append((np.array(arm.tcp_pose()), np.array(arm.joint_positions()), sim.sensordata().copy()))
        assert (sim.kinematic_steps > 0) == kinematic and (sim.coasts > 0) == kinematic
    (p0, q0, s0), (p1, q1, s1) = ends
    assert np.abs(p0[:3] - p1[:3]).max() < 2e-4 and np.abs(q0 - q1).max() < 1e-3
    assert np.abs(s0 - s1).max() < 0.01  # N and N m: the gripper's weight at rest


def test_a_coasted_move_takes_its_time_and_lets_the_clock_run():
    """A move through free space coasts: it ends at the time the stepped one does, and
    time-driven callbacks still run at their period on the way."""
    from sim_twin.scene import SceneConfig

    ends, calls = [], []
    for kinematic in (True, False):
        sim = TwinSim(SceneConfig(kinematic_free_space=kinematic))
        arm = TwinArm(sim)
        arm.connect()
        sim.advance(0.1)
        ticks = []
        sim.every(0.05, lambda ticks=ticks: ticks.append(sim.t))
        t0 = sim.t
        arm.move_linear(top_down(0.45, -0.15, 0.2, 1.0), 0.25, 0.5)
        ends.append(sim.t - t0)
        calls.append(ticks)
        assert (sim.coasts == 1) == kinematic
    assert abs(ends[0] - ends[1]) <= 0.02 and ends[1] > 0.5
    assert np.allclose(np.diff(calls[0]), 0.05) and abs(len(calls[0]) - len(calls[1])) <= 1


def test_a_move_into_an_object_is_never_coasted():
    """The path check must see the box below: the move presses on it and stops on its top,
    it does not jump through it."""
    sim = TwinSim(objects=[(BOX, (0.55, 0.0, 0.0))])
    arm, grip = TwinArm(sim), TwinGripper(sim)
    for dev in (arm, grip):
        dev.connect()
    grip.activate()
    grip.move(0.0, 0.15, 20.0)  # closed: the fingertips land on the box's top (z = 0.04)
    arm.move_linear(top_down(0.55, 0.0, 0.15, 0.0), 0.25, 1.0)
    coasts, forces = sim.coasts, []
    sim.every(0.008, lambda: forces.append(sim.gripper_contact_force()))
    arm.move_linear(top_down(0.55, 0.0, 0.0, 0.0), 0.25, 1.0)
    assert sim.coasts == coasts and max(forces) > 10.0
    assert arm.tcp_pose()[2] > 0.025


def test_the_gripper_contact_count_is_the_contacts_that_involve_the_gripper():
    """MuJoCo's contact sensor, which lets a step skip reading the contacts, counts exactly the
    contacts with a gripper geom on either side: checked at every step of a grasp and lift,
    with the force it gates against the contacts read in full."""
    sim, arm, grip = rig([(BOX, (0.55, 0.0, 0.0))])
    seen = []

    def watch():
        d = sim.data
        mine = sim.is_gripper_geom[d.contact.geom] if d.ncon else np.zeros((0, 2), bool)
        assert bool(d.sensordata[sim._gripper_contacts]) == bool(mine.any())
        touching = mine[:, 0] != mine[:, 1]
        full = float(np.abs(d.efc_force[d.contact.efc_address[touching]]).max()) if touching.any() else 0.0
        assert sim.gripper_contact_force() == full
        seen.append(full)
    sim.every(0.002, watch)
    grip.move(0.09, 0.15, 20.0)
    arm.move_linear(top_down(0.55, 0.0, 0.012, math.pi / 2), 0.25, 1.0)
    grip.move(0.0, 0.05, 60.0)
    arm.move_linear(top_down(0.55, 0.0, 0.062, math.pi / 2), 0.03, 1.0)
    assert max(seen) > 10.0 and seen.count(0.0) > 100  # held, and free before it


def test_a_gripper_resting_close_to_an_object_is_not_checked_for_clearance_every_period(monkeypatch):
    """Beside the box, too close to step kinematically: the clearance is computed less and less
    often (up to every 64 ms, not every 8 ms), and the twin goes back to kinematic steps soon
    after the gripper draws away."""
    sim, arm, grip = rig([(BOX, (0.55, 0.0, 0.0))])
    grip.move(0.0, 0.15, 20.0)
    # The leading finger's outer face 1.5 mm from the box's -y face (y = -0.025), at rest.
    arm.move_linear(top_down(0.55, -0.06, 0.015, math.pi / 2), 0.25, 1.0)
    m, d = sim.model, sim.data
    face = max(d.geom_xpos[m.geom(f"finger_{k}").id][1] for k in "ab") + m.geom("finger_a").size[1]
    y_tcp = arm.tcp_pose()[1] + (-0.0265 - face)
    arm.move_linear(top_down(0.55, y_tcp, 0.015, math.pi / 2), 0.05, 0.5)
    sim.advance(0.3)
    calls = []
    real = sim._clearance
    monkeypatch.setattr(sim, "_clearance", lambda *a: calls.append(sim.t) or real(*a))
    sim.advance(1.0)
    assert not sim.in_free_space and 5 <= len(calls) <= 25  # 125 controller periods
    arm.move_linear(top_down(0.55, -0.15, 0.015, math.pi / 2), 0.25, 1.0, wait=False)
    t_free = None
    while arm.is_moving() or sim.t < 2.5:
        sim.advance(0.008)
        if t_free is None and sim.in_free_space:
            t_free = sim.t
    assert t_free is not None
