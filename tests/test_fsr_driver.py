"""The Arduino FSR line protocol and reader: against the emulated Arduino on a serial line on fake
time (boot, stalls, a frozen reader, restarts: deadlines in microseconds that no busy machine
moves), and once over a pseudo-terminal at its real rate."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.clock import FakeClock
from drivers.emulated.fake_line import FakeSerialLine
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


class Line:
    """The reader on a serial line on fake time: connect() sees a steady stream (the board's
    boot), which is then drained, so the test's bytes come next; ``write`` puts bytes on the line
    and ``later(dt, data)`` at a time to come."""

    def __init__(self, **kw):
        self.clock = FakeClock()
        self.line = FakeSerialLine(self.clock, "/dev/fake-fsr")
        self.fsr = ArduinoFSR(self.line.port, clock=self.clock, open_port=self.line.open, **{"stall_s": 10.0, **kw})

    def __enter__(self):
        for k in range(20):  # a steady stream for connect() to see
            self.clock.call_later(0.05 + 0.02 * k, lambda k=k: self.line.write(format_line(2 ** 32 - 20 + k, 20 * k, (0, 0))))
        self.fsr.connect()
        self.clock.advance(0.2)
        while self.fsr.read(0.05) is not None:
            pass
        self.fsr.lines_ok = self.fsr._buf.overruns = self.fsr._buf.dropped = 0
        return self

    def __exit__(self, *exc):
        self.fsr.close()

    def write(self, data: bytes) -> None:
        self.line.write(data)

    def later(self, dt: float, data: bytes) -> None:
        self.clock.call_later(dt, lambda: self.line.write(data))


def test_reader_keeps_order_counts_garbage_and_gaps():
    with Line() as t:
        fsr = t.fsr
        stream = b"".join(format_line(k, 2 * k, (100 + k, 200)) for k in range(5))
        stream += b"\x00\xffnoise\r\n$FSR,5,10,1,2*00\r\n"  # garbage, then a bad checksum
        stream += b"".join(format_line(k, 2 * k, (100 + k, 200)) for k in range(7, 10))  # 5 and 6 lost
        stream += b"junk" + format_line(10, 20, (110, 200))  # garbage glued before a good line
        t.write(stream)
        got = [fsr.read(1.0) for _ in range(9)]
        assert [s.seq for s in got] == [0, 1, 2, 3, 4, 7, 8, 9, 10]
        assert got[3].counts == (103, 200) and got[3].t_device_s == pytest.approx(0.006)
        assert fsr.read(0.05) is None
        assert fsr.lines_ok == 9 and fsr.lines_bad == 2 and fsr.seq_gaps == 2
        assert all(a.t_host_s <= b.t_host_s for a, b in zip(got, got[1:]))


def test_a_line_split_across_writes_is_one_sample():
    with Line() as t:
        line = format_line(42, 84, (512, 7))
        t.write(line[:9])
        t.later(0.05, line[9:])
        s = t.fsr.read(1.0)
        assert s is not None and s.seq == 42 and s.counts == (512, 7)
        assert s.t_host_s >= t.clock.now - 0.003  # stamped when its end came, not its start


def test_overruns_are_counted_not_silent():
    with Line(buffer=10) as t:
        t.write(b"".join(format_line(k, k, (1, 2)) for k in range(25)))
        t.clock.advance(0.01)
        assert t.fsr.lines_ok == 25
        assert t.fsr.read(0.1).seq == 15  # the oldest kept
        assert t.fsr.overruns == 15  # lost to the reader that read on past them


def test_samples_dropped_before_a_discard_are_discards_not_overruns():
    """Nobody reads between probes (a capture, a plan: 16 s on a loaded machine filled 4096
    samples and 355 were counted as overruns); the probe drops what is pending anyway, so what
    fell out for want of room is counted with the discarded, and the reader lost nothing."""
    with Line(buffer=10) as t:
        before = t.fsr.discarded
        t.write(b"".join(format_line(k, k, (1, 2)) for k in range(25)))
        t.clock.advance(0.01)
        assert t.fsr.lines_ok == 25 and t.fsr.discard_pending() == 25
        assert t.fsr.overruns == 0 and t.fsr.discarded == before + 25
        t.write(format_line(25, 25, (1, 2)))
        t.clock.advance(0.01)
        assert t.fsr.read(0.1).seq == 25 and t.fsr.overruns == 0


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


def test_the_reader_thread_alone_gets_device_time_where_the_process_may():
    """The reader keeps the stream's deadline on a busy host (the planner beside it): its thread
    asks for real-time scheduling; the caller's thread, which plans, stays ordinary."""
    import os
    import threading

    from drivers.priority import realtime_allowed

    may = realtime_allowed()
    before = os.sched_getscheduler(0)
    emu = ArduinoEmulator(rate_hz=250.0, reset_s=0.0)
    try:
        with ArduinoFSR(emu.port) as fsr:
            assert fsr.read(0.5) is not None
            reader = next(t for t in threading.enumerate() if t.name == fsr.name)
            assert os.sched_getscheduler(reader.native_id) == (os.SCHED_RR if may else before)
            assert os.sched_getscheduler(0) == before
    finally:
        emu.close()


