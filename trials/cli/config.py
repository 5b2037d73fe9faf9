"""``dagrd config init``: a commented lab.toml template."""

from __future__ import annotations


def run_config_init_command(args) -> int:
    from trials.lab.config import write_template

    path = write_template(args.path)
    print(f"wrote {path}: set the robot host, serial ports, unit ids and limits, then run dagrd calibrate")
    return 0


def add_parser(sub) -> None:
    config = sub.add_parser("config", help="lab config files")
    csub = config.add_subparsers(dest="config_cmd", required=True)
    init = csub.add_parser("init", help="write a commented lab.toml template")
    init.add_argument("path", nargs="?", default="lab.toml", help="where to write it")
    init.set_defaults(func=run_config_init_command)
