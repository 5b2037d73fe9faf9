"""``dagrd trial``: a trial in the twin, on the lab's robot, or on the emulated lab."""

from __future__ import annotations

from pathlib import Path

from dagrd.policies import POLICIES
from drivers.errors import InputError
from sim_twin.objects import OBJECT_NAMES

from trials.cli.common import (add_run_options, add_twin_options, add_view_options, check_out, positive, positive_int,
                               print_run,
                               twin_options, view_sinks)


def trial_spec(args):
    """The trial's spec from its options; with --object-mesh the log names the mesh (its stem)."""
    from trials.episodes.spec import TrialSpec, with_box_instruction

    name = Path(args.object_mesh).stem if args.object_mesh else args.object
    return with_box_instruction(TrialSpec(name, args.method, args.episodes, args.seed, args.perturbation, args.contact_model,
                     args.contact_position, args.instruction, args.object_mesh, args.mesh_mass, args.mesh_scale,
                     tuple(args.part_box or ()), args.grounder, args.grounder_model, *twin_options(args)))


def _twin_only(args) -> str | None:
    """The twin's options given to a run on the lab's robot (or its emulation): which."""
    given = [o for o, v in (("--realism", args.realism != "nominal"), ("--realism-file", args.realism_file),
                            ("--realism-factors", args.realism_factors), ("--calibration", args.calibration)) if v]
    return ", ".join(given) or None


def run_trial_command(args) -> int:
    from trials.episodes.trial import episode_line, run_trial

    spec, out = trial_spec(args), Path(args.out)
    check_out(out)
    if args.backend != "sim":
        if given := _twin_only(args):
            verb = "shape" if "," in given else "shapes"
            raise InputError(f"{given} {verb} the twin's world (--backend sim); the lab's robot brings its own")
        return _lab_trial(args, spec, out)
    if args.dry_run or args.config:
        raise InputError(f"{'--dry-run' if args.dry_run else '--config'} is for --backend real or emulated")
    sinks = view_sinks(args)
    res = run_trial(spec, out, resume=args.resume, progress=not args.quiet, echo=print, viewer=args.viewer, view=sinks)
    if res.ran == 0:
        for rec in res.records:
            print(episode_line(rec))
    print_run(out, res.records, sinks)
    return 0


def _lab_trial(args, spec, out: Path) -> int:
    """The real backend, or its emulation: lab.toml, calibration files, real drivers, an operator."""
    from trials.episodes.spec import validate
    from trials.lab.trial import run_lab_trial

    validate(spec, any_label=args.backend == "real")
    if args.backend == "real":
        from trials.episodes.operators import ConsoleOperator
        from trials.lab.config import load_lab_config

        if not args.config:
            raise InputError("--config: --backend real needs the lab config (write one with `dagrd config init`)")
        lab, devices, grounder = load_lab_config(args.config), None, None
        if lab.virtual_lab is not None:  # `dagrd lab emulate`: the virtual lab answers for the operator
            from trials.lab.virtual_client import VirtualLabClient, VirtualLabOperator

            operator = VirtualLabOperator(VirtualLabClient(lab.virtual_lab.control))
        else:
            operator = ConsoleOperator(assume_yes=args.yes)
    else:
        from trials.lab.virtual_backend import emulated_backend

        if args.config:
            raise InputError("--config: --backend emulated writes its own lab.toml (under DIR/virtual-lab)")
        out.mkdir(parents=True, exist_ok=True)
        lab, devices, operator, grounder = emulated_backend(spec, out, speedup=args.speedup, dry_run=args.dry_run)
    sinks = view_sinks(args)
    res = run_lab_trial(spec, lab, out, operator, backend=args.backend, resume=args.resume, dry_run=args.dry_run,
                        progress=not args.quiet, devices=devices, grounder=grounder, view=sinks)
    if res.declined:
        return 1
    print_run(out, res.records, sinks)
    return 0


def add_parser(sub) -> None:
    trial = sub.add_parser("trial", help="run a trial protocol (episodes of capture, hidden perturbation, recovery)")
    trial.add_argument("--backend", default="sim", choices=("sim", "real", "emulated"),
                       help="sim: the MuJoCo twin; real: the lab's robot from --config; emulated: the real "
                            "drivers against byte-level device emulators with the twin as the plant")
    what = trial.add_mutually_exclusive_group(required=True)
    what.add_argument("--object", metavar="NAME",
                      help=f"a twin object ({', '.join(OBJECT_NAMES)}); on --backend real any label (e.g. mug), "
                           "whose parts are the --part-box boxes")
    what.add_argument("--object-mesh", metavar="PATH", help="an STL/OBJ/PLY mesh of a lab object")
    trial.add_argument("--mesh-mass", type=float, help="kg, with --object-mesh (default: the parts file's "
                                                          "mass_kg, else 0.2)")
    trial.add_argument("--mesh-scale", type=float, default=1.0, help="mesh units to metres, with --object-mesh")
    trial.add_argument("--instruction", help="default: the object's own instruction")
    trial.add_argument("--part-box", action="append", metavar="NAME:CAM:u0,v0,u1,v1",
                       help="ground parts from boxes drawn on captured image CAM instead of annotations "
                            "(repeatable; stored with each episode)")
    trial.add_argument("--grounder", default="parts", choices=("parts", "owlv2"),
                       help="parts: the object's annotated parts or --part-box boxes; owlv2: an open-vocabulary "
                            "detector finds the instruction's part on the colour images (pip install '.[vlm]')")
    trial.add_argument("--grounder-model", metavar="DIR",
                       help="owlv2: a transformers save_pretrained directory (default: google/owlv2-base-patch16-ensemble "
                            "from the local model cache; nothing is downloaded)")
    trial.add_argument("--method", default="da-grd-pi", choices=list(POLICIES), help="the recovery method")
    trial.add_argument("--episodes", type=positive_int, default=10, help="how many episodes")
    trial.add_argument("--config", metavar="lab.toml", help="the lab config (--backend real)")
    trial.add_argument("--dry-run", action="store_true",
                       help="real/emulated: print every arm and gripper motion instead of moving")
    trial.add_argument("--yes", action="store_true", help="real: start without asking to confirm the plan")
    trial.add_argument("--speedup", type=positive, default=4.0,
                       help="emulated: the twin runs this many times faster than the wall clock (> 0)")
    trial.add_argument("--out", required=True, metavar="DIR",
                       help="the run directory: episodes.jsonl, memory/, recordings/ (lab), summary and plots")
    trial.add_argument("--viewer", action="store_true", help="watch each episode in MuJoCo's passive viewer "
                                                              "(needs a display)")
    add_view_options(trial, "stream each episode to a rerun viewer: belief, probes, contacts, grasps, sensor "
                            "signals (spawns one, or uses the one running)")
    add_run_options(trial, perturbations=("random", "wide", "none", "free"))
    add_twin_options(trial)
    trial.set_defaults(func=run_trial_command)