class Board:
    """The emulated Arduino on a serial line on fake time, and the driver on it."""

    def __init__(self, reset_s: float = 1.5, **kw):
        self.clock = FakeClock()
        self.line = FakeSerialLine(self.clock, "/dev/fake-fsr")
        self.emu = ArduinoEmulator(clock=self.clock, line=self.line, reset_s=reset_s)
        self.fsr = ArduinoFSR(self.line.port, clock=self.clock, open_port=self.line.open, **kw)


def test_connect_waits_out_the_reset_that_opening_the_port_causes():
    """An Uno resets when its port opens: silent for its boot, then seq and clock from 0. A line
    the sketch wrote just before the reset can still arrive after the flush; it proves nothing."""
    b = Board(reset_s=1.5)
    b.clock.call_later(0.005, lambda: b.line.write(format_line(9000, 36000, (40, 40))))  # from before the reset
    t0 = b.clock.now
    b.fsr.connect()
    assert b.clock.now - t0 >= 1.5 + b.fsr.settle_s and b.emu.resets == 1
    first = b.fsr.read(0.05)  # the stream is there as soon as connect() returns
    assert first is not None and first.t_device_s < 0.5 and first.seq < 200  # the sketch's fresh start
    b.fsr.close()


def test_a_busy_host_that_reads_the_boot_in_bursts_still_connects():
    """The reader kept from running for 150 ms in every 200 ms (a planner beside it on a loaded
    PC): the lines come late and together, but by the board's clock the stream is steady."""
    b = Board(reset_s=1.5)
    t0 = b.clock.now

    def busy():
        if b.fsr.name in b.clock.loops:
            b.clock.loops[b.fsr.name].freeze(0.15)

    b.clock.every(0.2, busy, until=t0 + 3.0)
    b.fsr.connect()
    assert b.clock.now - t0 < 2.5 and b.fsr.connected
    b.fsr.close()


def test_a_board_that_never_talks_is_a_clear_error():
    clock = FakeClock()
    line = FakeSerialLine(clock, "/dev/fake-fsr")
    fsr = ArduinoFSR(line.port, boot_timeout_s=0.3, clock=clock, open_port=line.open)
    t0 = clock.now
    with pytest.raises(DeviceError, match=r"Arduino FSR on .*: no steady stream of valid lines within 0.3 s .* sketch flashed"):
        fsr.connect()
    assert 0.3 <= clock.now - t0 < 0.35 and not fsr.connected


def test_a_wrong_baud_rate_says_so():
    clock = FakeClock()
    line = FakeSerialLine(clock, "/dev/fake-fsr")
    clock.every(0.01, lambda: line.write(b"\x8f\x13garbled\xfe\r\n"), until=clock.now + 0.2)
    with pytest.raises(DeviceError, match="lines failed to parse .*baud rate 115200"):
        ArduinoFSR(line.port, boot_timeout_s=0.5, clock=clock, open_port=line.open).connect()


def test_a_restart_mid_stream_is_counted_as_a_reset_not_a_gap():
    b = Board(reset_s=0.1)
    with b.fsr as fsr:
        for _ in range(20):
            fsr.read(0.5)
        b.emu.seq, b.emu._t0 = 0, b.clock.now  # a brown-out: the sketch starts over
        for _ in range(60):  # what was buffered before, then the restarted stream
            assert fsr.read(0.5) is not None
        assert fsr.resets == 1 and fsr.seq_gaps == 0


