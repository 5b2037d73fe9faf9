"""``--backend emulated``: a virtual lab (``trials.lab.virtual``, ``dagrd lab emulate``) started
in a process of its own for the run, and the real backend's code against it: its lab.toml and
calibration files, the real drivers on its wires, the arm through the installed ur_rtde, the
cameras as RealSense recordings, the grounder from ``--part-box`` (or the box the twin knows its
part to cover, if none is given), and the operator's prompts answered by the virtual lab.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

from calibration.files import Calibration, file_name
from dagrd.grounding import PartNameGrounder, match_part
from drivers.emulated.ur_process import ControlChannel
from sim_twin.lab_peers import EMULATED_GRIPPER_UNIT, EmulatedLab

from trials.episodes.capture import twin_part_regions
from trials.limits import MotionLimits
from trials.lab.config import TEMPLATE, load_lab_config
from trials.episodes.spec import NOMINAL, TrialSpec, parse_part_box, twin_object
from trials.lab.devices import LabDevices, build_devices
from trials.lab.virtual_client import VirtualLabClient, VirtualLabOperator, VirtualLabProcess
from drivers.errors import InputError

UNITS = {"gripper": "emulated-2f140", "ft": "emulated-ft300", "fsr": "emulated-fsr"}


def write_emulated_lab(lab: EmulatedLab, directory, *, virtual_lab: str | None = None) -> object:
    """lab.toml for the emulated peers, and calibration files of the emulated units;
    ``virtual_lab`` (``address:port`` of its channel) names the virtual lab that renders the
    cameras and answers the operator's prompts."""
    directory.mkdir(parents=True, exist_ok=True)
    z = lab.world.sim.cfg.table_z
    ws = MotionLimits().workspace
    edits = {'host = "192.168.1.10"': f'host = "{lab.host}"',
             # a loaded CI machine can pause this process longer than a lab PC would
             "watchdog_hz = 5.0": "watchdog_hz = 2.0",
             'port = "/dev/ttyUSB0"': f'port = "{lab.gripper.port}"',
             'port = "/dev/ttyUSB1"': f'port = "{lab.ft300.port}"',
             'port = "/dev/ttyACM0"': f'port = "{lab.fsr.port}"',
             'unit = "2f140-1"': f'unit = "{UNITS["gripper"]}"',
             'unit = "ft300-1"': f'unit = "{UNITS["ft"]}"',
             'unit = "fsr-1"': f'unit = "{UNITS["fsr"]}"',
             "workspace_m = [0.2, 0.85, -0.4, 0.4, -0.005, 0.45]":
                 f"workspace_m = {[ws[0], ws[1], ws[2], ws[3], ws[4] + z, ws[5] + z]}",
             "table_z_m = 0.0": f"table_z_m = {z}",
             # the emulators share two cores with the twin: allow for a scheduling pause
             "stall_s = 0.1                # no valid frame": "stall_s = 0.25               # no valid frame",
             "stall_s = 0.1                # no valid line": "stall_s = 0.25               # no valid line"}
    text = TEMPLATE
    for old, new in edits.items():
        text = text.replace(old, new, 1)
    if virtual_lab is not None:
        text += ("\n[virtual_lab]\n"
                 f'control = "{virtual_lab}"   # its channel: cameras rendered as RealSense recordings, the operator\n')
    path = directory / "lab.toml"
    path.write_text("# written by dagrd for a virtual lab: the ports are its pseudo-terminals and sockets\n" + text)
    cal = directory / "calibration"
    w, fsr = lab.world.cfg.wrench, lab.world.cfg.fsr
    u = EMULATED_GRIPPER_UNIT
    files = [
        Calibration("gripper", UNITS["gripper"], {"open_counts": u.open_counts, "closed_counts": u.closed_counts,
                                                  "max_width_m": lab.world.gripper.max_opening},
                    {"source": "the emulated unit's counts"}),
        Calibration("fsr", UNITS["fsr"], {"trigger_counts": 60.0, "release_counts": 30.0,
                                          "baseline_counts": [fsr.rest_counts] * 2, "noise_counts": [fsr.noise_counts] * 2},
                    {"source": "the twin's FSR response"}),
        Calibration("ft", UNITS["ft"], {"fz_trigger_n": 3.0, "fz_release_n": 1.5,
                                        "bias": [*w.bias_force, *w.bias_torque], "noise": [w.force_std] * 3 + [w.torque_std] * 3},
                    {"source": "the twin's wrench noise"}),
    ]
    for c in files:
        c.save(cal / file_name(c.kind, c.unit))
    return load_lab_config(path)


