"""Peer drivers written against real 2F grippers drive the emulators as they drive the hardware:
pyrobotiqgripper (Modbus RTU: partial FC16 writes, FC23 read-write, FC04 status) and pyrobotiqur
(the URCap socket: ``SET ATR 0`` in its reset, ``PRE`` before ``OBJ``). If either cannot, the
emulators serve something the real gripper does not, or lack something it has."""

import pytest

from drivers.emulated.robotiq import KinematicGripper, ModbusGripperServer, URCapGripperServer
from drivers.robotiq import GripperCalibration

UNIT = GripperCalibration(3, 228)


def test_pyrobotiqgripper_activates_moves_and_detects_an_object():
    peer = pytest.importorskip("pyrobotiqgripper")
    with ModbusGripperServer(KinematicGripper(UNIT, speed_scale=4.0)) as srv:
        g = peer.RobotiqGripper(com_port=srv.port)
        g.connect()
        try:
            g.activate()
            assert g.isActivated()
            g.move(120)
            assert abs(g.position() - 120) <= 1
            srv.plant.object_width_m = 0.05
            g.move(255)
            assert g.objectDetection() == 2 and srv.plant.status().object == 2  # stopped on it, closing
        finally:
            g.disconnect()


def test_pyrobotiqur_resets_activates_and_moves_over_the_urcap_socket():
    peer = pytest.importorskip("pyrobotiqur.robotiq")
    srv = URCapGripperServer(KinematicGripper(UNIT, speed_scale=4.0))
    try:
        g = peer.RobotiqGripper(srv.host, srv.port)
        g.connect()
        g.reset()
        g.activate()
        pos, obj = g.move(120)
        assert pos == 120 and int(obj) == 3 and g.get_position() == 120
        g.disconnect()
    finally:
        srv.close()
