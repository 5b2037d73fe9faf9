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
