"""``dagrd calibrate``: contact thresholds, the gripper, or the camera registration."""

from __future__ import annotations

from drivers.errors import InputError

from trials.cli.common import check_out, positive, positive_int

PROCEDURE = ("rest_s", "presses", "validate_rest_s", "validate_presses")  # the contact procedures' lengths


def run_calibrate_command(args) -> int:
    from trials.lab.calibrate import calibrate_real, calibrate_sim
    from trials.lab.config import load_lab_config

    if args.out:
        check_out(args.out, file_ok=True)
    procedure = {k: getattr(args, k) for k in PROCEDURE if getattr(args, k) is not None}
    if procedure and args.kind not in ("fsr", "ft"):
        raise InputError(f"--{next(iter(procedure)).replace('_', '-')}: only the contact calibrations (fsr, ft) "
                         "record rests and presses")
    if args.kind == "ft" and "presses" in procedure:
        raise InputError("--presses: the wrist's trigger comes from its rest noise; only --validate-presses apply to ft")
    if args.backend == "sim":
        unit = args.unit
        if args.config:  # the twin's rig, its file named as the lab will look for it
            from trials.lab.devices import CALIBRATION_SECTION

            if args.unit:
                raise InputError("--unit: with --config the unit id comes from lab.toml; give one or the other")
            unit = getattr(load_lab_config(args.config), CALIBRATION_SECTION[args.kind]).unit
        path, report = calibrate_sim(args.kind, args.out or ".", unit=unit, seed=args.seed, procedure=procedure)
    else:
        if not args.config:
            raise InputError("--config: --backend real needs the lab config (write one with `dagrd config init`)")
        if args.unit:
            raise InputError("--unit: on the robot the unit id comes from lab.toml")
        lab = load_lab_config(args.config)
        path, report = calibrate_real(args.kind, lab, args.out or lab.calibration_dir, procedure=procedure)
    for line in report.lines:
        print(line)
    print(f"wrote {path}")
    return 0


def add_parser(sub) -> None:
    cal = sub.add_parser("calibrate", help="calibrate contact thresholds, the gripper or the camera registration")
    cal.add_argument("kind", choices=("fsr", "ft", "gripper", "camera"), help="what to calibrate")
    cal.add_argument("--backend", default="sim", choices=("sim", "real"),
                     help="sim: the twin's rig; real: the lab's devices from --config")
    cal.add_argument("--config", metavar="lab.toml",
                     help="the lab config (--backend real); with sim, the file takes the unit id lab.toml names")
    cal.add_argument("--out", metavar="PATH", help="the calibration file, or a directory for <kind>-<unit>.toml "
                                                   "(default: the lab's calibration dir; the current directory in sim)")
    cal.add_argument("--unit", help="sim: the unit id written in the file (default: the twin's own, such as "
                                    "twin-fsr; lab.toml's with --config)")
    cal.add_argument("--seed", type=int, default=0, help="sim: sensor noise seed")
    cal.add_argument("--rest-s", type=positive, help="fsr, ft: seconds recorded at rest for the noise (default: 3)")
    cal.add_argument("--presses", type=positive_int, help="fsr: presses per pad for the trigger (default: 3)")
    cal.add_argument("--validate-rest-s", type=positive,
                     help="fsr, ft: seconds at rest in the validation, which must trigger nothing (default: 5)")
    cal.add_argument("--validate-presses", type=positive_int,
                     help="fsr, ft: presses in the validation, each of which must trigger (default: 2)")
    cal.set_defaults(func=run_calibrate_command)
