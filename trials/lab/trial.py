"""A trial on the lab's devices (``--backend real``, and ``--backend emulated`` where the same
devices are emulated at the byte level with the twin as the plant): the plan confirmed by the
operator, the devices connected once, the episodes through the one runner, the lab config and
calibrations saved beside the log, the trial stopped at the first aborted episode."""

from __future__ import annotations

from pathlib import Path

from calibration.files import file_name
from drivers.errors import InputError

from trials.episodes.lab_world import LabEpisodeWorld, stop_arm
from trials.episodes.spec import TrialSpec, spec_grounder, trial_object, validate
from trials.episodes.trial import RunResult, TrialInterrupted, pending, run_logged
from trials.lab.config import LabConfig
from trials.lab.devices import LabDevices, build_devices
from trials.results.log import EpisodeLog


def plan_text(spec: TrialSpec, lab: LabConfig, devices: LabDevices, dry_run: bool) -> str:
    lim = lab.limits
    th = devices.detector.thresholds
    return "\n".join([
        f"Trial: {spec.method} on {spec.object or spec.mesh}, {spec.episodes} episodes, seed {spec.seed}, "
        f"perturbation {spec.perturbation}" + (" (DRY RUN: nothing moves)" if dry_run else ""),
        f"  arm      {devices.arm.name}; workspace {list(lim.workspace_m)} m; max {lim.max_speed} m/s, "
        f"{lim.max_accel} m/s^2; probes at {lim.probe_speed} m/s",
        f"  gripper  {devices.gripper.name}; fsr {devices.fsr.name}; wrist {devices.wrench.name}",
        f"  contact  FSR trigger {th.fsr_trigger_counts:.0f} counts, "
        f"Fz trigger {th.fz_trigger_n:.2f} N (calibration dir {lab.calibration_dir})",
    ])


def run_lab_trial(spec: TrialSpec, lab: LabConfig, out: Path, operator, *, backend: str = "real",
                  resume: bool = False, dry_run: bool = False, echo=print, progress: bool = True,
                  devices: LabDevices | None = None, grounder=None, view=None) -> RunResult:
    """Run (or resume) a trial on the lab's devices. Returns the run's records, or ``declined``
    if the operator did not confirm the plan."""
    validate(spec, any_label=backend == "real")
    grounder = grounder or spec_grounder(spec)
    if grounder is None:
        raise InputError("--part-box: the real backend needs the part drawn on the camera image "
                         "(NAME:CAMERA:u0,v0,u1,v1), or --grounder owlv2")
    devices = devices or build_devices(lab, dry_run=dry_run, echo=echo)  # config errors before any file is written

    def save_lab_files(d: Path) -> None:
        (d / "lab.toml").write_text(lab.path.read_text())
        for c in devices.calibrations.values():
            c.save(d / "calibration" / file_name(c.kind, c.unit))

    try:
        log = EpisodeLog(out, {"kind": "trial", "backend": backend, "dry_run": dry_run, **spec.run_key()}, resume,
                         on_create=save_lab_files)
        todo = pending(spec, log, resume, echo)
        if not todo:
            return RunResult(log.records)
        if not operator.confirm(plan_text(spec, lab, devices, dry_run)):
            echo(getattr(operator, "declined", "not started"))
            return RunResult([], declined=True)
        try:
            devices.connect()
        except KeyboardInterrupt:  # while connecting: no episode was running
            stop_arm(devices)
            raise TrialInterrupted(out, todo[0]) from None
        world = LabEpisodeWorld(spec, trial_object(spec), devices, operator, grounder, backend=backend,
                                recordings_dir=out / "recordings")
        return run_logged(spec, out, lambda k: world, log=log, stop_arm=lambda: stop_arm(devices),
                          stop_on_abort=True, backend=backend, dry_run=dry_run, progress=progress, echo=echo, view=view, todo=todo)
    finally:
        devices.close()