class VirtualLabHandles:
    """What a run holds of its virtual lab: the process, its channel and the controller's."""

    def __init__(self, process: VirtualLabProcess, client: VirtualLabClient, controller: ControlChannel):
        self.process, self.client, self.controller = process, client, controller

    def close(self) -> None:
        for thing in (self.controller, self.client, self.process):
            thing.close()


def start_virtual_lab(object_name: str, out: Path, *, seed: int = 0, speedup: float = 4.0, dry_run: bool = False,
                      echo=print, edit_config=None):
    """A virtual lab for this run in ``out/virtual-lab``, its lab.toml (``edit_config`` may
    rewrite the text) and the devices built from it, which own the lab and close it."""
    vlab = VirtualLabProcess(object_name, out / "virtual-lab", seed=seed, speedup=speedup)
    try:
        lab = load_lab_config(vlab.lab_toml)
        if edit_config is not None:
            edited = vlab.lab_toml.with_name("lab-edited.toml")
            edited.write_text(edit_config(vlab.lab_toml.read_text()))
            lab = load_lab_config(edited)
        client = VirtualLabClient(lab.virtual_lab.control)
        handles = VirtualLabHandles(vlab, client, ControlChannel(lab.robot.host))
        devices: LabDevices = build_devices(lab, dry_run=dry_run, echo=echo)
    except BaseException:
        vlab.close()
        raise
    devices.owned.append(handles)
    return lab, devices, handles


def suggested_part_box(spec: TrialSpec, client: VirtualLabClient) -> str:
    """The --part-box a person would draw for the instruction's part, as the twin knows it:
    NAME:CAMERA:u0,v0,u1,v1 on the camera that sees most of it."""
    obj = twin_object(spec)
    names = [r.name for r in twin_part_regions(obj, NOMINAL, 0.0)]
    part = match_part(spec.instruction or obj.instruction, names)
    best = None
    for cam in range(client.call("state")["cameras"]):
        try:
            b = client.call("part_box", part=part, camera=cam)["box"]
        except Exception:
            continue
        area = (b[2] - b[0]) * (b[3] - b[1])
        if best is None or area > best[0]:
            best = (area, cam, b)
    if best is None:
        raise InputError(f"--part-box: no camera of the virtual lab sees the {obj.name}'s {part}; draw one")
    return f"{part}:{best[1]}:{','.join(str(v) for v in best[2])}"


def emulated_backend(spec: TrialSpec, out, *, speedup: float = 4.0, dry_run: bool = False, echo=print):
    """The lab config, devices, operator and grounder of an emulated run (the devices own the
    virtual lab). ``--part-box`` is honoured and checked as on the robot; without one, the box
    the twin knows its part to cover is drawn, and said so."""
    if spec.mesh:
        raise InputError("--object-mesh: the virtual lab runs a twin object by name (--object)")
    obj = twin_object(spec)
    lab, devices, handles = start_virtual_lab(obj.name, Path(out), seed=1000 * spec.seed, speedup=speedup,
                                              dry_run=dry_run, echo=echo)
    grounder = None
    if not spec.part_boxes and spec.grounder != "owlv2":
        box = suggested_part_box(spec, handles.client)
        echo(f"--part-box {box} (the box the twin knows its part to cover; give --part-box to draw your own)")
        grounder = PartNameGrounder([parse_part_box(box)])
    return lab, devices, VirtualLabOperator(handles.client, echo), grounder


INJECTIONS = ("missing-port", "silent-stream", "gripper-fault", "script-stopped")


def emulated_lab_check(out, inject: str | None = None):
    """The lab config, devices and after-connect hooks for ``dagrd lab check --backend emulated``
    (a virtual lab started for it), with one fault injected if asked: the FSR's port missing from
    the machine, an FT300 that answers the start but sends no frames, a gripper reporting an
    overcurrent fault, or the UR control script stopped (from the pendant) after the arm
    connected."""
    if inject is not None and inject not in INJECTIONS:
        raise InputError(f"--inject: {inject!r} is not one of {', '.join(INJECTIONS)}")
    edit = (lambda text: re.sub(r'(\[fsr\]\nport = )"[^"]*"', r'\1"/dev/dagrd-no-such-port"', text)) \
        if inject == "missing-port" else None
    lab, devices, handles = start_virtual_lab("hammer", Path(out), edit_config=edit)
    hooks = {}
    if inject == "silent-stream":
        hooks["ft300"] = lambda: handles.client.call("inject", fault="ft300-silent")
    elif inject == "gripper-fault":
        handles.client.call("inject", fault="gripper-fault")
    elif inject == "script-stopped":
        # then a few RTDE cycles, so that the client's next package already says so
        hooks["arm"] = lambda: (handles.controller.call("kill_script"), time.sleep(0.05))
    return lab, devices, hooks
