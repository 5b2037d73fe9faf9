"""The 2F-140 driver against pymodbus's RTU server on a pty holding the gripper's register map,
and against the URCap socket emulator: activation, moves, object detection, faults, CRC retries."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.emulated.robotiq import KinematicGripper, ModbusGripperServer, URCapGripperServer
from drivers.interfaces import DeviceError, NotConnectedError
from drivers.robotiq import (Command, GripperCalibration, GripperFault, RobotiqGripper, RobotiqSocketGripper, Status,
                             decode_command, decode_status, encode_command, encode_status)

UNIT = GripperCalibration(3, 228)
byte = st.integers(0, 255)


@given(st.builds(Command, st.booleans(), st.booleans(), byte, byte, byte, st.booleans()))
def test_command_registers_round_trip(c):
    regs = encode_command(c)
    assert all(0 <= r <= 0xFFFF for r in regs) and decode_command(regs) == c


@given(st.builds(Status, st.booleans(), st.booleans(), st.integers(0, 3), st.integers(0, 3), byte, byte, byte, byte))
def test_status_registers_round_trip(s):
    assert decode_status(encode_status(s)) == s


def test_status_bits_sit_where_the_manual_puts_them():
    s = decode_status([0b11111001 << 8, 0x0E << 8 | 200, 180 << 8 | 7])
    assert (s.activated, s.going, s.activation, s.object) == (True, True, 3, 3)
    assert (s.fault, s.position_request, s.position, s.current) == (0x0E, 200, 180, 7)
    with pytest.raises(ValueError, match="three 16-bit registers"):
        decode_status([0, 0])


@given(st.floats(0.0, 0.140))
def test_calibration_maps_width_to_counts_within_one_count(w):
    c = UNIT.counts(w)
    assert UNIT.open_counts <= c <= UNIT.closed_counts
    assert abs(UNIT.width(c) - w) <= 0.140 / (228 - 3) / 2 + 1e-12


def test_calibration_rejects_a_reversed_range():
    with pytest.raises(ValueError, match="open_counts < closed_counts"):
        GripperCalibration(200, 100)


@pytest.fixture
def modbus():
    srv = ModbusGripperServer(KinematicGripper(UNIT, speed_scale=4.0))
    yield srv
    srv.close()


def test_activate_move_and_detect_an_object_over_modbus(modbus):
    with RobotiqGripper(modbus.port, calibration=UNIT) as g:
        with pytest.raises(DeviceError, match="not activated"):
            g.move(0.05)
        g.activate()
        closed = g.move(0.0, speed=0.25, force=40)
        assert closed.width_m == pytest.approx(0.0, abs=1e-3) and not closed.object_detected
        assert g.move(0.14, speed=0.25).width_m == pytest.approx(0.14, abs=1e-3)
        modbus.plant.object_width_m = 0.05
        held = g.move(0.0, speed=0.25)
        assert held.object_detected and held.width_m == pytest.approx(0.05, abs=1e-3)
        assert g.state() == held and held.fault is None


def test_a_fault_is_raised_by_name(modbus):
    with RobotiqGripper(modbus.port, calibration=UNIT) as g:
        g.activate()
        modbus.plant.fault = 0x0E
        with pytest.raises(GripperFault, match="0x0E, overcurrent") as e:
            g.move(0.1)
        assert e.value.code == 0x0E and g.state().fault.startswith("overcurrent")


def test_out_of_range_requests_are_refused_before_sending(modbus):
    with RobotiqGripper(modbus.port, calibration=UNIT) as g:
        g.activate()
        with pytest.raises(DeviceError, match="width 0.2 m outside"):
            g.move(0.2)
        with pytest.raises(DeviceError, match="force 300"):
            g.move(0.1, force=300)


class Corrupt:
    """Flips a byte in the first ``n`` replies of the gripper (a CRC error on the line)."""

    def __init__(self, n):
        self.n = n

    def __call__(self, data):
        if self.n > 0 and data:
            self.n -= 1
            return bytes([data[0], data[1] ^ 0x40]) + data[2:] if len(data) > 1 else data
        return data


def test_crc_errors_are_retried():
    tamper = Corrupt(2)
    with ModbusGripperServer(KinematicGripper(UNIT, speed_scale=4.0), tamper=tamper) as srv:
        with RobotiqGripper(srv.port, calibration=UNIT, retries=3) as g:
            g.activate()
            assert g.move(0.07, speed=0.25).width_m == pytest.approx(0.07, abs=1e-3)
            assert g.failed_requests >= 1 and tamper.n == 0


def test_a_line_that_stays_corrupt_is_an_error_naming_the_port():
    with ModbusGripperServer(tamper=Corrupt(10 ** 6)) as srv:
        with RobotiqGripper(srv.port, retries=1) as g:
            with pytest.raises(DeviceError, match=f"gripper on {srv.port}: .* failed after 2 tries"):
                g.activate()


def test_commands_need_a_connection():
    g = RobotiqGripper("/dev/does-not-exist")
    with pytest.raises(NotConnectedError, match="not connected"):
        g.state()
    with pytest.raises(DeviceError, match="/dev/does-not-exist"):
        g.connect()


def test_the_urcap_socket_variant_speaks_set_and_get():
    srv = URCapGripperServer(KinematicGripper(UNIT, speed_scale=4.0))
    try:
        assert srv.reply("SET POS 300x") == "?" and srv.reply("GET NOPE") == "?"
        with RobotiqSocketGripper(srv.host, srv.port, calibration=UNIT) as g:
            g.activate()
            srv.plant.object_width_m = 0.03
            s = g.move(0.0, speed=0.25)
            assert s.object_detected and s.width_m == pytest.approx(0.03, abs=1e-3)
    finally:
        srv.close()
    with pytest.raises(DeviceError, match="cannot connect"):
        RobotiqSocketGripper("127.0.0.1", srv.port).connect()


class Flip:
    """Corrupts chosen bytes of the next reply (positions and masks drawn by hypothesis)."""

    def __init__(self):
        self.flips = []

    def __call__(self, data):
        if self.flips:
            data = bytearray(data)
            for pos, mask in self.flips:
                data[pos % len(data)] ^= mask
            self.flips = []
            data = bytes(data)
        return data


@pytest.fixture(scope="module")
def noisy():
    flip = Flip()
    srv = ModbusGripperServer(KinematicGripper(UNIT, speed_scale=4.0), tamper=flip)
    g = RobotiqGripper(srv.port, calibration=UNIT, request_timeout_s=0.05, retries=2)
    g.connect()
    g.activate()
    g.move(0.07, speed=0.25)
    yield flip, g, srv.plant.status()
    g.close()
    srv.close()


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(0, 10), st.integers(1, 255)), min_size=1, max_size=3))
def test_a_corrupted_reply_never_yields_a_wrong_status(noisy, flips):
    flip, g, want = noisy
    flip.flips = list(flips)
    try:
        got = g.status()
    except DeviceError:
        return  # refused is fine; wrong is not
    assert got == want  # a corrupted reply was discarded (CRC) and the retry read the truth
