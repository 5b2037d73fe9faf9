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
        reads = 0
        while operator.is_alive():
            gripper.status()
            assert fsr.read(0.5) is not None
            reads += 1
        operator.join()
        assert gripper.failed_requests == 0 and reads > 10
        assert gripper.move(0.05, speed=0.25).width_m < 0.06  # commands reach the fingers again
