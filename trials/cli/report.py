"""``dagrd report``: summary, tables and plots from a run's logs, or runs compared side by side."""

from __future__ import annotations

from pathlib import Path

from drivers.errors import InputError

from trials.cli.common import parse_episode


def run_report_command(args) -> int:
    from trials.results.figures import episode_figure
    from trials.results.report import compare, compare_csv, compare_table, summary_table, write_report

    dirs = [Path(d) for d in args.dir]
    if len(dirs) == 1:
        summary = write_report(dirs[0])
        for text in args.episode or ():
            obj, method, k = parse_episode(text)
            print(f"episode figure: {episode_figure(dirs[0], obj, method, k, strip=args.strip)}")
        print(summary_table(summary))
        if args.csv:
            compare_csv(compare(dirs, mix_dry_runs=args.mix_dry_runs), Path(args.csv))
            print(f"csv: {args.csv}")
        return 0
    if args.episode:
        raise InputError("--episode: draw an episode from one run at a time")
    cmp = compare(dirs, mix_dry_runs=args.mix_dry_runs)
    print(compare_table(cmp), end="")
    if args.csv:
        compare_csv(cmp, Path(args.csv))
        print(f"csv: {args.csv}")
    return 0


def add_parser(sub) -> None:
    report = sub.add_parser("report", help="regenerate summary.json, tables.md and plots from a run's logs; "
                                           "several runs: compare them side by side")
    report.add_argument("dir", metavar="DIR", nargs="+",
                        help="a run directory; with several, a table of the same cells side by side and paired "
                             "differences against the first")
    report.add_argument("--episode", action="append", metavar="OBJECT:METHOD:K",
                        help="also draw that episode: particles, probes, contacts, committed grasp (repeatable)")
    report.add_argument("--strip", action="store_true", help="with --episode: add a strip of every step's belief")
    report.add_argument("--mix-dry-runs", action="store_true",
                        help="compare a dry run (nothing moved) with runs that moved; refused without this")
    report.add_argument("--csv", metavar="FILE", help="also write the table as CSV, one line per cell and run")
    report.set_defaults(func=run_report_command)
