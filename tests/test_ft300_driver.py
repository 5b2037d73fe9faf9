"""FT300 stream frames, the parser's resynchronisation, and the reader on a pty emulator."""

import socket
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.emulated.sensors import FT300Emulator, FT300SocketEmulator, ascii_frame
from drivers.ft300 import (FT300, AsciiFrameParser, FT300Socket, FrameParser, crc16, decode_frame, encode_frame,
                          start_command, start_reply)
import threading

from drivers.interfaces import DeviceError, StreamStalled

forces = st.tuples(*[st.floats(-300, 300)] * 3)
torques = st.tuples(*[st.floats(-30, 30)] * 3)


def test_crc_and_start_command_match_the_manual():
    assert crc16(b"123456789") == 0x4B37  # the Modbus CRC check value
    cmd = start_command(9)
    assert cmd[:9] == bytes([0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x02, 0x02, 0x00])
    assert cmd[9:] == crc16(cmd[:9]).to_bytes(2, "little")


@given(forces, torques)
def test_frames_round_trip_to_the_resolution(f, t):
    gf, gt = decode_frame(encode_frame(f, t))
    assert all(abs(a - b) <= 0.005 + 1e-9 for a, b in zip(gf, f))  # 0.01 N and 0.001 N m steps
    assert all(abs(a - b) <= 0.0005 + 1e-9 for a, b in zip(gt, t))


@settings(max_examples=200, derandomize=True)  # a CRC16 misses 1 in 65536 corruptions: no flaky runs
@given(st.lists(st.tuples(forces, torques), min_size=1, max_size=8), st.binary(max_size=40), st.data())
def test_garbage_and_corruption_never_yield_a_wrong_wrench(frames, garbage, data):
    good = [decode_frame(encode_frame(f, t)) for f, t in frames]
    stream = bytearray(garbage)
    for f, t in frames:
        stream += encode_frame(f, t)
    flips = data.draw(st.lists(st.integers(0, len(stream) - 1), max_size=3))
    for i in flips:
        stream[i] ^= 0xFF
    p = FrameParser()
    out = []
    for k in range(0, len(stream), 5):  # arbitrary chunking
        out += p.feed(bytes(stream[k:k + 5]))
    assert all(w in good for w in out)  # a CRC16 catches these corruptions
    if not flips:
        assert out[-len(good):] == good  # and every intact frame comes through


def until(done, what: str, timeout_s: float = 10.0) -> None:
    """Wait for what the emulator or the reader does on the wall clock (never a fixed sleep)."""
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, f"not within {timeout_s} s: {what}"
        time.sleep(0.01)


def test_stream_start_read_zero_and_stop():
    emu = FT300Emulator(lambda: ((1.0, -2.0, 10.0), (0.1, 0.0, -0.05)))
    try:
        with FT300(emu.port) as ft:
            ft.start()
            w = ft.read(1.0)
            assert w is not None and w.force == pytest.approx((1.0, -2.0, 10.0)) and w.torque[0] == pytest.approx(0.1)
            emu.garbage = b"\x20\x4e\x00garbage"
            until(lambda: ft.read(0.1) is not None and ft.frames_bad >= 1, "the garbage reached the parser")
            ft.zero(samples=5)
            w = ft.read(1.0)
            assert max(abs(v) for v in (*w.force, *w.torque)) < 1e-9
            assert ft.frames_ok > 5 and ft.frames_bad >= 1
            ft.stop()
            until(lambda: not emu.streaming.is_set(), "the sensor saw the stop burst")
    finally:
        emu.close()


def test_the_reader_keeps_up_with_100_hz_without_losing_frames():
    emu = FT300Emulator(lambda: ((0.0, 0.0, 5.0), (0.0, 0.0, 0.0)))
    try:
        with FT300(emu.port) as ft:
            ft.start()
            got = [ft.read(0.5) for _ in range(50)]
            assert all(w is not None for w in got)
            emu.streaming.clear()  # the sensor goes quiet: everything sent must have arrived
            until(lambda: ft.frames_ok >= emu.frames_sent, "every frame sent was parsed")
            assert ft.frames_ok == emu.frames_sent and ft.frames_bad == 0 and ft.overruns == 0
    finally:
        emu.close()


@given(forces, torques, st.binary(max_size=30), st.data())
def test_urcap_ascii_frames_parse_and_garbage_is_never_a_wrench(f, t, garbage, data):
    good = ascii_frame(f, t)
    want = tuple(tuple(float(x) for x in part) for part in (f, t))
    stream = garbage.replace(b"(", b"").replace(b")", b"") + good + b"( 1 , 2 , x , 4 , 5 , 6 )" + good
    p = AsciiFrameParser()
    cut = data.draw(st.integers(0, len(stream)))
    out = p.feed(stream[:cut]) + p.feed(stream[cut:])
    assert len(out) == 2 and p.frames_bad >= 1
    for force, torque in out:
        assert force == pytest.approx(want[0], abs=5e-4 + 1e-9) and torque == pytest.approx(want[1], abs=5e-4 + 1e-9)


