"""The executor judges a hold once the grip has settled, not on one reading taken while a
slipping object still moves the fingers."""

import pytest

from drivers.interfaces import DeviceError, GripperState
from trials.episodes.executor import DeviceExecutor


class ScriptedGripper:
    def __init__(self, states):
        self.states, self.reads = list(states), 0

    def state(self):
        self.reads += 1
        return self.states.pop(0) if len(self.states) > 1 else self.states[0]


class Clock:
    """A wrench stream that only lets time pass."""

    def __init__(self):
        self.t = 0.0

    def read(self, timeout_s):
        self.t += 0.01
        return None


MOVING = GripperState(0.059, False)


@pytest.mark.parametrize("states, held", [
    ([GripperState(0.06, True)], True),
    ([MOVING, MOVING, GripperState(0.058, True)], True),  # slipped, then stopped on the object
    ([MOVING, GripperState(0.001, False)], False),  # dropped: the fingers closed on nothing
    ([MOVING], False),  # never settles within the wait
])
def test_hold_is_judged_when_the_grip_settles(states, held):
    grip, clock = ScriptedGripper(states), Clock()
    ex = DeviceExecutor(None, grip, None, clock)
    assert ex._holding() is held
    assert clock.t <= 0.6 + 1e-9  # never waits much past HOLD_SETTLE_S


class LateStream:
    """A stream whose first reads time out (its reader was not scheduled), then delivers."""

    name = "late stream"

    def __init__(self, misses: int, sample):
        self.misses, self.sample, self.reads = misses, sample, 0

    def read(self, timeout_s):
        self.reads += 1
        if self.misses:
            self.misses -= 1
            return None
        return self.sample


def test_a_read_that_times_out_on_a_busy_host_is_waited_out_and_a_dead_stream_is_not():
    """The tare before a probe: a few reads that come back empty because this host did not run
    the reader are no fault (one 0.5 s deadline aborted an emulated episode beside a busy core);
    a stream that gives nothing for 5 s is one, named."""
    sample = object()
    stream = LateStream(3, sample)
    assert DeviceExecutor._read(stream) is sample and stream.reads == 4
    with pytest.raises(DeviceError, match=r"executor: no sample from late stream within 5 s"):
        DeviceExecutor._read(LateStream(10, sample))


class _Timeline:
    t = 0.0

    def now(self):
        return self.t


class _SweepingArm:
    """A TCP moving along +x at ``v`` m/s from the moment a move is sent until it is stopped."""

    def __init__(self, clock, v=0.05):
        self.clock, self.v, self.x0, self.t0, self.moving, self.frozen = clock, v, 0.5, None, False, None

    def tcp_pose(self):
        if self.frozen is not None:
            return self.frozen
        x = self.x0 if self.t0 is None else self.x0 + self.v * (self.clock.t - self.t0)
        return [x, 0.0, 0.1, 3.14159, 0.0, 0.0]

    def move_linear(self, pose, speed, accel, wait=True):
        self.t0, self.moving = self.clock.t, True

    def is_moving(self):
        return self.moving

    def stop(self, decel):
        self.frozen, self.moving = self.tcp_pose(), False


class _LateFSR:
    """Pads at rest, then a press at ``t_touch`` that reaches the executor ``lag`` s later (a
    busy host: the line waited in the port or the reader's queue while the arm moved on); the
    driver read it late and knows from the board's clock when it was taken."""

    name = "fsr"

    def __init__(self, clock, t_touch, lag):
        self.clock, self.t_touch, self.lag = clock, t_touch, lag

    def discard_pending(self):
        pass

    def read(self, timeout_s):
        from drivers.interfaces import FSRSample

        return FSRSample(0, self.clock.t, self.clock.t, (40, 40))

    def read_until(self, stop, timeout_s):
        from drivers.interfaces import FSRSample

        self.clock.t = self.t_touch + self.lag
        stop(FSRSample(1, self.t_touch, self.t_touch + self.lag, (400, 40), t_sampled_s=self.t_touch))


@pytest.mark.parametrize("lag_s", [0.0, 0.2])
def test_a_contact_is_placed_where_the_tcp_was_at_its_sample_not_where_it_got_to(lag_s):
    """A pad contact read 0.2 s late (a busy host) was placed where the arm had got to by then,
    10 mm further along a 50 mm/s sweep (in the virtual lab, at 4x, 40 mm); it is placed where
    the TCP was when the pad fired."""
    clock = _Timeline()
    arm = _SweepingArm(clock)
    ex = DeviceExecutor(arm, None, _LateFSR(clock, t_touch=0.4, lag=lag_s), None, sample_clock=clock.now)
    event, at, _ = ex._monitored([0.7, 0.0, 0.1, 3.14159, 0.0, 0.0], 0.05, vertical=False)
    assert event is not None
    assert at[0] == pytest.approx(0.5 + 0.05 * 0.4, abs=1e-9)  # 20 mm along, whatever the lag
    assert arm.frozen[0] == pytest.approx(0.5 + 0.05 * (0.4 + lag_s))  # the arm itself stopped later


class _PausingArm(_SweepingArm):
    """A sweep that stands still for ``pause`` s after its first 0.2 s (the virtual lab's plant
    not scheduled on a busy machine), then goes on."""

    def __init__(self, clock, pause):
        super().__init__(clock)
        self.pause = pause

    def tcp_pose(self):
        if self.frozen is not None or self.t0 is None:
            return super().tcp_pose()
        e = self.clock.t - self.t0
        moved = min(e, 0.2) + max(0.0, e - 0.2 - self.pause)
        return [self.x0 + self.v * moved, 0.0, 0.1, 3.14159, 0.0, 0.0]


class _PressAfter(_LateFSR):
    """``_LateFSR`` read in 50 ms steps, as the executor's loop reads a stream."""

    def read_until(self, stop, timeout_s):
        from drivers.interfaces import FSRSample

        self.clock.t = round(self.clock.t + timeout_s, 9)
        if self.clock.t >= self.t_touch + self.lag:
            stop(FSRSample(1, self.t_touch, self.clock.t, (400, 40), t_sampled_s=self.t_touch))


def test_a_contact_after_the_arm_paused_is_placed_by_the_reads_around_it():
    """The arm stood still for 1.5 s mid-sweep, then the pad fired: interpolated over the whole
    move from its start, the contact was put 3.75 mm short; between the reads around it, where
    the TCP was."""
    clock = _Timeline()
    arm = _PausingArm(clock, pause=1.5)
    ex = DeviceExecutor(arm, None, _PressAfter(clock, t_touch=1.9, lag=0.1), None, sample_clock=clock.now)
    event, at, _ = ex._monitored([0.7, 0.0, 0.1, 3.14159, 0.0, 0.0], 0.05, vertical=False)
    assert event is not None
    assert at[0] == pytest.approx(0.5 + 0.05 * 0.4, abs=1e-9)  # 0.2 s before the pause and 0.2 s after
