"""The 2F-140 driver against pymodbus's RTU server on a pty holding the gripper's register map,
and against the URCap socket emulator: activation, moves, object detection, faults, CRC retries."""

import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.clock import FakeClock
from drivers.emulated.fake_modbus import FakeModbusClient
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


nibble = st.integers(0, 15)


@given(st.builds(Status, st.booleans(), st.booleans(), st.integers(0, 3), st.integers(0, 3), nibble, byte, byte, byte,
                 nibble))
def test_status_registers_round_trip(s):
    assert decode_status(encode_status(s)) == s


def test_status_bits_sit_where_the_manual_puts_them():
    s = decode_status([0b11111001 << 8, 0xAE << 8 | 200, 180 << 8 | 7])
    assert (s.activated, s.going, s.activation, s.object) == (True, True, 3, 3)
    assert (s.fault, s.controller_fault, s.position_request, s.position, s.current) == (0x0E, 0x0A, 200, 180, 7)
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
        with pytest.raises(GripperFault, match="major fault 0x0E, overcurrent") as e:
            g.move(0.1)
        assert e.value.code == 0x0E and e.value.kind == "major" and g.state().fault.startswith("overcurrent")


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


# ----- the gripper as the manual and peer drivers written against real units have it -------------

def poll(read, done, timeout_s: float = 10.0):
    """``read()`` until ``done`` of it (the plant moves in wall time), or fail at the timeout."""
    deadline = time.monotonic() + timeout_s
    while not done(s := read()):
        assert time.monotonic() < deadline, s
        time.sleep(0.01)
    return s


def test_the_register_map_serves_partial_writes_fc03_and_fc23(modbus):
    from pymodbus.client import ModbusSerialClient
    from pymodbus.framer import FramerType

    c = ModbusSerialClient(modbus.port, framer=FramerType.RTU, baudrate=115200, timeout=0.5)
    assert c.connect()
    try:
        assert not c.write_registers(0x03E8, [0x0100], device_id=9).isError()  # rACT alone, one register
        s = poll(lambda: decode_status(c.read_holding_registers(0x07D0, count=3, device_id=9).registers),  # FC03
                 lambda s: s.activation == 3)
        assert s.activated and s.activation == 3
        assert not c.write_registers(0x03E9, [100, 0xFF40], device_id=9).isError()  # position, speed/force
        r = c.readwrite_registers(read_address=0x07D0, read_count=3, write_address=0x03E8, values=[0x0900],
                                  device_id=9)  # FC23: rACT|rGTO and a status in one transaction
        assert not r.isError()
        s = poll(lambda: decode_status(c.read_input_registers(0x07D0, count=3, device_id=9).registers),
                 lambda s: s.object == 3)
        assert s.going and s.position_request == 100 and s.position == 100 and s.object == 3
        assert c.write_registers(0x07D0, [0], device_id=9).isError()  # the status is read-only
    finally:
        c.close()


def test_the_controller_fault_nibble_is_not_a_gripper_fault(modbus):
    modbus.plant.controller_fault = 0x3  # kFLT, the high nibble of byte 2
    with RobotiqGripper(modbus.port, calibration=UNIT) as g:
        g.activate()
        s = g.move(0.07, speed=0.25)
        assert s.fault is None and g.status().controller_fault == 0x3


def test_an_active_gripper_is_not_reset_and_keeps_its_object(modbus):
    with RobotiqGripper(modbus.port, calibration=UNIT) as g:
        g.activate()
        modbus.plant.object_width_m = 0.05
        assert g.move(0.0, speed=0.25).object_detected
    with RobotiqGripper(modbus.port, calibration=UNIT) as g:  # a second session (lab check, then the trial)
        g.activate()
        assert modbus.plant.activations == 1 and g.state().object_detected  # no stroke, nothing dropped
        g.activate(reset=True)  # asked for: it strokes
        assert modbus.plant.activations == 2 and not g.state().object_detected


