"""``--backend emulated``: the real backend's code path (lab.toml, calibration files, the real
drivers, operator prompts answered by the twin) against the emulated lab of ``sim_twin.emulated``.

It writes a lab.toml naming the emulated ports and host, and calibration files for the emulated
units, under ``DIR/emulated-lab/``, then builds the devices from them exactly as for the robot.
"""

from __future__ import annotations

import re

import numpy as np

from calibration.files import Calibration, file_name
from sim_twin.emulated import EMULATED_GRIPPER_UNIT, EmulatedLab
from sim_twin.world import TwinConfig, TwinWorld, sample_perturbation

from .capture import twin_grounder
from .executor import MotionLimits
from .lab import TEMPLATE, load_lab_config
from .evaluate import LIFT_RISE_M
from .protocol import NOMINAL, TrialSpec, resolve_object
from .real import LabDevices, build_devices

UNITS = {"gripper": "emulated-2f140", "ft": "emulated-ft300", "fsr": "emulated-fsr"}


class TwinOperator:
    """Answers the operator's prompts from the twin: it places and moves the object as asked
    and judges the lift by the object's height, as a person watching would."""

    def __init__(self, lab: EmulatedLab, echo=print, seed: int = 0):
        self.lab, self.echo = lab, echo
        self.world = lab.world
        self.heights: list[float] = []
        self._free = (0.0, 0.0, 0.0)
        self._rng = np.random.default_rng([seed, 77])
        self.world.sim.every(0.05, lambda: self.heights.append(self.world.evaluator.object_height()))

    def confirm(self, text: str) -> bool:
        self.echo(text)
        return True

    def place_object(self, name: str) -> None:
        self.lab.do(self.world.reset_object)
        self.heights = []

    def perturb(self, d, pivot_xy) -> None:
        self.lab.do(self.world.perturb, *d, pivot_xy=pivot_xy)

    def free_perturbation(self) -> None:
        self._free = sample_perturbation(self._rng)
        o = self.world.evaluator.object_pose()
        self.lab.do(self.world.perturb, *self._free, pivot_xy=o[:2])

    def measure_perturbation(self) -> tuple[float, float, float]:
        return self._free

    def judge_lift(self) -> bool:
        return bool(self.heights) and max(self.heights) - self.world.rest_height >= LIFT_RISE_M


def write_emulated_lab(lab: EmulatedLab, directory) -> object:
    """lab.toml for the emulated peers, and calibration files of the emulated units."""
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
    path = directory / "lab.toml"
    path.write_text("# written by dagrd for --backend emulated: the ports are this run's pseudo-terminals\n" + text)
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


def _emulated_devices(obj, seed: int, out, *, speedup: float = 4.0, dry_run: bool = False, echo=print,
                      edit_config=None):
    """The emulated lab, its lab.toml (``edit_config`` may rewrite the text) and the devices
    built from it (which own the lab and close it)."""
    world = TwinWorld(obj, NOMINAL, TwinConfig(), seed=seed)
    elab = EmulatedLab(world, speedup=speedup)
    try:
        lab = write_emulated_lab(elab, out / "emulated-lab")
        if edit_config is not None:
            lab.path.write_text(edit_config(lab.path.read_text()))
            lab = load_lab_config(lab.path)
        devices: LabDevices = build_devices(lab, dry_run=dry_run, echo=echo, cameras=elab.cameras())
    except BaseException:
        elab.close()
        raise
    devices._owned.append(elab)
    return lab, devices, elab


def emulated_backend(spec: TrialSpec, out, *, speedup: float = 4.0, dry_run: bool = False, echo=print):
    """The lab config, devices, operator and grounder of an emulated run (the devices own the lab)."""
    obj = resolve_object(spec)
    lab, devices, elab = _emulated_devices(obj, 1000 * spec.seed, out, speedup=speedup, dry_run=dry_run, echo=echo)
    return lab, devices, TwinOperator(elab, echo, spec.seed), twin_grounder(obj, NOMINAL, elab.world.sim.cfg.table_z)


INJECTIONS = ("missing-port", "silent-stream", "gripper-fault", "script-stopped")


def emulated_lab_check(out, inject: str | None = None):
    """The lab config, devices and after-connect hooks for ``dagrd lab check --backend emulated``,
    with one fault injected if asked: the FSR's port missing from the machine, an FT300 that
    answers the start but sends no frames, a gripper reporting an overcurrent fault, or the UR
    control script stopped (from the pendant) after the arm connected."""
    if inject is not None and inject not in INJECTIONS:
        raise ValueError(f"--inject: {inject!r} is not one of {', '.join(INJECTIONS)}")
    edit = (lambda text: re.sub(r'(\[fsr\]\nport = )"[^"]*"', r'\1"/dev/dagrd-no-such-port"', text)) \
        if inject == "missing-port" else None
    lab, devices, elab = _emulated_devices(resolve_object(TrialSpec("hammer", "da-grd-pi", 1)), 0, out,
                                           edit_config=edit)
    hooks = {}
    if inject == "silent-stream":
        hooks["ft300"] = lambda: setattr(elab.ft300, "silent", True)
    elif inject == "gripper-fault":
        elab.gripper.plant.fault = 0x0E
    elif inject == "script-stopped":
        hooks["arm"] = lambda: elab.robot.control({"op": "kill_script"})
    return lab, devices, hooks
