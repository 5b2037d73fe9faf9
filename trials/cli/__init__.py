"""The ``dagrd`` command line."""

from __future__ import annotations

import argparse
import json
import math
import sys

from dagrd.config import CONTACT_MODELS, PlannerConfig
from dagrd.oracle import CONTACT_REPORTS
from dagrd.policies import POLICIES
from dagrd.shapes import SHAPES
from sim_twin.objects import OBJECT_NAMES
from trials.episodes.executor import CONTACT_POSITIONS


def _demo(args) -> int:
    from trials.episodes.demo import run_demo

    cfg = PlannerConfig().with_overrides(belief={"contact_model": args.contact_model})
    print(f"geometric demo: shape={args.shape} method={args.method} episodes={args.episodes} "
          f"seed={args.seed} contacts={args.contact_report} contact_model={args.contact_model}")
    lifts = tasks = 0
    probes_on_lift = []
    for ep in run_demo(args.shape, args.method, args.episodes, args.seed,
                       contact_report=args.contact_report, cfg=cfg):
        r, ev, p = ep.result, ep.evaluation, ep.perturbation
        lifts += r.lifted
        tasks += ev["task_success"]
        if r.lifted:
            probes_on_lift.append(r.probes)
        if args.json:
            print(json.dumps({"episode": ep.episode, "perturbation": p.tolist(), **r.to_dict(), **ev}))
            continue
        seq = " ".join(("H" if s.outcome.get("hit") else "m") for s in r.steps if s.kind == "probe")
        cov = r.steps[-1].coverage
        print(f"  ep {ep.episode:2d}  dx {p[0] * 1000:+6.1f} mm  dy {p[1] * 1000:+6.1f} mm  "
              f"dyaw {math.degrees(p[2]):+6.1f} deg | probes {r.probes:2d} [{seq:<s}] "
              f"coverage {'-' if cov is None else f'{cov:.2f}'} | "
              f"{'LIFT' if r.lifted else 'fail'} {'TASK' if ev['task_success'] else ''}"
              f" (grasp error {ev['pos_err'] * 1000:.1f} mm, {math.degrees(ev['yaw_err']):.1f} deg)")
    n = args.episodes
    mean_p = sum(probes_on_lift) / len(probes_on_lift) if probes_on_lift else float("nan")
    print(f"summary: lift {lifts}/{n} ({100 * lifts / n:.0f}%), task {tasks}/{n} ({100 * tasks / n:.0f}%), "
          f"mean probes over lifts {mean_p:.2f}")
    return 0


def out_error(path, *, file_ok: bool = False) -> str | None:
    """Why ``--out`` cannot be written, or None: an existing file where a directory is wanted
    (``file_ok``: a file path is wanted where the name has a suffix), or a file among its parents."""
    from pathlib import Path

    p = Path(path)
    wants_file = file_ok and bool(p.suffix) and not p.is_dir()
    if p.exists() and not p.is_dir() and not wants_file:
        return f"--out: {p} is a file; name a directory (new or empty, or a run's with --resume)"
    for parent in (p.parent, *p.parent.parents) if wants_file else (p, *p.parents):
        if parent.exists() and not parent.is_dir():
            return f"--out: {parent} is a file, so {p} cannot be made under it"
    return None


def _twin_demo(args) -> int:
    from trials.episodes.twin_demo import run_twin_demo

    run_twin_demo(args.object, seed=args.seed, perturbation=args.perturbation,
                  contact_position=args.contact_position, viewer=args.viewer)
    return 0


def trial_spec(args):
    """The trial's spec from its options; with --object-mesh the log names the mesh (its stem)."""
    from pathlib import Path

    from trials.episodes.protocol import TrialSpec

    name = Path(args.object_mesh).stem if args.object_mesh else args.object
    return TrialSpec(name, args.method, args.episodes, args.seed, args.perturbation, args.contact_model,
                     args.contact_position, args.instruction, args.object_mesh, args.mesh_mass, args.mesh_scale,
                     tuple(args.part_box or ()), args.grounder, args.grounder_model, *twin_options(args))


def twin_options(args) -> tuple:
    """--realism, --realism-file, --realism-factors, --calibration, as TrialSpec takes them."""
    factors = tuple(f.strip() for f in (args.realism_factors or "").split(",") if f.strip())
    return args.realism, args.realism_file, factors, args.calibration


