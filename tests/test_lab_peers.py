"""The emulated lab's devices keep their deadlines whatever the twin behind them is doing (an
operator's placement, a capture: the twin stands still meanwhile), as the real devices do: a
gripper request is answered, and the FSR streams, while another thread holds the twin."""

import threading
import time

from drivers.fsr import ArduinoFSR
from drivers.robotiq import RobotiqGripper
from sim_twin.lab_peers import EMULATED_GRIPPER_UNIT, EmulatedLab
from sim_twin.objects import get_object
from sim_twin.world import TwinWorld


def test_the_devices_answer_on_time_while_the_twin_is_held():
    with EmulatedLab(TwinWorld(get_object("hammer"), (0.5, 0.0, 0.0))) as lab, \
            RobotiqGripper(lab.gripper.port, calibration=EMULATED_GRIPPER_UNIT) as gripper, \
            ArduinoFSR(lab.fsr.port, stall_s=0.1) as fsr:
        gripper.activate()
        held = threading.Event()

        def placement():  # the twin is busy for longer than the driver's retries last (4 x 0.3 s)
            with lab.lock:
                held.set()
                time.sleep(1.5)

        operator = threading.Thread(target=placement)
        operator.start()
        held.wait()
        retried = []  # failed tries of each status read
        while operator.is_alive():
            before = gripper.failed_requests
            gripper.status()
            retried.append(gripper.failed_requests - before)
            assert fsr.read(0.5) is not None
        operator.join()
        # Every read answered during the hold, none after more than one failed try: an emulator
        # that waited for the twin failed all four tries of its first read (DeviceError). One
        # failed try, retried, is what the retries are for: a busy machine (three workers and a
        # busy loop on two cores) delayed one reply of about fifty past its 0.3 s.
        assert len(retried) > 10 and max(retried) <= 1, retried
        assert gripper.move(0.05, speed=0.25).width_m < 0.06  # commands reach the fingers again


def test_an_emulators_device_time_is_its_own_thread_only():
    """An emulator's thread asks for real-time scheduling (where the process may have it); the
    thread that asked gets it and no other: the planner's and the test's threads stay ordinary."""
    import os

    from drivers.priority import device_thread

    got = {}

    def worker():
        got["asked"] = device_thread()
        got["policy"] = os.sched_getscheduler(0)

    before = os.sched_getscheduler(0)
    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert got["policy"] == (os.SCHED_RR if got["asked"] else before)
    assert os.sched_getscheduler(0) == before  # this thread is untouched
