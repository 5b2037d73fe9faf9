"""``dagrd objects``: the lab-like mesh object set, written to run with --object-mesh."""

from __future__ import annotations

from pathlib import Path


def run_objects_command(args) -> int:
    from sim_twin.lab_objects import lab_object, write_lab_objects

    for path in write_lab_objects(Path(args.out)):
        o = lab_object(path.stem)
        print(f"{str(path):40s} {o.kind:18s} {o.mass_kg:5.2f} kg  \"{o.instruction}\"")
    print(f"run one: dagrd trial --backend sim --object-mesh {Path(args.out) / 'bottle.stl'} --out runs/bottle")
    return 0


def add_parser(sub) -> None:
    objs = sub.add_parser("objects", help="write the lab-like mesh object set (STL + parts.toml each) to run "
                                          "with --object-mesh, and list it")
    objs.add_argument("--out", required=True, metavar="DIR", help="where the meshes and parts files go")
    objs.set_defaults(func=run_objects_command)
