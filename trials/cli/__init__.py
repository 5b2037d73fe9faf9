"""The ``dagrd`` command line: one module per command, each parser beside its handler.

Every error a command reports as one line is a ``drivers.errors.DagrdError``, caught here once.
"""

from __future__ import annotations

import sys

from drivers.errors import DagrdError

from trials.cli import bench, calibrate, capture, config, demo, lab, objects, report, trial, view
from trials.cli.common import Parser

COMMANDS = (demo, trial, calibrate, config, capture, objects, lab, bench, report, view)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("dagrd")
    except PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"


def build_parser() -> Parser:
    ap = Parser(prog="dagrd", description="DA-GRD lab stack: tactile grasp recovery.")
    ap.add_argument("--version", action="version", version=f"dagrd {_version()}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for module in COMMANDS:
        getattr(module, "add_parsers", getattr(module, "add_parser", None))(sub)
    return ap


def _sigterm_as_interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    """Ctrl-C and SIGTERM end a command the same way: whatever moves is stopped by the code it
    interrupts, one line says what happened and how to go on, exit status 130, no traceback.
    SIGINT is taken even where the shell that started this ignored it (a background job: bash
    ignores SIGINT for those, and Python then installs no handler): a deliberate ``kill -INT``
    must stop the arm as Ctrl-C does."""
    import signal
    import threading

    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return args.func(args)
    except DagrdError as e:
        print(f"dagrd {args.command}: {e}", file=sys.stderr)
        return e.exit_status
    except KeyboardInterrupt:
        print(f"dagrd {args.command}: interrupted", file=sys.stderr)
        return 130
