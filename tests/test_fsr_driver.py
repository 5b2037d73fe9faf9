"""The Arduino FSR line protocol and reader, against an emulated Arduino on a pseudo-terminal."""

import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import threading

from drivers.emulated.pty import PtyDevice
from drivers.emulated.sensors import ArduinoEmulator
from drivers.fsr import ArduinoFSR, format_line, parse_line
from drivers.interfaces import DeviceError, StreamStalled

lines = st.builds(format_line, st.integers(0, 2 ** 32 - 1), st.integers(0, 2 ** 31),
                  st.lists(st.integers(0, 1023), min_size=2, max_size=2))


@given(st.integers(0, 2 ** 32 - 1), st.integers(0, 2 ** 31), st.lists(st.integers(0, 1023), min_size=1, max_size=4))
def test_lines_round_trip(seq, ms, counts):
    got = parse_line(format_line(seq, ms, counts))
    assert (got.seq, got.millis, list(got.counts)) == (seq, ms, counts)


@settings(max_examples=300)  # a single changed byte always changes the XOR: deterministic verdict
@given(lines, st.data())
def test_a_changed_byte_is_rejected_or_harmless(line, data):
    """No corrupted line is ever accepted with a different value."""
    i = data.draw(st.integers(0, len(line) - 1))
    b = data.draw(st.integers(0, 255).filter(lambda v: v != line[i]))
    bad = line[:i] + bytes([b]) + line[i + 1:]
    good = parse_line(line)
    try:
        got = parse_line(bad)
    except ValueError:
        return
    assert got == good  # e.g. a hex digit's case, or a stripped line end


@given(lines, st.data())
def test_truncated_lines_are_rejected(line, data):
    cut = data.draw(st.integers(1, len(line) - 3))  # keeps at most the '*X' part
    with pytest.raises(ValueError):
        parse_line(line[:cut])


@pytest.fixture
def emu():
    e = PtyDevice()  # scripted bytes on the device side of a pty
    yield e
    e.close()


class Scripted(ArduinoFSR):
    """The reader on a scripted pty: the 'board' streams a few lines after the port opens (its
    boot), which connect() waits for and which are then drained, so the test's bytes come next."""

    def __init__(self, emu, **kw):
        super().__init__(emu.port, stall_s=10.0, **kw)
        self.emu = emu

    def connect(self):
        def boot():  # a steady stream for connect() to see
            for k in range(20):
                self.emu.write(format_line(2 ** 32 - 20 + k, 0, (0, 0)))
                time.sleep(0.02)

        threading.Timer(0.05, boot).start()
        super().connect()
        time.sleep(0.2)
        while self.read(0.05) is not None:
            pass
        self.lines_ok = self._buf.overruns = 0


def test_reader_keeps_order_counts_garbage_and_gaps(emu):
    with Scripted(emu) as fsr:
        time.sleep(0.05)
        stream = b"".join(format_line(k, 2 * k, (100 + k, 200)) for k in range(5))
        stream += b"\x00\xffnoise\r\n$FSR,5,10,1,2*00\r\n"  # garbage, then a bad checksum
        stream += b"".join(format_line(k, 2 * k, (100 + k, 200)) for k in range(7, 10))  # 5 and 6 lost
        stream += b"junk" + format_line(10, 20, (110, 200))  # garbage glued before a good line
        emu.write(stream)
        got = [fsr.read(1.0) for _ in range(9)]
        assert [s.seq for s in got] == [0, 1, 2, 3, 4, 7, 8, 9, 10]
        assert got[3].counts == (103, 200) and got[3].t_device_s == pytest.approx(0.006)
        assert fsr.read(0.05) is None
        assert fsr.lines_ok == 9 and fsr.lines_bad == 2 and fsr.seq_gaps == 2
        assert all(a.t_host_s <= b.t_host_s for a, b in zip(got, got[1:]))


def test_a_line_split_across_writes_is_one_sample(emu):
    with Scripted(emu) as fsr:
        time.sleep(0.05)
        line = format_line(42, 84, (512, 7))
        emu.write(line[:9])
        time.sleep(0.05)
        emu.write(line[9:])
        s = fsr.read(1.0)
        assert s is not None and s.seq == 42 and s.counts == (512, 7)