def view_sinks(args):
    """--view, --view-save, --view-serve -> where the episodes' recordings go (None: no view)."""
    if not (args.view or args.view_save or args.view_serve):
        return None
    from trials.view.episode import ViewSinks

    return ViewSinks(spawn=args.view, save=args.view_save, serve=args.view_serve)


def _view(args) -> int:
    from pathlib import Path

    from trials.view.episode import replay

    if not (args.view_save or args.view_serve):
        args.view = True  # no file, no server: a viewer
    try:
        obj, method, k = _parse_episode(args.episode)
        sinks = view_sinks(args)
        rec = replay(Path(args.dir), obj, method, k, sinks)
    except ValueError as e:
        print(f"dagrd view: {e}", file=sys.stderr)
        return 2
    where = f"written to {args.view_save} (open it with `rerun {args.view_save}`)" if args.view_save else "sent"
    print(f"{obj}:{method}:{k} ({rec['outcome']}, {len(rec['steps'])} steps) {where}")
    sinks.hold()
    return 0


def _twin_only(args) -> str | None:
    """The twin's options given to a run on the lab's robot (or its emulation): which."""
    given = [o for o, v in (("--realism", args.realism != "nominal"), ("--realism-file", args.realism_file),
                            ("--realism-factors", args.realism_factors), ("--calibration", args.calibration)) if v]
    return ", ".join(given) or None


def _trial(args) -> int:
    from pathlib import Path

    from trials.results.log import RunDirError
    from trials.episodes.protocol import episode_line, run_trial
    from trials.results.report import summary_table, write_report

    spec = trial_spec(args)
    out = Path(args.out)
    if (err := out_error(out)) is not None:
        print(f"dagrd trial: {err}", file=sys.stderr)
        return 2
    if args.backend != "sim":
        if _twin_only(args):
            given = _twin_only(args)
            verb = "shape" if "," in given else "shapes"
            print(f"dagrd trial: {given} {verb} the twin's world (--backend sim); the lab's robot brings its own",
                  file=sys.stderr)
            return 2
        return _lab_trial(args, spec, out)
    if args.dry_run or args.config:
        print(f"dagrd trial: {'--dry-run' if args.dry_run else '--config'} is for --backend real or emulated",
              file=sys.stderr)
        return 2
    try:
        sinks = view_sinks(args)
        res = run_trial(spec, out, resume=args.resume, progress=not args.quiet, echo=print, viewer=args.viewer,
                        view=sinks)
    except (ValueError, RunDirError) as e:
        print(f"dagrd trial: {e}", file=sys.stderr)
        return 2
    if res.ran == 0:
        for rec in res.records:
            print(episode_line(rec))
    summary = write_report(out, res.records)
    print(summary_table(summary))
    print(f"logs: {out / 'episodes.jsonl'}; tables: {out / 'tables.md'}; plot: {out / 'results.png'}")
    if sinks is not None:
        sinks.hold()
    return 0


def _lab_trial(args, spec, out) -> int:
    """The real backend, or its emulation: lab.toml, calibration files, real drivers, an operator."""
    from calibration.files import CalibrationError
    from drivers.interfaces import DeviceError

    from trials.lab.config import LabConfigError, load_lab_config
    from trials.results.log import RunDirError
    from trials.episodes.protocol import validate
    from trials.lab.real import ConsoleOperator, run_lab_trial
    from trials.results.report import summary_table, write_report

    try:
        validate(spec, any_label=args.backend == "real")
        if args.backend == "real":
            if not args.config:
                raise ValueError("--config: --backend real needs the lab config (write one with `dagrd config init`)")
            lab, devices, grounder = load_lab_config(args.config), None, None
            if "virtual_lab" in lab.sections:  # `dagrd lab emulate`: the virtual lab answers for the operator
                from trials.lab.virtual_client import VirtualLabClient, VirtualLabOperator

                operator = VirtualLabOperator(VirtualLabClient(lab["virtual_lab"]["control"]))
            else:
                operator = ConsoleOperator(assume_yes=args.yes)
        else:
            from trials.lab.virtual_backend import emulated_backend

            if args.config:
                raise ValueError("--config: --backend emulated writes its own lab.toml (under DIR/emulated-lab)")
            out.mkdir(parents=True, exist_ok=True)
            lab, devices, operator, grounder = emulated_backend(spec, out, speedup=args.speedup, dry_run=args.dry_run)
        sinks = view_sinks(args)
        records = run_lab_trial(spec, lab, out, operator, backend=args.backend, resume=args.resume,
                                dry_run=args.dry_run, progress=not args.quiet, devices=devices, grounder=grounder,
                                view=sinks)
    except (ValueError, RunDirError, LabConfigError, CalibrationError, DeviceError) as e:
        print(f"dagrd trial: {e}", file=sys.stderr)
        return 2
    if not records:
        return 1
    summary = write_report(out, records)
    print(summary_table(summary))
    print(f"logs: {out / 'episodes.jsonl'}; tables: {out / 'tables.md'}; plot: {out / 'results.png'}")
    if sinks is not None:
        sinks.hold()
    return 0


