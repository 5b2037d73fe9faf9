"""``dagrd calibrate``: contact thresholds, the gripper, or the camera registration."""

from __future__ import annotations

from drivers.errors import InputError

from trials.cli.common import check_out


def run_calibrate_command(args) -> int:
    from trials.lab.calibrate import calibrate_real, calibrate_sim
    from trials.lab.config import load_lab_config

    if args.out:
        check_out(args.out, file_ok=True)
    if args.backend == "sim":
        if args.config:
            raise InputError("--config: --backend sim calibrates the twin's rig and needs no lab config")
        path, report = calibrate_sim(args.kind, args.out or ".", unit=args.unit, seed=args.seed)
    else:
        if not args.config:
            raise InputError("--config: --backend real needs the lab config (write one with `dagrd config init`)")
        if args.unit:
            raise InputError("--unit: on the robot the unit id comes from lab.toml")
        lab = load_lab_config(args.config)
        path, report = calibrate_real(args.kind, lab, args.out or lab.calibration_dir)
    for line in report.lines:
        print(line)
    print(f"wrote {path}")
    return 0


def add_parser(sub) -> None:
    cal = sub.add_parser("calibrate", help="calibrate contact thresholds, the gripper or the camera registration")
    cal.add_argument("kind", choices=("fsr", "ft", "gripper", "camera"), help="what to calibrate")
    cal.add_argument("--backend", default="sim", choices=("sim", "real"),
                     help="sim: the twin's rig; real: the lab's devices from --config")
    cal.add_argument("--config", metavar="lab.toml", help="the lab config (--backend real)")
    cal.add_argument("--out", metavar="PATH", help="the calibration file, or a directory for <kind>-<unit>.toml "
                                                   "(default: the lab's calibration dir; the current directory in sim)")
    cal.add_argument("--unit", help="sim: the unit id written in the file")
    cal.add_argument("--seed", type=int, default=0, help="sim: sensor noise seed")
    cal.set_defaults(func=run_calibrate_command)
