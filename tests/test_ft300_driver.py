"""FT300 stream frames, the parser's resynchronisation, and the reader on a pty emulator."""

import os
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.ft300 import FT300, FrameParser, crc16, decode_frame, encode_frame, start_command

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


class FT300Emulator:
    """Answers the start command with 100 Hz frames; goes quiet on the 0xFF stop burst."""

    def __init__(self, wrench=((1.0, -2.0, 10.0), (0.1, 0.0, -0.05))):
        self.master, self.slave = os.openpty()
        self.port = os.ttyname(self.slave)
        self.wrench = wrench
        self.streaming = threading.Event()
        self.garbage = b""
        self._quit = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        got = b""
        os.set_blocking(self.master, False)
        while not self._quit.is_set():
            try:
                got += os.read(self.master, 4096)
            except BlockingIOError:
                pass
            if start_command(9) in got:
                self.streaming.set()
                got = b""
            if b"\xff" * 16 in got:
                self.streaming.clear()
                got = b""
            if self.streaming.is_set():
                os.write(self.master, self.garbage + encode_frame(*self.wrench))
                self.garbage = b""
            time.sleep(0.01)

    def close(self):
        self._quit.set()
        self._t.join(1)
        os.close(self.master)
        os.close(self.slave)


def test_stream_start_read_zero_and_stop():
    emu = FT300Emulator()
    try:
        with FT300(emu.port) as ft:
            ft.start()
            w = ft.read(1.0)
            assert w is not None and w.force == pytest.approx((1.0, -2.0, 10.0)) and w.torque[0] == pytest.approx(0.1)
            emu.garbage = b"\x20\x4e\x00garbage"
            time.sleep(0.1)
            ft.zero(samples=5)
            w = ft.read(1.0)
            assert max(abs(v) for v in (*w.force, *w.torque)) < 1e-9
            assert ft.frames_ok > 5 and ft.frames_bad >= 1
            ft.stop()
            time.sleep(0.1)
            assert not emu.streaming.is_set()
    finally:
        emu.close()