def _calibrate(args) -> int:
    from calibration.contact import CalibrationFailed
    from calibration.files import CalibrationError
    from drivers.interfaces import DeviceError

    from trials.lab.calibrate import calibrate_real, calibrate_sim
    from trials.lab.config import LabConfigError, load_lab_config

    try:
        if args.out and (err := out_error(args.out, file_ok=True)) is not None:
            raise ValueError(err)
        if args.backend == "sim":
            if args.config:
                raise ValueError("--config: --backend sim calibrates the twin's rig and needs no lab config")
            path, report = calibrate_sim(args.kind, args.out or ".", unit=args.unit, seed=args.seed)
        else:
            if not args.config:
                raise ValueError("--config: --backend real needs the lab config (write one with `dagrd config init`)")
            if args.unit:
                raise ValueError("--unit: on the robot the unit id comes from lab.toml")
            lab = load_lab_config(args.config)
            path, report = calibrate_real(args.kind, lab, args.out or lab.calibration_dir)
    except (ValueError, LabConfigError, CalibrationError, CalibrationFailed, DeviceError) as e:
        print(f"dagrd calibrate: {e}", file=sys.stderr)
        return 2
    for line in report.lines:
        print(line)
    print(f"wrote {path}")
    return 0


def _config_init(args) -> int:
    from trials.lab.config import LabConfigError, write_template

    try:
        path = write_template(args.path)
    except LabConfigError as e:
        print(f"dagrd config init: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}: set the robot host, serial ports, unit ids and limits, then run dagrd calibrate")
    return 0


