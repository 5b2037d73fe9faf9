"""``dagrd capture``: one capture on any backend, written for a person to read part boxes from."""

from __future__ import annotations

from pathlib import Path

from drivers.errors import InputError

from trials.cli.common import check_out
from trials.limits import MotionLimits


def _recorded_cameras(args):
    """--recording FILE...: RealSense recordings, registered from --config (else FILE.json)."""
    from drivers.realsense import RealSenseCamera

    if args.object_mesh:
        raise InputError("--object-mesh: a recording already holds its scene")
    T, workspace = None, MotionLimits().workspace[:4]
    if args.config:  # the lab's camera registration and workspace
        from trials.lab.config import load_lab_config
        from trials.lab.devices import load_calibrations

        lab = load_lab_config(args.config)
        T = load_calibrations(lab, ("camera",))["camera"].values["T_world_camera"]
        workspace = lab.motion_limits().workspace[:4]
    cameras = [RealSenseCamera(recording=r, T_world_camera=T) for r in args.recording]
    return cameras, workspace, f"--backend real --config {args.config or 'lab.toml'} --object {args.object}", []


def _twin_object(args):
    """The twin object --object or --object-mesh names (a mesh is named by its stem)."""
    from trials.episodes.spec import TrialSpec, twin_object

    name = Path(args.object_mesh).stem if args.object_mesh else args.object
    return twin_object(TrialSpec(name, "da-grd-pi", mesh=args.object_mesh, mesh_scale=args.mesh_scale))


def _twin_cameras(args):
    from sim_twin.world import TwinWorld

    from trials.episodes.spec import NOMINAL

    if args.config:
        raise InputError("--config: --backend sim needs no lab config")
    world = TwinWorld(_twin_object(args), NOMINAL, seed=args.seed)
    what = f"--backend sim {'--object-mesh ' + args.object_mesh if args.object_mesh else '--object ' + args.object}"
    return world.cameras, MotionLimits().workspace[:4], what, []


def _lab_cameras(args):
    if args.object_mesh:
        raise InputError("--object-mesh: only --backend sim builds an object from a mesh")
    if args.backend == "real":
        from trials.lab.config import load_lab_config
        from trials.lab.devices import build_devices

        if not args.config:
            raise InputError("--config: --backend real needs the lab config")
        lab = load_lab_config(args.config)
        devices = build_devices(lab)
        return (devices.cameras, lab.motion_limits().workspace[:4],
                f"--backend real --config {args.config} --object {args.object}", [devices])
    import tempfile

    from trials.lab.virtual_backend import emulated_lab_check

    lab, devices, _ = emulated_lab_check(Path(tempfile.mkdtemp(prefix="dagrd-capture-")))
    return devices.cameras, MotionLimits().workspace[:4], f"--backend emulated --object {args.object}", [devices]


def run_capture_command(args) -> int:
    from trials.episodes.capture_files import best_camera, part_box_hint, write_capture

    out = Path(args.out)
    check_out(out, wanted="new or empty")
    if out.exists() and any(out.iterdir()):
        raise InputError(f"--out: {out} is not empty; choose another directory")
    pick = _recorded_cameras if args.recording else _twin_cameras if args.backend == "sim" else _lab_cameras
    cameras, workspace, what, owned = pick(args)
    try:
        frames = []
        for cam in cameras:  # one at a time: librealsense plays only one recording at once
            with cam:
                frames.append(cam.capture())
        info = write_capture(frames, workspace, out, seed=args.seed)
        if args.record:
            from drivers.realsense import write_recording

            for k, f in enumerate(frames):
                write_recording(out / f"camera{k}.db3", [f], serial=f"camera{k}")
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
    part = _part_name(args)
    cam = best_camera(info)["camera"]
    print(f"the trial, as it runs; the box is the whole object's in camera {cam}: for a tighter one, read the "
          f"{part}'s box off {out / ('camera%d-overlay.png' % cam)} (the grid is in pixels) and put it in its place:")
    print("  " + part_box_hint(info, f"{what} --out runs/NAME", part))
    return 0


def _part_name(args) -> str:
    """The part a box would be named for: --part, else the one the twin object's instruction
    names, else ``body`` (a label on the robot: its instruction comes from the box's name)."""
    if args.part:
        return args.part
    if args.backend in ("sim", "emulated") and not args.recording:
        from dagrd.grounding import match_part

        obj = _twin_object(args)
        return match_part(obj.instruction, list(obj.part_names))
    return "body"


def add_parser(sub) -> None:
    cap = sub.add_parser("capture", help="capture the scene once and write images, depth, the segmented cloud and "
                                         "overlays to read --part-box boxes from")
    cap.add_argument("--backend", default="sim", choices=("sim", "emulated", "real"), help="default: sim")
    cap.add_argument("--object", default="hammer", metavar="NAME",
                     help="sim: the twin object to place (default: hammer); real: the label for the printed command")
    cap.add_argument("--object-mesh", metavar="PATH", help="sim: an STL/OBJ/PLY mesh to place instead")
    cap.add_argument("--mesh-scale", type=float, default=1.0, help="mesh units to metres (default: 1)")
    cap.add_argument("--config", metavar="lab.toml", help="real: the lab config")
    cap.add_argument("--part", metavar="NAME",
                     help="the part the trial will grasp by, the name of the printed --part-box (default: the part "
                          "the twin object's instruction names; body for a label on the robot)")
    cap.add_argument("--seed", type=int, default=0, help="sim: camera noise seed (default: 0)")
    cap.add_argument("--recording", action="append", metavar="FILE",
                     help="replay a RealSense recording (.db3, or .bag from older SDKs) instead of a camera, "
                          "one per camera (repeatable); registration from --config, else FILE.json beside it")
    cap.add_argument("--record", action="store_true",
                     help="also write each camera's frames as a RealSense recording, OUT/cameraK.db3")
    cap.add_argument("--out", required=True, metavar="DIR", help="an empty or new directory")
    cap.set_defaults(func=run_capture_command)