def test_activation_clears_a_major_fault_that_lingers_in_the_status(modbus):
    with RobotiqGripper(modbus.port, calibration=UNIT) as g:
        g.activate()
        modbus.plant.fault = 0x0D
        with pytest.raises(GripperFault, match="major fault 0x0D.*reactivate"):
            g.move(0.1)
        g.activate()  # the rising edge clears it, though the status reports it for a moment after
        assert g.status().fault == 0 and g.move(0.1, speed=0.25).fault is None


def test_a_minor_over_temperature_fault_is_raised_and_the_gripper_goes_on(modbus):
    with RobotiqGripper(modbus.port, calibration=UNIT) as g:
        g.activate()
        modbus.plant.fault = 0x08
        with pytest.raises(GripperFault, match="minor fault 0x08, over temperature") as e:
            g.move(0.05)
        assert e.value.kind == "minor"
        modbus.plant.fault = 0
        assert g.move(0.1, speed=0.25).fault is None


# ----- deadlines on fake time: the plant and the link answer on the test's clock --------------

def fake_gripper(**plant_kw):
    clock = FakeClock()
    plant = KinematicGripper(UNIT, clock=clock.monotonic, **plant_kw)
    link = FakeModbusClient(plant, clock)
    return clock, plant, link, RobotiqGripper("/dev/fake-gripper", calibration=UNIT, clock=clock, client=link)


def test_silence_longer_than_the_grippers_comm_timeout_is_kept_alive():
    """The gripper reports fault 0x09 after 1 s without a request: while a trial plans, the
    keep-alive reads the status every 0.25 s, so the next move finds no fault."""
    clock, plant, link, g = fake_gripper()
    with g:
        g.activate()
        t0 = clock.now
        clock.advance(1.3)  # the trial plans; nothing is asked of the gripper
        gaps = [b - a for (a, _), (b, _) in zip(link.requests, link.requests[1:]) if a >= t0]
        assert g.move(0.1, speed=0.25).fault is None and g.comm_timeouts == 0
        assert max(gaps) <= g.keepalive_s + 1e-9
        clock.advance(3.0)
        assert g.status().fault == 0 and g.comm_timeouts == 0


def test_a_write_s_late_reply_taken_for_a_status_read_is_retried():
    """On a busy machine a write and its retry both answered late: the retry got the first
    try's reply, and the status read after it the retry's (a write's reply, no registers; seen,
    where decoding it ended the keep-alive thread). That read is a failed try and retried."""
    clock, plant, link, g = fake_gripper()
    with g:
        g.activate()
        link.late[16] = 2
        assert g.move(0.1, speed=0.25).fault is None
        assert g.failed_requests == 2 and link.discarded == 1  # the write's timeout, the read's wrong reply
        clock.advance(2.0)  # the keep-alive reads on
        assert g._keepalive.is_alive() and g.comm_timeouts == 0


def test_a_late_status_reply_answers_only_the_retry():
    clock, plant, link, g = fake_gripper()
    with g:
        g.activate()
        link.late[4] = 1
        assert g.move(0.1, speed=0.25).fault is None and g.failed_requests == 1
        assert link.discarded == 1  # the retry's own reply, dropped before the next send


def test_a_move_that_never_arrives_fails_at_its_timeout():
    clock, plant, link, g = fake_gripper(speed_scale=0.0)  # fingers that do not move
    with g:
        g.activate()
        t0 = clock.now
        with pytest.raises(DeviceError, match=r"move to position \d+ did not finish within 5.0 s"):
            g.move(0.05)
        assert 5.0 <= clock.now - t0 <= 5.0 + 2 * g.poll_s


def test_an_activation_that_never_completes_fails_at_its_timeout():
    clock, plant, link, g = fake_gripper(activation_s=60.0)
    with g:
        t0 = clock.now
        with pytest.raises(DeviceError, match=r"the activation \(gSTA=3\) did not come within 10.0 s \(gACT=0, gSTA=1\)"):
            g.activate()
        assert 10.0 <= clock.now - t0 <= 10.0 + 2 * g.poll_s