def _capture(args) -> int:
    """One capture on any backend, written for a person to read part boxes from."""
    from pathlib import Path

    from drivers.interfaces import DeviceError

    from trials.episodes.capture_files import part_box_hint, write_capture
    from trials.episodes.executor import MotionLimits

    out = Path(args.out)
    owned = []
    try:
        if out.exists() and any(out.iterdir()):
            raise ValueError(f"--out: {out} is not empty; choose another directory")
        if args.recording:
            from drivers.realsense import RealSenseCamera

            if args.object_mesh:
                raise ValueError("--object-mesh: a recording already holds its scene")
            T, workspace = None, MotionLimits().workspace[:4]
            if args.config:  # the lab's camera registration and workspace
                from trials.lab.config import load_lab_config
                from trials.lab.real import load_calibrations, motion_limits

                lab = load_lab_config(args.config)
                T = load_calibrations(lab, ("camera",))["camera"].values["T_world_camera"]
                workspace = motion_limits(lab).workspace[:4]
            cameras = [RealSenseCamera(recording=r, T_world_camera=T) for r in args.recording]
            what = f"--backend real --config {args.config or 'lab.toml'} --object {args.object}"
        elif args.backend == "sim":
            from sim_twin.world import TwinWorld

            from trials.episodes.protocol import NOMINAL, TrialSpec, resolve_object

            if args.config:
                raise ValueError("--config: --backend sim needs no lab config")
            spec = TrialSpec(Path(args.object_mesh).stem if args.object_mesh else args.object, "da-grd-pi",
                             mesh=args.object_mesh, mesh_scale=args.mesh_scale)
            world = TwinWorld(resolve_object(spec), NOMINAL, seed=args.seed)
            cameras, workspace = world.cameras, MotionLimits().workspace[:4]
            what = f"--backend sim {'--object-mesh ' + args.object_mesh if args.object_mesh else '--object ' + args.object}"
        else:
            from trials.lab.real import build_devices

            if args.object_mesh:
                raise ValueError("--object-mesh: only --backend sim builds an object from a mesh")
            if args.backend == "real":
                from trials.lab.config import load_lab_config
                from trials.lab.real import motion_limits

                if not args.config:
                    raise ValueError("--config: --backend real needs the lab config")
                lab = load_lab_config(args.config)
                devices = build_devices(lab)
                cameras, workspace = devices.cameras, motion_limits(lab).workspace[:4]
                what = f"--backend real --config {args.config} --object {args.object}"
            else:
                import tempfile

                from trials.lab.virtual_backend import emulated_lab_check

                lab, devices, _ = emulated_lab_check(Path(tempfile.mkdtemp(prefix="dagrd-capture-")))
                owned.append(devices)
                cameras, workspace = devices.cameras, MotionLimits().workspace[:4]
                what = f"--backend emulated --object {args.object}"
        frames = []
        for cam in cameras:  # one at a time: librealsense plays only one recording at once
            with cam:
                frames.append(cam.capture())
        info = write_capture(frames, workspace, out, seed=args.seed)
        if args.record:
            from drivers.realsense import write_recording

            for k, f in enumerate(frames):
                write_recording(out / f"camera{k}.db3", [f], serial=f"camera{k}")
    except (ValueError, DeviceError) as e:
        print(f"dagrd capture: {e}", file=sys.stderr)
        return 2
    finally:
        for d in owned:
            d.close()
    for c in info["cameras"]:
        print(f"camera {c['camera']}: {c['size'][0]} x {c['size'][1]}, object seen in {c['object_pixels']} pixels, "
              f"box {c['object_box']}; overlay {out / ('camera%d-overlay.png' % c['camera'])}")
    print(f"{info['points']} segmented points; colour, depth, cloud.ply and capture.json in {out}")
    if args.record:
        replay = " ".join(f"--recording {out / ('camera%d.db3' % c['camera'])}" for c in info["cameras"])
        print(f"recorded as RealSense recordings; replay: dagrd capture {replay} --out DIR")
    print("read a part's box off the overlay (the grid is in pixels), then run:")
    print("  " + part_box_hint(info, f"{what} --out runs/NAME"))
    return 0


def _lab_emulate(args) -> int:
    import threading

    from trials.lab.virtual import serve

    if args.speedup <= 0:
        print("dagrd lab emulate: --speedup must be > 0", file=sys.stderr)
        return 2
    done = threading.Event()
    if args.exit_with_stdin:  # started by a trial: end with it
        threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    serve(args.object, args.out, seed=args.seed, speedup=args.speedup, address=args.address,
          echo=lambda line: print(line, flush=True), until=done)
    return 0


def _lab_check(args) -> int:
    import tempfile
    from pathlib import Path

    from trials.lab.config import LabConfigError, load_lab_config
    from trials.lab.check import run_lab_check, summary_line

    try:
        if args.backend == "real":
            if not args.config:
                raise ValueError("--config: the lab check needs the lab config (write one with `dagrd config init`)")
            if args.inject:
                raise ValueError("--inject: faults are injected only into --backend emulated")
            lab, devices, hooks = load_lab_config(args.config), None, None
        else:
            from trials.lab.virtual_backend import emulated_lab_check

            if args.config:
                raise ValueError("--config: --backend emulated writes its own lab.toml")
            out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="dagrd-labcheck-"))
            lab, devices, hooks = emulated_lab_check(out, args.inject)
        print(f"dagrd lab check: {lab.path}" + (" (nothing moves more than a few mm)" if not args.move else ""))
        lines = run_lab_check(lab, move=args.move, devices=devices, after_connect=hooks)
    except (ValueError, LabConfigError) as e:
        print(f"dagrd lab check: {e}", file=sys.stderr)
        return 2
    print(summary_line(lines))
    return 0 if all(c.ok for c in lines) else 1


