"""The installed ur_rtde sets up on the wire what the controller emulator was checked against.
ur_rtde changes its recipes between versions (their ids are implicit: 1..N in the order set up),
so a wheel outside the checked range fails here, naming what differs, before any test of the
driver trusts the emulator."""

from importlib.metadata import version

import pytest

from drivers.emulated.ur_controller import CHECKED_UR_RTDE
from drivers.emulated.ur_process import ControllerProcess

pytestmark = pytest.mark.timeout(60)


def wire_signature(address: str) -> dict:
    import rtde_control
    import rtde_receive

    with ControllerProcess(address) as emu:
        r = rtde_receive.RTDEReceiveInterface(address)
        receive_outputs = emu.events("rtde outputs")[-1]["variables"]
        c = rtde_control.RTDEControlInterface(address)
        outputs = emu.events("rtde outputs")
        inputs = [len(e["variables"]) for e in emu.events("rtde inputs") if e["accepted"]]
        c.stopScript()
        c.disconnect()
        r.disconnect()
    return {"input_recipes": inputs, "control_outputs": outputs[-1]["variables"], "receive_outputs": receive_outputs}


def test_the_installed_ur_rtde_is_one_the_emulator_was_checked_against(loopback):
    installed = version("ur_rtde")
    seen = wire_signature(loopback)
    checked = CHECKED_UR_RTDE.get(installed)
    nearest = checked or CHECKED_UR_RTDE[max(CHECKED_UR_RTDE)]
    diffs = [f"{k}: checked {nearest[k]}, this wheel {seen[k]}" for k in nearest if nearest[k] != seen[k]]
    assert checked is not None, (f"ur_rtde {installed} is outside the versions the controller emulator was checked "
                                 f"against ({', '.join(CHECKED_UR_RTDE)}); on the wire it differs in: "
                                 f"{'; '.join(diffs) or 'nothing seen here (check its control script)'}")
    assert not diffs, f"ur_rtde {installed} no longer sets up what was checked: {'; '.join(diffs)}"