def test_the_urcap_socket_variant_streams_wrenches():
    emu = FT300SocketEmulator(lambda: ((1.5, 0.0, -3.25), (0.0, 0.01, 0.0)))
    try:
        with FT300Socket(emu.host, emu.port) as ft:
            ft.start()
            w = ft.read(1.0)
            assert w.force == pytest.approx((1.5, 0.0, -3.25)) and w.torque[1] == pytest.approx(0.01)
            ft.zero(samples=5)
            assert abs(ft.read(1.0).force[2]) < 1e-9 and ft.frames_ok >= 6
    finally:
        emu.close()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    with pytest.raises(DeviceError, match="FT300 \\(URCap\\) at 127.0.0.1"):
        FT300Socket("127.0.0.1", free).connect()


def test_a_start_command_glued_to_the_stop_burst_is_not_seen():
    import serial

    emu = FT300Emulator()
    try:
        with serial.Serial(emu.port, 19200, timeout=0.05) as port:
            port.write(b"\xff" * 960 + start_command(9))  # no silence between: one garbled frame
            until(lambda: emu.ignored_requests == 1, "the garbled frame was framed and ignored")
            assert not emu.streaming.is_set()
            port.write(start_command(9))  # alone between silences: the sensor answers and streams
            until(emu.streaming.is_set, "the sensor streams")
            assert port.read(8) == start_reply(9)
    finally:
        emu.close()


def test_start_leaves_the_silence_checks_the_answer_and_starts_one_reader():
    emu = FT300Emulator(lambda: ((0.0, 0.0, 2.0), (0.0, 0.0, 0.0)))
    try:
        with FT300(emu.port) as ft:
            ft.start()
            assert ft.read(1.0) is not None and emu.ignored_requests == 0
            ft.start()  # again: nothing happens
            assert sum(t.name == ft.name for t in threading.enumerate()) == 1
            assert all(ft.read(1.0) is not None for _ in range(10))
            assert ft.frames_bad == 0  # the start answer was read as an answer, not as garbage
            assert ft.low_latency.startswith("not set (")  # a pty has no ASYNC_LOW_LATENCY; said, not hidden
    finally:
        emu.close()


def test_a_sensor_that_does_not_answer_the_start_is_a_clear_error():
    from drivers.emulated.pty import PtyDevice

    dead = PtyDevice()
    try:
        with FT300(dead.port, reply_timeout_s=0.2) as ft:
            with pytest.raises(DeviceError, match="no answer to the start command .* baud rate 19200"):
                ft.start()
    finally:
        dead.close()


def test_frames_that_arrive_together_get_their_own_times():
    ft = FT300("/dev/null")
    chunk = b"".join(encode_frame((float(k), 0.0, 0.0), (0.0, 0.0, 0.0)) for k in range(3))
    ft._on_bytes(chunk, 10.0)  # three frames batched by the adapter into one read
    got = [ft._buf.pop(0) for _ in range(3)]
    assert [w.force[0] for w in got] == [0.0, 1.0, 2.0]
    assert [w.t for w in got] == pytest.approx([9.98, 9.99, 10.0])


def test_a_stream_that_stops_raises_stream_stalled():
    emu = FT300Emulator()
    try:
        with FT300(emu.port, stall_s=0.1) as ft:
            ft.start()
            assert ft.read(1.0) is not None
            emu.silent = True
            with pytest.raises(StreamStalled, match="FT300 on .*: no valid sample"):
                while True:
                    ft.read(0.05)
    finally:
        emu.close()


def test_an_answer_that_waited_while_this_host_was_descheduled_is_taken():
    """The sensor answers the start at once, but this process does not run again until after
    the reply timeout (a busy machine): the answer is in the buffer, and it counts."""
    from drivers.clock import FakeClock
    from drivers.emulated.fake_line import FakeSerialLine

    clock = FakeClock()
    line = FakeSerialLine(clock, "/dev/fake-ft300")

    def open_port(port, baudrate, timeout=None):
        host = line.open(port, baudrate, timeout)
        write, read, frozen = host.write, host.read, []

        def write_then_answer(data):
            n = write(data)
            if start_command(9) in line.read_available():
                line.write(start_reply(9))  # the sensor answers at once
            return n

        def read_after_a_freeze(n=1):
            if line.opens and not frozen and start_reply(9) in bytes(line._to_host):
                frozen.append(clock.now)
                clock.now += 1.0  # this process was not scheduled for a second, inside its read
                return b""
            return read(n)

        host.write, host.read = write_then_answer, read_after_a_freeze
        return host

    ft = FT300(line.port, clock=clock, open_port=open_port)
    ft.connect()
    ft.start()
    assert ft._reader.running
    ft.close()
