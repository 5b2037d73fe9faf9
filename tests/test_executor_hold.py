"""The executor judges a hold once the grip has settled, not on one reading taken while a
slipping object still moves the fingers."""

import pytest

from drivers.interfaces import GripperState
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