def _bench(args) -> int:
    from pathlib import Path

    from sim_twin.lab_objects import LAB_OBJECT_NAMES, write_lab_objects

    from trials.episodes.bench import KNOWN_METHODS, KNOWN_OBJECTS, METHOD_GROUPS, parse_list, run_bench
    from trials.results.log import RunDirError
    from trials.episodes.protocol import TrialSpec
    from trials.results.report import summary_table, write_report

    try:
        if (err := out_error(args.out)) is not None:
            raise ValueError(err)
        known = LAB_OBJECT_NAMES if args.object_set == "lab" else KNOWN_OBJECTS
        objects = parse_list(args.objects, known, "--objects")
        methods = parse_list(args.methods, KNOWN_METHODS, "--methods", METHOD_GROUPS)
        r, rf, factors, cal = twin_options(args)
        base = TrialSpec(objects[0], methods[0], args.episodes, args.seed, args.perturbation, args.contact_model,
                         args.contact_position, realism=r, realism_file=rf, realism_factors=factors, calibration=cal)
        meshes = None
        if args.object_set == "lab":  # the meshes as a lab would bring them, kept with the run
            meshes = {p.stem: str(p) for p in write_lab_objects(Path(args.out) / "objects", objects)}
        records = run_bench(objects, methods, args.episodes, args.seed, args.workers, Path(args.out),
                            resume=args.resume, base=base, progress=not args.quiet, meshes=meshes,
                            engine=args.engine, address=args.address)
    except (ValueError, RunDirError) as e:
        print(f"dagrd bench: {e}", file=sys.stderr)
        return 2
    print(summary_table(write_report(Path(args.out), records)))
    return 0


def _objects(args) -> int:
    from pathlib import Path

    from sim_twin.lab_objects import lab_object, write_lab_objects

    for path in write_lab_objects(Path(args.out)):
        o = lab_object(path.stem)
        print(f"{str(path):40s} {o.kind:18s} {o.mass_kg:5.2f} kg  \"{o.instruction}\"")
    print(f"run one: dagrd trial --backend sim --object-mesh {Path(args.out) / 'bottle.stl'} --out runs/bottle")
    return 0


def _report(args) -> int:
    from pathlib import Path

    from trials.results.report import compare, compare_csv, compare_table, episode_figure, summary_table, write_report

    dirs = [Path(d) for d in args.dir]
    try:
        if len(dirs) == 1:
            summary = write_report(dirs[0])
            for spec in args.episode or ():
                obj, method, k = _parse_episode(spec)
                print(f"episode figure: {episode_figure(dirs[0], obj, method, k, strip=args.strip)}")
            print(summary_table(summary))
            if args.csv:
                compare_csv(compare(dirs), Path(args.csv))
                print(f"csv: {args.csv}")
            return 0
        if args.episode:
            raise ValueError("--episode: draw an episode from one run at a time")
        cmp = compare(dirs)
    except ValueError as e:
        print(f"dagrd report: {e}", file=sys.stderr)
        return 2
    print(compare_table(cmp), end="")
    if args.csv:
        compare_csv(cmp, Path(args.csv))
        print(f"csv: {args.csv}")
    return 0


def _parse_episode(text: str) -> tuple[str, str, int]:
    try:
        obj, method, k = text.rsplit(":", 2)
        return obj, method, int(k)
    except ValueError:
        raise ValueError(f"--episode: {text!r} is not OBJECT:METHOD:EPISODE") from None


