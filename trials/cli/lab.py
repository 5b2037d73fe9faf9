"""``dagrd lab check`` (the bring-up: every device of lab.toml in turn) and ``dagrd lab emulate``
(the virtual lab)."""

from __future__ import annotations

import argparse
import sys

from drivers.errors import InputError
from sim_twin.objects import OBJECT_NAMES

from trials.cli.common import positive


def run_lab_check_command(args) -> int:
    import tempfile
    from pathlib import Path

    from trials.lab.check import run_lab_check, summary_line
    from trials.lab.config import load_lab_config

    if args.backend == "real":
        if not args.config:
            raise InputError("--config: the lab check needs the lab config (write one with `dagrd config init`)")
        if args.inject:
            raise InputError("--inject: faults are injected only into --backend emulated")
        lab, devices, hooks = load_lab_config(args.config), None, None
    else:
        from trials.lab.virtual_backend import emulated_lab_check

        if args.config:
            raise InputError("--config: --backend emulated writes its own lab.toml")
        out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="dagrd-labcheck-"))
        lab, devices, hooks = emulated_lab_check(out, args.inject)
    print(f"dagrd lab check: {lab.path}" + (" (nothing moves more than a few mm)" if not args.move else ""))
    lines = run_lab_check(lab, move=args.move, devices=devices, after_connect=hooks)
    print(summary_line(lines))
    return 0 if all(c.ok for c in lines) else 1


def run_lab_emulate_command(args) -> int:
    import threading

    from trials.lab.virtual import serve

    done = threading.Event()
    if args.exit_with_stdin:  # started by a trial: end with it
        threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    serve(args.object, args.out, seed=args.seed, speedup=args.speedup, address=args.address,
          echo=lambda line: print(line, flush=True), until=done)
    return 0


def add_parser(sub) -> None:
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
    check.set_defaults(func=run_lab_check_command)
    emu = lsub.add_parser("emulate", help="the virtual lab: the whole lab in this process, every device on its wire "
                                          "(UR controller, gripper, FT300, FSRs, cameras as RealSense recordings) "
                                          "coupled to the twin; writes DIR/lab.toml and runs until Ctrl-C")
    emu.add_argument("--out", required=True, metavar="DIR", help="where lab.toml, calibration/ and captures/ go")
    emu.add_argument("--object", default="hammer", choices=OBJECT_NAMES, help="the twin object on the table "
                                                                              "(default: hammer)")
    emu.add_argument("--seed", type=int, default=0, help="the twin's noise and free perturbations (default: 0)")
    emu.add_argument("--speedup", type=positive, default=4.0, help="simulated time per wall second (> 0; default: 4)")
    emu.add_argument("--address", help="the loopback address its devices listen on (default: a free 127.x.y.z)")
    emu.add_argument("--exit-with-stdin", action="store_true", help=argparse.SUPPRESS)
    emu.set_defaults(func=run_lab_emulate_command)
