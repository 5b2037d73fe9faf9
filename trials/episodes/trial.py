"""A trial: its episodes run one after another through the one runner, each appended to the
log (flushed per episode, resumable), with a progress bar and one line per episode. The twin
makes a world per episode; the lab (``trials.lab.trial``) one for the whole trial."""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

from drivers.errors import DagrdError, InputError
from sim_twin.viewer import NO_DISPLAY, display_available

from trials.episodes.runner import run_episode
from trials.episodes.spec import TrialSpec, trial_object, validate
from trials.episodes.twin_world import TwinEpisodeWorld
from trials.results.log import EpisodeLog
from trials.results.record import INTERRUPTED, EpisodeRecord


class TrialInterrupted(DagrdError):
    """Ctrl-C or SIGTERM during a trial: the arm was stopped, the running episode logged as
    aborted with reason "interrupted" (``--resume`` runs it again) and the devices closed."""

    exit_status = 130

    def __init__(self, out: Path, episode: int):
        self.out, self.episode = out, episode
        super().__init__(f"interrupted during episode {episode}: the arm was stopped and the episode logged as "
                         f"aborted; to go on, run the same command again with --resume (episode {episode} runs again)")


class Progress:
    """One tqdm bar on stderr (a terminal only): episodes done, rate, time left, and the running
    lift and task rates of the episodes run now. ``clear()`` before printing a line above it."""

    def __init__(self, total: int, already: int = 0, stream=sys.stderr, desc: str = "episodes"):
        from tqdm import tqdm

        self.lift = self.task = self.n = 0
        live = bool(getattr(stream, "isatty", lambda: False)())
        self.bar = tqdm(total=total, initial=already, desc=desc, unit="ep", file=stream, disable=not live,
                        dynamic_ncols=True, smoothing=0.1)

    def update(self, rec: dict) -> None:
        self.n += 1
        self.lift += bool(rec["lift_success"])
        self.task += bool(rec["task_success"])
        self.bar.set_postfix_str(f"lift {100 * self.lift / self.n:.0f}% task {100 * self.task / self.n:.0f}%",
                                 refresh=False)
        self.bar.update(1)

    def clear(self) -> None:
        self.bar.clear()

    def close(self) -> None:
        self.bar.close()


@dataclass
class RunResult:
    records: list[dict] = field(default_factory=list)
    ran: int = 0
    declined: bool = False  # the operator did not confirm the plan: nothing ran


def run_logged(spec: TrialSpec, out: Path, world_for, *, log: EpisodeLog, stop_arm=lambda: None,
               stop_on_abort: bool = False, backend: str = "sim", dry_run: bool = False, progress: bool = True,
               echo=print, view=None, todo: list[int]) -> RunResult:
    """Episodes ``todo`` through the runner, each in ``world_for(k)``, appended to ``log``, each
    marked ``dry_run`` on a dry run. Ctrl-C logs the running episode as interrupted
    (``stop_arm()`` first gives the arm's state)."""
    name = trial_object(spec).name
    bar = Progress(spec.episodes, spec.episodes - len(todo)) if progress else None
    res = RunResult(log.records)
    try:
        for k in todo:
            try:
                rec = run_episode(spec, k, world_for(k), memory_dir=out / "memory", view=view)
                rec["dry_run"] = dry_run
            except KeyboardInterrupt:
                log.append(EpisodeRecord.aborted(spec.method, name, k, spec.seed, INTERRUPTED, safety=stop_arm(),
                                                 backend=backend, dry_run=dry_run).to_dict())
                raise TrialInterrupted(out, k) from None
            log.append(rec)
            res.ran += 1
            if bar:
                bar.clear()
            echo(episode_line(rec))
            if bar:
                bar.update(rec)
            if stop_on_abort and rec["outcome"] == "aborted":
                echo(f"stopped after episode {k}: {rec['abort_reason']}; fix the cause, then rerun with --resume")
                break
    finally:
        if bar:
            bar.close()
    return res


def pending(spec: TrialSpec, log: EpisodeLog, resume: bool, echo) -> list[int]:
    """The episodes still to run; with --resume, one line says what is skipped and what runs."""
    name = trial_object(spec).name
    todo = [k for k in range(spec.episodes) if (name, spec.method, k) not in log.done()]
    if resume:
        echo(log.resume_line([(name, spec.method, k) for k in todo]))
    return todo


def run_trial(spec: TrialSpec, out: Path, *, resume: bool = False, progress: bool = True,
              echo=print, viewer: bool = False, view=None) -> RunResult:
    """Run (or resume) a trial of ``spec.episodes`` episodes in the twin, appending each to the log."""
    validate(spec)
    if spec.perturbation == "free":
        raise InputError("--perturbation: free needs an operator (--backend real or emulated)")
    log = EpisodeLog(out, {"kind": "trial", **spec.run_key()}, resume)
    todo = pending(spec, log, resume, echo)
    if viewer and not display_available():
        print(NO_DISPLAY, file=sys.stderr)
    watch = viewer and display_available()
    return run_logged(spec, out, lambda k: TwinEpisodeWorld(spec, k, viewer=watch), log=log, progress=progress,
                      echo=echo, view=view, todo=todo)


def episode_line(rec: dict) -> str:
    p = rec["perturbation"] or {"dx_m": 0.0, "dy_m": 0.0, "dyaw_rad": 0.0}
    probes = "-" if rec["probes"] is None else rec["probes"]
    err, sym = rec.get("grasp_error"), rec.get("grasp_error_modulo_turn")
    err_s = f" grasp error {err['pos_m'] * 1000:5.1f} mm {math.degrees(err['yaw_rad']):4.1f} deg" if err else ""
    if sym:
        err_s += f" ({'task' if rec.get('task_success_symmetric') else 'no'} modulo its symmetry)"
    return (f"  {rec['object']} {rec['method']} ep {rec['episode']:3d}: dx {p['dx_m'] * 1000:+6.1f} mm "
            f"dy {p['dy_m'] * 1000:+6.1f} mm dyaw {math.degrees(p['dyaw_rad']):+6.1f} deg | probes {probes:>2} | "
            f"{rec['outcome']}{err_s}" + (f" ({rec['abort_reason']})" if rec["outcome"] == "aborted" else ""))