def _add_run_options(p, perturbations=("random", "none")) -> None:
    p.add_argument("--seed", type=int, default=0, help="seeds the perturbations, the twin's noise and the planner")
    helps = {"random": "random: drawn from the seed, shown to the operator (real) or applied hidden (twin)",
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


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not v > 0 or math.isinf(v):
        raise argparse.ArgumentTypeError(f"{text} must be a positive number")
    return v


def _add_view_options(p, view_help: str) -> None:
    g = p.add_argument_group("the rerun view")
    g.add_argument("--view", action="store_true", help=view_help)
    g.add_argument("--view-save", metavar="FILE.rrd",
                   help="write the recording to this file instead (episodes appended as they end; open it with "
                        "`rerun FILE.rrd`)")
    g.add_argument("--view-serve", action="store_true",
                   help="serve the recording on localhost to a browser (prints the address)")


def _add_twin_options(p) -> None:
    g = p.add_argument_group("the twin's world (--backend sim)")
    g.add_argument("--realism", default="nominal", metavar="PROFILE",
                   help="nominal (exact shapes, clean sensors) or lab (the lab's frictions, masses, scan and camera "
                        "errors, FSR and FT imperfections, latency), drawn per (seed, episode); default: nominal")
    g.add_argument("--realism-file", metavar="TOML", help="a lab's own profile, in the form of sim_twin/profiles/lab.toml")
    g.add_argument("--realism-factors", metavar="LIST",
                   help="only these factors of the profile, comma-separated: object, shape, camera, fsr, ft, "
                        "gripper, latency, inertia (the sensitivity table runs each alone)")
    g.add_argument("--calibration", metavar="DIR",
                   help="a lab's calibration files (fsr-*.toml, ft-*.toml): the twin's FSR and FT300 take their "
                        "baselines and noise, the contact detector their thresholds")


class _Help(argparse.HelpFormatter):
    """Every option's help ends with its default, unless it has none or says it already."""

    def _get_help_string(self, action):
        h = action.help or ""
        nothing = action.default is None or action.default is False or action.default == argparse.SUPPRESS
        if "default" in h or nothing or not action.option_strings:
            return h
        return h + " (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """The parser of every command and subcommand (argparse makes subparsers of the parent's class)."""

    def __init__(self, *a, **kw):
        kw.setdefault("formatter_class", _Help)
        super().__init__(*a, **kw)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("dagrd")
    except PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="dagrd", description="DA-GRD lab stack: tactile grasp recovery.")
    ap.add_argument("--version", action="version", version=f"dagrd {_version()}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    demo = sub.add_parser("demo", help="run the recovery loop on a synthetic shape (geometric oracle, no physics)")
    demo.add_argument("--shape", default="hammer-t", choices=sorted(SHAPES), help="the synthetic shape")
    demo.add_argument("--method", default="da-grd-pi", choices=list(POLICIES), help="the recovery method")
    demo.add_argument("--episodes", type=int, default=5, help="how many episodes")
    demo.add_argument("--seed", type=int, default=0, help="seeds the perturbations and the planner")
    demo.add_argument("--contact-report", default="exact", choices=CONTACT_REPORTS,
                      help="what the oracle's sensor reports: the exact contact point or only the pad centre")
    demo.add_argument("--contact-model", default=PlannerConfig().belief.contact_model, choices=CONTACT_MODELS,
                      help="how the belief matches contacts: projected to xy (paper) or with heights")
    demo.add_argument("--json", action="store_true", help="one JSON object per episode instead of a table")
    demo.set_defaults(func=_demo)
    twin = sub.add_parser("twin-demo", help="in the MuJoCo twin: capture, hide a perturbation, one sweep and "
                                            "one grasp, and print what was sensed")
    twin.add_argument("--object", default="hammer", choices=OBJECT_NAMES, help="the twin object")
    twin.add_argument("--seed", type=int, default=0, help="seeds the perturbation and the twin's noise")
    twin.add_argument("--perturbation", default="random", choices=("random", "none"),
                      help="random: a hidden displacement drawn from the seed; none: the object is not moved")
    twin.add_argument("--contact-position", default="pad", choices=CONTACT_POSITIONS,
                      help="what a lateral contact reports: the pad centre (as the hardware) or the exact point")
    twin.add_argument("--viewer", action="store_true", help="open MuJoCo's passive viewer (needs a display)")
    twin.set_defaults(func=_twin_demo)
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
    trial.add_argument("--episodes", type=int, default=10, help="how many episodes")
    trial.add_argument("--config", metavar="lab.toml", help="the lab config (--backend real)")
    trial.add_argument("--dry-run", action="store_true",
                       help="real/emulated: print every arm and gripper motion instead of moving")
    trial.add_argument("--yes", action="store_true", help="real: start without asking to confirm the plan")
    trial.add_argument("--speedup", type=_positive, default=4.0,
                       help="emulated: the twin runs this many times faster than the wall clock (> 0)")
    trial.add_argument("--out", required=True, metavar="DIR",
                       help="the run directory: episodes.jsonl, memory/, recordings/ (lab), summary and plots")
    trial.add_argument("--viewer", action="store_true", help="watch each episode in MuJoCo's passive viewer "
                                                              "(needs a display)")
    _add_view_options(trial, "stream each episode to a rerun viewer: belief, probes, contacts, grasps, sensor "
                             "signals (spawns one, or uses the one running)")
    _add_run_options(trial, perturbations=("random", "none", "free"))
    _add_twin_options(trial)
    trial.set_defaults(func=_trial)
    cal = sub.add_parser("calibrate", help="calibrate contact thresholds, the gripper or the camera registration")
    cal.add_argument("kind", choices=("fsr", "ft", "gripper", "camera"), help="what to calibrate")
    cal.add_argument("--backend", default="sim", choices=("sim", "real"),
                     help="sim: the twin's rig; real: the lab's devices from --config")
    cal.add_argument("--config", metavar="lab.toml", help="the lab config (--backend real)")
    cal.add_argument("--out", metavar="PATH", help="the calibration file, or a directory for <kind>-<unit>.toml "
                                                   "(default: the lab's calibration dir; the current directory in sim)")
    cal.add_argument("--unit", help="sim: the unit id written in the file")
    cal.add_argument("--seed", type=int, default=0, help="sim: sensor noise seed")
    cal.set_defaults(func=_calibrate)
    config = sub.add_parser("config", help="lab config files")
    csub = config.add_subparsers(dest="config_cmd", required=True)
    init = csub.add_parser("init", help="write a commented lab.toml template")
    init.add_argument("path", nargs="?", default="lab.toml", help="where to write it")
    init.set_defaults(func=_config_init)
    cap = sub.add_parser("capture", help="capture the scene once and write images, depth, the segmented cloud and "
                                         "overlays to read --part-box boxes from")
    cap.add_argument("--backend", default="sim", choices=("sim", "emulated", "real"), help="default: sim")
    cap.add_argument("--object", default="hammer", metavar="NAME",
                     help="sim: the twin object to place (default: hammer); real: the label for the printed command")
    cap.add_argument("--object-mesh", metavar="PATH", help="sim: an STL/OBJ/PLY mesh to place instead")
    cap.add_argument("--mesh-scale", type=float, default=1.0, help="mesh units to metres (default: 1)")
    cap.add_argument("--config", metavar="lab.toml", help="real: the lab config")
    cap.add_argument("--seed", type=int, default=0, help="sim: camera noise seed (default: 0)")
    cap.add_argument("--recording", action="append", metavar="FILE",
                     help="replay a RealSense recording (.db3, or .bag from older SDKs) instead of a camera, "
                          "one per camera (repeatable); registration from --config, else FILE.json beside it")
    cap.add_argument("--record", action="store_true",
                     help="also write each camera's frames as a RealSense recording, OUT/cameraK.db3")
    cap.add_argument("--out", required=True, metavar="DIR", help="an empty or new directory")
    cap.set_defaults(func=_capture)
    objs = sub.add_parser("objects", help="write the lab-like mesh object set (STL + parts.toml each) to run "
                                          "with --object-mesh, and list it")
    objs.add_argument("--out", required=True, metavar="DIR", help="where the meshes and parts files go")
    objs.set_defaults(func=_objects)
    labp = sub.add_parser("lab", help="the lab's bring-up")
    lsub = labp.add_subparsers(dest="lab_cmd", required=True)
    check = lsub.add_parser("check", help="check every device of lab.toml in turn: a table of what was measured, "
                                          "pass/fail and a fix per line; exit 0 only if all pass")
    check.add_argument("--config", metavar="lab.toml", help="the lab config (--backend real)")
    check.add_argument("--backend", default="real", choices=("real", "emulated"),
                       help="real: the devices of --config; emulated: the byte-level emulators (default: real)")
    check.add_argument("--move", action="store_true",
                       help="also move the arm and the fingers 20 mm (default: 2 mm)")
    check.add_argument("--inject", choices=("missing-port", "silent-stream", "gripper-fault", "script-stopped"),
                       help="emulated: inject one fault, to see the line it fails (default: none)")
    check.add_argument("--out", metavar="DIR", help="emulated: where its lab.toml goes (default: a temporary dir)")
    check.set_defaults(func=_lab_check)
    emu = lsub.add_parser("emulate", help="the virtual lab: the whole lab in this process, every device on its wire "
                                          "(UR controller, gripper, FT300, FSRs, cameras as RealSense recordings) "
                                          "coupled to the twin; writes DIR/lab.toml and runs until Ctrl-C")
    emu.add_argument("--out", required=True, metavar="DIR", help="where lab.toml, calibration/ and captures/ go")
    emu.add_argument("--object", default="hammer", choices=OBJECT_NAMES, help="the twin object on the table "
                                                                              "(default: hammer)")
    emu.add_argument("--seed", type=int, default=0, help="the twin's noise and free perturbations (default: 0)")
    emu.add_argument("--speedup", type=float, default=4.0, help="simulated time per wall second (default: 4)")
    emu.add_argument("--address", help="the loopback address its devices listen on (default: a free 127.x.y.z)")
    emu.add_argument("--exit-with-stdin", action="store_true", help=argparse.SUPPRESS)
    emu.set_defaults(func=_lab_emulate)
    bench = sub.add_parser("bench", help="the paper's benchmark: objects x methods x episodes in the twin")
    bench.add_argument("--object-set", default="paper", choices=("paper", "lab"),
                       help="paper: the paper's ten twin objects; lab: the lab-like mesh set of "
                            "`dagrd objects`, written into DIR/objects (default: paper)")
    bench.add_argument("--objects", default="all", help="comma-separated names from the set (default: all)")
    bench.add_argument("--methods", default="all",
                       help="comma-separated methods; all: the five methods and the paper's two DA-GRD variants "
                            "(da-grd-pi-paper, da-grd-ps-paper); ablation: DA-GRD-PI with each of its additions "
                            "off in turn, and the paper variant (default: all)")
    bench.add_argument("--episodes", type=int, default=100, help="episodes per object and method")
    bench.add_argument("--workers", type=int, default=2,
                       help="local: worker processes; ray without --address: the CPUs of the local instance")
    bench.add_argument("--engine", default="local", choices=("local", "ray"),
                       help="local: worker processes on this machine; ray: Ray tasks, one CPU each (pip install "
                            "'.[ray]')")
    bench.add_argument("--address", metavar="auto|HOST:PORT",
                       help="--engine ray: the cluster to run on (auto: the one `ray start` made here); "
                            "without it a local instance is started")
    bench.add_argument("--out", required=True, metavar="DIR",
                       help="the run directory: episodes.jsonl, memory/, summary.json, tables.md, results.png")
    _add_run_options(bench)
    _add_twin_options(bench)
    bench.set_defaults(func=_bench)
    report = sub.add_parser("report", help="regenerate summary.json, tables.md and plots from a run's logs; "
                                           "several runs: compare them side by side")
    report.add_argument("dir", metavar="DIR", nargs="+",
                        help="a run directory; with several, a table of the same cells side by side and paired "
                             "differences against the first")
    report.add_argument("--episode", action="append", metavar="OBJECT:METHOD:K",
                        help="also draw that episode: particles, probes, contacts, committed grasp (repeatable)")
    report.add_argument("--strip", action="store_true", help="with --episode: add a strip of every step's belief")
    report.add_argument("--csv", metavar="FILE", help="also write the table as CSV, one line per cell and run")
    report.set_defaults(func=_report)
    view = sub.add_parser("view", help="replay a logged episode into rerun: belief at every step, probes, "
                                       "contacts, grasps, and on the robot every recorded sensor sample")
    view.add_argument("dir", metavar="DIR", help="a trial or bench run directory")
    view.add_argument("--episode", required=True, metavar="OBJECT:METHOD:K", help="the episode to replay")
    _add_view_options(view, "open a viewer (the default without --view-save or --view-serve)")
    view.set_defaults(func=_view)
    return ap


def _sigterm_as_interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    """Ctrl-C and SIGTERM end a command the same way: whatever moves is stopped by the code it
    interrupts, one line says what happened and how to go on, exit status 130, no traceback."""
    import signal
    import threading

    from trials.episodes.protocol import TrialInterrupted

    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    if getattr(args, "episodes", 1) < 1:
        ap.error("--episodes: must be at least 1")
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    try:
        return args.func(args)
    except TrialInterrupted as e:
        print(f"dagrd {args.command}: {e}", file=sys.stderr)
    except KeyboardInterrupt:
        print(f"dagrd {args.command}: interrupted", file=sys.stderr)
    return 130


if __name__ == "__main__":
    sys.exit(main())