def test_a_stream_that_goes_silent_raises_stream_stalled_at_its_limit():
    b = Board(reset_s=0.1)
    with b.fsr as fsr:
        fsr.stall_s = 0.1
        assert fsr.read(0.5) is not None
        b.emu.silent = True
        last = b.clock.now  # the last line came by now
        with pytest.raises(StreamStalled, match=r"Arduino FSR on .*: no valid sample for .* \(stall limit 0.1 s\)"):
            while True:
                fsr.read(0.05)
        assert 0.1 < b.clock.now - last <= 0.2 + 2 * b.clock.loop_period_s  # after the limit, within a second one


def test_silence_while_this_process_was_frozen_is_no_stall():
    """A garbage collection or a loaded machine keeps the reader from running for longer than the
    stall limit while the board goes on sending: the lines come late, together, and that is no
    stall (nobody watched the silence). Counting it as one aborted episodes on a busy machine."""
    b = Board(reset_s=0.1)
    with b.fsr as fsr:
        fsr.stall_s = 0.1
        for _ in range(10):
            assert fsr.read(0.5) is not None
        b.clock.loops[fsr.name].freeze(0.5)
        got = [fsr.read(1.0) for _ in range(200)]  # 0.5 s of the board's lines, and more
        assert all(s is not None for s in got) and fsr.seq_gaps == 0
        assert [s.seq for s in got] == list(range(got[0].seq, got[0].seq + 200))


def test_lines_read_late_keep_the_time_the_board_took_them():
    """A reader kept from running for 0.3 s (a busy host) reads the board's lines late, in one
    burst: each keeps the host time the board sampled it at (its millis() and the least delayed
    line's offset), which is where the executor places a contact; stamped as read, a press was
    placed 17 mm on along a virtual-lab sweep."""
    b = Board(reset_s=0.1)
    written: dict[int, float] = {}
    b.emu.on_write = lambda seq, counts, t: written.setdefault(seq, t)
    with b.fsr as fsr:
        for _ in range(50):
            assert fsr.read(0.5) is not None
        b.clock.loops[fsr.name].freeze(0.3)
        got = [fsr.read(1.0) for _ in range(100)]
        late = max(s.t_host_s - written[s.seq] for s in got)
        assert late > 0.25  # read late by the freeze
        assert all(abs(s.t_sampled_s - written[s.seq]) <= b.clock.loop_period_s + 1e-9 for s in got)


@given(st.floats(-0.005, 0.005), st.lists(st.floats(0.0, 0.3), min_size=20, max_size=200))
def test_the_board_clock_follows_drift_and_never_dates_a_line_after_its_read(drift, delays):
    """Lines 4 ms apart by a board clock running ``drift`` fast or slow, each read some delay
    late: the sampled time is never after the read, and within the window's drift of the truth
    whenever a line in the window came without delay."""
    from drivers.fsr import BoardClock

    clock = BoardClock(window_s=2.0)
    delays = [0.0] + delays  # the first came at once
    for k, delay in enumerate(delays):
        t_true = 100.0 + 0.004 * k
        t_device = 0.004 * k * (1 + drift)
        t = clock.host_time(t_device, t_true + delay)
        assert t <= t_true + delay + 1e-12
        fresh = [j for j in range(k + 1) if delays[j] == 0.0 and 0.004 * (k - j) * (1 + drift) <= 2.0]
        if fresh:
            assert abs(t - t_true) <= abs(drift) * 2.0 * 1.01 + 1e-9


def test_the_emulated_board_stamps_a_late_tick_with_the_time_it_took_the_counts():
    """A tick run late (its thread not scheduled on a busy machine) reads the counts late: the
    sketch's millis() is when it read them, not the tick's slot, or a late line's counts would
    carry a time before they were taken."""
    clock = FakeClock()
    line = FakeSerialLine(clock, "/dev/fake-fsr")
    emu = ArduinoEmulator(clock=clock, line=line, reset_s=0.0)
    t0 = emu._t0
    clock.now = t0 + 1.25  # the slot was at t0 + 1.0; the thread ran 0.25 s late
    emu.tick(t0 + 1.0)
    assert parse_line(bytes(line._to_host)).millis == 1250