def test_the_urcap_serves_its_real_variables_and_the_driver_needs_no_others():
    srv = URCapGripperServer(KinematicGripper(UNIT, speed_scale=4.0))
    try:
        assert srv.reply("SET ATR 0") == "ack" and srv.reply("GET COU") == "?"  # no COU on the URCap
        assert srv.reply("GET ARD") == "ARD 0"
        with RobotiqSocketGripper(srv.host, srv.port, calibration=UNIT) as g:
            g.activate()
            assert g.move(0.07, speed=0.25).width_m == pytest.approx(0.07, abs=1e-3)
    finally:
        srv.close()


def test_a_late_reply_to_another_request_is_a_failed_try_not_a_status():
    """RTU frames carry no transaction id: a write's reply arriving after its request timed out
    is read as the answer to the next status read (seen on a busy machine, where it killed the
    keep-alive thread). Such a reply counts as a failed try and the read is retried."""
    from pymodbus.pdu.register_message import ReadInputRegistersResponse, WriteMultipleRegistersResponse

    class LateReplies:
        def __init__(self, replies):
            self.replies = list(replies)
            self.socket = self

        def reset_input_buffer(self):
            pass

        def read_input_registers(self, address, count, device_id):
            return self.replies.pop(0)

    good = ReadInputRegistersResponse(registers=[0x3100, 0x0000, 0x0000])
    g = RobotiqGripper("/dev/null", retries=2)
    g._client = LateReplies([WriteMultipleRegistersResponse(address=0x03E8, count=3), good])
    assert g._read_status().activated and g.failed_requests == 1
    g._client = LateReplies([WriteMultipleRegistersResponse(address=0x03E8, count=3)] * 3)
    with pytest.raises(DeviceError, match="status registers failed after 3 tries .*reply to another request"):
        g._read_status()


def test_a_gripper_that_does_not_answer_is_one_error_and_no_stray_log_lines():
    """pymodbus logs every timed-out try on stderr (Python's last-resort handler, outside
    pytest's log capture); a trial's stderr must stay one line, so the driver's error is the
    only word of it. Run in a process of its own, as the CLI runs."""
    import subprocess
    import sys

    script = """
from drivers.emulated.pty import NullModem
from drivers.interfaces import DeviceError
from drivers.robotiq import RobotiqGripper
with NullModem() as modem:  # nobody answers at the other end
    g = RobotiqGripper(modem.port_a, retries=1, request_timeout_s=0.05)
    g.connect()
    try:
        g._read_status()
    except DeviceError as e:
        print(e)
    finally:
        g.close()
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert "status registers failed after 2 tries" in r.stdout, r.stdout + r.stderr
    assert r.stderr == ""


def test_a_reply_that_came_while_this_host_overslept_is_taken(modbus, monkeypatch):
    """pymodbus waits for a reply in a loop that sleeps between looks at the port and checks
    the clock first: a host descheduled in one of those sleeps for longer than the request
    timeout found nothing although the gripper had answered, and the next send threw the answer
    away. The driver's client takes a reply that is there when the wait ends."""
    import pymodbus.client.serial as pymodbus_serial

    with RobotiqGripper(modbus.port, calibration=UNIT) as g:
        g.activate()
        real_sleep, overslept = time.sleep, []

        class Time:  # pymodbus's time module, with one sleep that lasts past the 0.3 s timeout
            @staticmethod
            def sleep(s):
                if not overslept:
                    overslept.append(s)
                    s = 0.5
                real_sleep(s)

            time = staticmethod(time.time)

        failed = g.failed_requests
        monkeypatch.setattr(pymodbus_serial, "time", Time)
        assert g.status().activated
        assert overslept and g.failed_requests == failed
