"""``dagrd view``: a logged episode replayed into rerun."""

from __future__ import annotations

from pathlib import Path

from trials.cli.common import add_view_options, parse_episode, view_sinks


def run_view_command(args) -> int:
    from trials.view.episode import replay

    if not (args.view_save or args.view_serve):
        args.view = True  # no file, no server: a viewer
    obj, method, k = parse_episode(args.episode)
    sinks = view_sinks(args)
    rec = replay(Path(args.dir), obj, method, k, sinks)
    where = f"written to {args.view_save} (open it with `rerun {args.view_save}`)" if args.view_save else "sent"
    print(f"{obj}:{method}:{k} ({rec['outcome']}, {len(rec['steps'])} steps) {where}")
    sinks.hold()
    return 0


def add_parser(sub) -> None:
    view = sub.add_parser("view", help="replay a logged episode into rerun: belief at every step, probes, "
                                       "contacts, grasps, and on the robot every recorded sensor sample")
    view.add_argument("dir", metavar="DIR", help="a trial or bench run directory")
    view.add_argument("--episode", required=True, metavar="OBJECT:METHOD:K", help="the episode to replay")
    add_view_options(view, "open a viewer (the default without --view-save or --view-serve)")
    view.set_defaults(func=run_view_command)
