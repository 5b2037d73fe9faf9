"""What several commands share: the help formatter, the options of a run, the view and the
twin, and the checks of --out."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from dagrd.config import CONTACT_MODELS, PlannerConfig
from drivers.errors import InputError

from trials.episodes.executor import CONTACT_POSITIONS


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default, unless it has none or says it already."""

    def _get_help_string(self, action):
        h = action.help or ""
        nothing = action.default is None or action.default is False or action.default == argparse.SUPPRESS
        if "default" in h or nothing or not action.option_strings:
            return h
        return h + " (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """The parser of every command and subcommand (argparse makes subparsers of the parent's class)."""

    def __init__(self, *a, **kw):
        kw.setdefault("formatter_class", HelpFormatter)
        super().__init__(*a, **kw)

    def error(self, message: str):
        """Two lines, the problem last, under this command's name: argparse's own prints the
        whole usage first (16 lines for a mistyped --method)."""
        self.exit(2, f"{self.prog}: see `{self.prog} --help` for every option\n{self.prog}: error: {message}\n")


def positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not v > 0 or math.isinf(v):
        raise argparse.ArgumentTypeError(f"{text} must be a positive number")
    return v


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text} must be at least 1")
    return v


def check_out(path, *, file_ok: bool = False, wanted: str = "new or empty, or a run's with --resume") -> None:
    """Refuse an ``--out`` that cannot be written: an existing file where a directory is wanted
    (``file_ok``: a file path is wanted where the name has a suffix), or a file among its parents."""
    p = Path(path)
    wants_file = file_ok and bool(p.suffix) and not p.is_dir()
    if p.exists() and not p.is_dir() and not wants_file:
        raise InputError(f"--out: {p} is a file; name a directory ({wanted})")
    for parent in (p.parent, *p.parent.parents) if wants_file else (p, *p.parents):
        if parent.exists() and not parent.is_dir():
            raise InputError(f"--out: {parent} is a file, so {p} cannot be made under it")


def parse_episode(text: str) -> tuple[str, str, int]:
    try:
        obj, method, k = text.rsplit(":", 2)
        return obj, method, int(k)
    except ValueError:
        raise InputError(f"--episode: {text!r} is not OBJECT:METHOD:EPISODE") from None


def add_run_options(p, perturbations=("random", "wide", "none")) -> None:
    p.add_argument("--seed", type=int, default=0, help="seeds the perturbations, the twin's noise and the planner")
    helps = {"random": "random: drawn from the seed, shown to the operator (real) or applied hidden (twin)",
             "wide": "wide: as random, beyond the paper's support: up to +-80 mm per axis (kept within reach) "
                     "and any yaw, the belief's support with it",
             "none": "none: the object is not moved",
             "free": "free: the operator moves the object and enters the measured displacement afterwards "
                     "(real/emulated)"}
    p.add_argument("--perturbation", default="random", choices=perturbations,
                   help="; ".join(helps[c] for c in perturbations))
    p.add_argument("--contact-model", default=PlannerConfig().belief.contact_model, choices=CONTACT_MODELS,
                   help="how the belief matches contacts: projected to xy (the paper's) or with heights")
    p.add_argument("--contact-position", default="pad", choices=CONTACT_POSITIONS,
                   help="what a lateral contact reports: the pad centre (as the hardware) or the exact point")
    p.add_argument("--resume", action="store_true",
                   help="continue the run logged in --out: logged episodes are skipped, interrupted ones run again")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_view_options(p, view_help: str) -> None:
    g = p.add_argument_group("the rerun view")
    g.add_argument("--view", action="store_true", help=view_help)
    g.add_argument("--view-save", metavar="FILE.rrd",
                   help="write the recording to this file instead (episodes appended as they end; open it with "
                        "`rerun FILE.rrd`)")
    g.add_argument("--view-serve", action="store_true",
                   help="serve the recording to a browser (prints the address); on this machine only, unless "
                        "--view-host says otherwise")
    g.add_argument("--view-host", default="127.0.0.1", metavar="ADDRESS",
                   help="with --view-serve: the address to listen on (0.0.0.0: every interface, so anyone on the "
                        "network can watch the robot's live data)")


def add_twin_options(p) -> None:
    g = p.add_argument_group("the twin's world (--backend sim)")
    g.add_argument("--realism", default="nominal", metavar="PROFILE",
                   help="nominal (exact shapes, clean sensors) or lab (the lab's frictions, masses, scan and camera "
                        "errors, FSR and FT imperfections, latency), drawn per (seed, object, episode); default: nominal")
    g.add_argument("--realism-file", metavar="TOML", help="a lab's own profile, in the form of sim_twin/profiles/lab.toml")
    g.add_argument("--realism-factors", metavar="LIST",
                   help="only these factors of the profile, comma-separated: object, shape, camera, fsr, ft, "
                        "gripper, latency, inertia (the sensitivity table runs each alone)")
    g.add_argument("--calibration", metavar="DIR",
                   help="a lab's calibration files (fsr-*.toml, ft-*.toml): the twin's FSR and FT300 take their "
                        "baselines and noise, the contact detector their thresholds")


def twin_options(args) -> tuple:
    """--realism, --realism-file, --realism-factors, --calibration, as TrialSpec takes them."""
    factors = tuple(f.strip() for f in (args.realism_factors or "").split(",") if f.strip())
    return args.realism, args.realism_file, factors, args.calibration


def view_sinks(args):
    """--view, --view-save, --view-serve -> where the episodes' recordings go (None: no view)."""
    if args.view_host != "127.0.0.1" and not args.view_serve:
        raise InputError("--view-host: only with --view-serve")
    if not (args.view or args.view_save or args.view_serve):
        return None
    from trials.view.sinks import ViewSinks

    return ViewSinks(spawn=args.view, save=args.view_save, serve=args.view_serve, host=args.view_host)


def print_run(out: Path, records: list[dict], sinks=None) -> None:
    """A finished run's summary table and where its files are; then the view is held open."""
    from trials.results.report import summary_table, write_report

    print(summary_table(write_report(out, records)))
    print(f"logs: {out / 'episodes.jsonl'}; tables: {out / 'tables.md'}; plot: {out / 'results.png'}")
    if sinks is not None:
        sinks.hold()
