"""``dagrd bench``: the paper's benchmark, objects x methods x episodes in the twin."""

from __future__ import annotations

from pathlib import Path

from trials.cli.common import add_run_options, add_twin_options, check_out, positive_int, twin_options


def run_bench_command(args) -> int:
    from sim_twin.lab_objects import LAB_OBJECT_NAMES, write_lab_objects

    from trials.episodes.bench import KNOWN_METHODS, KNOWN_OBJECTS, METHOD_GROUPS, parse_list, run_bench
    from trials.episodes.spec import TrialSpec
    from trials.results.report import summary_table, write_report

    check_out(args.out)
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
    print(summary_table(write_report(Path(args.out), records)))
    return 0


def add_parser(sub) -> None:
    bench = sub.add_parser("bench", help="the paper's benchmark: objects x methods x episodes in the twin")
    bench.add_argument("--object-set", default="paper", choices=("paper", "lab"),
                       help="paper: the paper's ten twin objects; lab: the lab-like mesh set of "
                            "`dagrd objects`, written into DIR/objects (default: paper)")
    bench.add_argument("--objects", default="all", help="comma-separated names from the set (default: all)")
    bench.add_argument("--methods", default="all",
                       help="comma-separated methods; all: the five methods and the paper's two DA-GRD variants "
                            "(da-grd-pi-paper, da-grd-ps-paper); ablation: DA-GRD-PI with each of its additions "
                            "off in turn, and the paper variant; groups and names combine, each method "
                            "once (all,ablation) (default: all)")
    bench.add_argument("--episodes", type=positive_int, default=100, help="episodes per object and method")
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
    add_run_options(bench)
    add_twin_options(bench)
    bench.set_defaults(func=run_bench_command)