def test_overruns_are_counted_not_silent(emu):
    with Scripted(emu, buffer=10) as fsr:
        time.sleep(0.05)
        emu.write(b"".join(format_line(k, k, (1, 2)) for k in range(25)))
        deadline = time.time() + 2
        while fsr.lines_ok < 25 and time.time() < deadline:
            time.sleep(0.01)
        assert fsr.overruns == 15
        assert fsr.read(0.1).seq == 15  # the oldest kept


def test_missing_port_names_the_device():
    with pytest.raises(DeviceError, match="Arduino FSR on /dev/does-not-exist"):
        ArduinoFSR("/dev/does-not-exist").connect()


def test_the_emulated_firmware_streams_at_its_rate_without_gaps():
    counts = iter(range(10 ** 6))
    emu = ArduinoEmulator(lambda: (next(counts) % 1024, 40), rate_hz=250.0, reset_s=0.2)
    try:
        with ArduinoFSR(emu.port) as fsr:
            got = [fsr.read(0.5) for _ in range(100)]
            assert all(s is not None for s in got) and emu.resets == 1
            assert [s.seq for s in got] == list(range(got[0].seq, got[0].seq + 100))
            span = got[-1].t_device_s - got[0].t_device_s
            assert span == pytest.approx(99 / 250.0, abs=0.02)
            assert fsr.lines_bad == 0 and fsr.seq_gaps == 0 and fsr.overruns == 0
    finally:
        emu.close()


def test_connect_waits_out_the_reset_that_opening_the_port_causes():
    emu = ArduinoEmulator(reset_s=1.0)  # an Uno: DTR resets it when the port opens
    try:
        time.sleep(0.1)
        t0 = time.monotonic()
        with ArduinoFSR(emu.port) as fsr:
            assert time.monotonic() - t0 >= 0.9 and emu.resets == 1
            first = fsr.read(0.05)  # the stream is there as soon as connect() returns
            assert first is not None and first.t_device_s < 0.5  # the sketch's fresh start, not a line from before
    finally:
        emu.close()


def test_a_board_that_never_talks_is_a_clear_error(emu):
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match=r"Arduino FSR on .*: no steady stream of valid lines within 0.3 s .* sketch flashed"):
        ArduinoFSR(emu.port, boot_timeout_s=0.3).connect()
    assert time.monotonic() - t0 < 1.0


def test_a_wrong_baud_rate_says_so(emu):
    def noise():
        for _ in range(20):
            emu.write(b"\x8f\x13garbled\xfe\r\n")
            time.sleep(0.01)

    threading.Timer(0.05, noise).start()
    with pytest.raises(DeviceError, match="lines failed to parse .*baud rate 115200"):
        ArduinoFSR(emu.port, boot_timeout_s=0.5).connect()


def test_a_restart_mid_stream_is_counted_as_a_reset_not_a_gap():
    emu = ArduinoEmulator(reset_s=0.1)
    try:
        with ArduinoFSR(emu.port) as fsr:
            for _ in range(20):
                fsr.read(0.5)
            emu.seq, emu._t0 = 0, time.monotonic()  # a brown-out: the sketch starts over
            for _ in range(60):  # what was buffered before, then the restarted stream
                fsr.read(0.5)
            assert fsr.resets == 1 and fsr.seq_gaps == 0
    finally:
        emu.close()


def test_a_stream_that_goes_silent_raises_stream_stalled():
    emu = ArduinoEmulator(reset_s=0.1)
    try:
        with ArduinoFSR(emu.port, stall_s=0.1) as fsr:
            assert fsr.read(0.5) is not None
            emu.silent = True
            t0 = time.monotonic()
            with pytest.raises(StreamStalled, match=r"Arduino FSR on .*: no valid sample for .* \(stall limit 0.1 s\)"):
                while True:
                    fsr.read(0.05)
            assert time.monotonic() - t0 < 0.5
    finally:
        emu.close()
