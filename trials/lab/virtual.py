"""The virtual lab: the whole lab in a process of its own (``dagrd lab emulate``), every device
on its wire, all coupled to the twin's physics, and a ``lab.toml`` that points at them.

* the arm: the UR controller emulator (RTDE 30004, dashboard 29999, script port 30003, its
  control channel 30200) on a loopback address of the lab's own, and the URCap gripper socket on
  63352 there, as on the robot;
* the gripper (Modbus RTU), the FT300 (stream mode) and the FSR Arduino on pseudo-terminals;
* the cameras, the one device without a wire: each capture is rendered here and handed over as
  a RealSense recording, which the trial's RealSense driver plays back as ``dagrd capture
  --recording`` does;
* the operator's hands and eyes: placing and moving the object, judging the lift (the object's
  height, as a person watching would), pressing a pad or the tool when a calibration asks (as
  the sensor's signal, not the physics), and faults injected while it runs, through the lab's
  channel (TCP 30201, JSON lines).

The trial process runs the real backend's code against it unchanged (``dagrd trial --backend
real --config DIR/lab.toml``); ``--backend emulated`` starts one for its run. When the lab
closes, the controller's event log is left beside lab.toml (``controller-events.jsonl``).
"""

from __future__ import annotations

import json
import socketserver
import threading
from pathlib import Path

import numpy as np

from drivers.emulated.robotiq import URCapGripperServer
from drivers.emulated.ur_servers import unused_loopback
from drivers.realsense import write_recording
from sim_twin.lab_peers import EmulatedLab, TwinGripperPlant
from sim_twin.world import TwinConfig, TwinWorld, sample_perturbation

from trials.episodes.capture import twin_part_regions
from trials.lab.virtual_backend import write_emulated_lab
from trials.results.evaluate import LIFT_RISE_M
from trials.episodes.spec import NOMINAL, TrialSpec, twin_object
from drivers.errors import InputError

LAB_PORT, URCAP_GRIPPER_PORT = 30201, 63352
FAULTS = ("fsr-silent", "ft300-silent", "gripper-fault", "fsr-port-gone")
CONTROLLER_EVENTS = "controller-events.jsonl"  # beside lab.toml, written when the lab closes


class VirtualLab:
    """The twin with ``object_name`` on its table behind every device; ``directory`` gets
    ``lab.toml``, the calibration files and each capture's recordings. ``close()`` ends it all."""

    def __init__(self, object_name: str, directory, *, seed: int = 0, speedup: float = 4.0,
                 address: str | None = None):
        self.directory = Path(directory)
        self.object_name = object_name
        self.obj = twin_object(TrialSpec(object_name, "da-grd-pi", 1))
        self.world = TwinWorld(self.obj, NOMINAL, TwinConfig(), seed=seed)
        self.lab = EmulatedLab(self.world, speedup=speedup, host=address or unused_loopback())
        self.address = self.lab.host
        for cam in self.world.cameras:
            cam.connect()
        self.urcap = URCapGripperServer(TwinGripperPlant(self.lab), host=self.address, port=URCAP_GRIPPER_PORT)
        self._rng = np.random.default_rng([seed, 77])
        self._free = (0.0, 0.0, 0.0)
        self._captures = 0
        self.heights: list[float] = []
        self.world.sim.every(0.05, lambda: self.heights.append(self.world.evaluator.object_height()))
        self.server = _Server((self.address, LAB_PORT), _Session, self)
        self._thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.05},
                                        daemon=True, name="virtual lab channel")
        self._thread.start()
        self.config = write_emulated_lab(self.lab, self.directory, virtual_lab=f"{self.address}:{LAB_PORT}")

    # ----- the operator's hands and eyes ---------------------------------------------------------
    def place(self) -> dict:
        self.lab.do(self.world.reset_object)
        self.heights = []
        return {}

    def perturb(self, d, pivot) -> dict:
        self.lab.do(self.world.perturb, *d, pivot_xy=tuple(pivot))
        return {}

    def free_perturbation(self) -> dict:
        self._free = sample_perturbation(self._rng)
        o = self.world.evaluator.object_pose()
        self.lab.do(self.world.perturb, *self._free, pivot_xy=o[:2])
        return {}

    def measure_perturbation(self) -> dict:
        return {"d": list(self._free)}

    def judge_lift(self) -> dict:
        rise = max(self.heights) - self.world.rest_height if self.heights else 0.0
        return {"lifted": bool(rise >= LIFT_RISE_M), "rise_m": float(rise)}

    # ----- the cameras ----------------------------------------------------------------------------
    def capture(self, camera: int) -> dict:
        """Render camera ``camera`` and write it as a RealSense recording; returns its path."""
        cams = self.world.cameras
        if not 0 <= camera < len(cams):
            raise InputError(f"camera {camera}: the virtual lab has cameras 0..{len(cams) - 1}")
        frame = self.lab.do(cams[camera].capture)
        self._captures += 1
        path = self.directory / "captures" / f"{self._captures:05d}-camera{camera}.db3"
        path.parent.mkdir(parents=True, exist_ok=True)
        # Three copies of the frame: the player pairs depth and colour by timestamp, and one
        # lone pair was not always handed out on a loaded machine.
        write_recording(path, [frame], serial=f"virtual-camera{camera}", repeat=3)
        return {"recording": str(path)}

    def part_box(self, part: str, camera: int = 0) -> dict:
        """Where ``part`` lies in camera ``camera``'s image, as a person would draw it: the pixel
        box of the object's own pixels (its geoms' rays, without the depth noise) that fall in the
        part at the object's pose now. (Taken from a capture's points inside the part's box at the
        nominal pose, it held whatever lay there: after the first-week page's trials, 5 to 7
        pixels off the box at the start.)"""
        cams = self.world.cameras
        if not 0 <= camera < len(cams):
            raise InputError(f"camera {camera}: the virtual lab has cameras 0..{len(cams) - 1}")
        cam = cams[camera]
        (geom, dist), pose = self.lab.do(lambda: (cam.cast(), self.world.evaluator.object_pose()))  # one instant
        regions = {r.name: r for r in twin_part_regions(self.obj, pose, self.world.sim.cfg.table_z)}
        if part not in regions:
            raise InputError(f"part {part!r}: the {self.object_name} has {', '.join(regions)}")
        mine = np.flatnonzero(np.isin(geom, self.world.object_geoms) & (dist > 0))
        points = cam.T[:3, 3] + cam.rays[mine] * dist[mine, None]
        pixels = mine[regions[part].contains(points)]
        if not len(pixels):
            raise InputError(f"part {part!r} is not seen by camera {camera}")
        v, u = np.divmod(pixels, cam.spec.width)
        return {"box": [int(u.min()), int(v.min()), int(u.max()), int(v.max())], "camera": camera}

    # ----- faults ---------------------------------------------------------------------------------
    def inject(self, fault: str) -> dict:
        if fault == "fsr-silent":
            self.lab.fsr.silent = True
        elif fault == "ft300-silent":
            self.lab.ft300.silent = True
        elif fault == "gripper-fault":
            self.lab.gripper.plant.fault = 0x0E
        elif fault == "fsr-port-gone":
            self.lab.fsr.close()
        else:
            raise InputError(f"fault {fault!r}: one of {', '.join(FAULTS)} (the arm's faults go to the controller's "
                             "channel on port 30200)")
        return {}

    def state(self) -> dict:
        o = self.world.evaluator.object_pose()
        return {"address": self.address, "object": self.object_name, "lab_toml": str(self.config.path),
                "cameras": len(self.world.cameras), "object_pose": [float(v) for v in o]}

    def handle(self, req: dict) -> dict:
        op = req.get("op")
        ops = {"place": lambda: self.place(), "perturb": lambda: self.perturb(req["d"], req["pivot"]),
               "free_perturbation": self.free_perturbation, "measure_perturbation": self.measure_perturbation,
               "judge_lift": self.judge_lift, "capture": lambda: self.capture(int(req.get("camera", 0))),
               "part_box": lambda: self.part_box(req["part"], int(req.get("camera", 0))),
               "inject": lambda: self.inject(req["fault"]), "state": self.state,
               "press": lambda: self.lab.press(req["sensor"], int(req.get("channel", 0)),
                                               float(req.get("amplitude", 400.0 if req["sensor"] == "fsr" else 15.0)),
                                               float(req.get("seconds", 1.5))) or {}}
        if op not in ops:
            raise InputError(f"unknown op {op!r} (one of {', '.join(ops)})")
        return ops[op]()

    def close(self) -> None:
        """Stop it all, and leave the controller's event log (script starts and ends, the
        watchdog, stops, the emulator's own pauses) in ``controller-events.jsonl``: the one
        account of why a control script ended that the driver's side cannot give."""
        self.server.shutdown()
        self.server.server_close()
        self.urcap.close()
        self.lab.close()
        with self.lab.robot.controller.lock:
            events = list(self.lab.robot.controller.events)
        with open(self.directory / CONTROLLER_EVENTS, "w") as f:
            for e in events:
                f.write(json.dumps({"t": e.t, "what": e.what, **e.detail}, default=str) + "\n")


class _Server(socketserver.ThreadingTCPServer):
    allow_reuse_address = True
    daemon_threads = True

    def __init__(self, address, handler, lab: VirtualLab):
        self.lab = lab
        super().__init__(address, handler)


class _Session(socketserver.StreamRequestHandler):
    def handle(self):
        for raw in self.rfile:
            try:
                reply = {"ok": True, **self.server.lab.handle(json.loads(raw))}
            except Exception as e:  # answered, so that the channel outlives a bad request
                reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
            self.wfile.write((json.dumps(reply) + "\n").encode())


def serve(object_name: str, directory, *, seed: int = 0, speedup: float = 4.0, address: str | None = None,
          echo=print, until=None) -> None:
    """``dagrd lab emulate``: run a virtual lab until ``until`` (an Event) is set or Ctrl-C."""
    lab = VirtualLab(object_name, directory, seed=seed, speedup=speedup, address=address)
    try:
        echo(json.dumps({"ready": True, **lab.state()}))
        echo(f"virtual lab on {lab.address}: {lab.config.path}; run against it: dagrd trial --backend real "
             f"--config {lab.config.path} --object {object_name} --part-box PART:0:U0,V0,U1,V1 "
             f"(dagrd capture --backend real --config {lab.config.path} draws the cameras' views); Ctrl-C stops")
        done = until or threading.Event()
        while not done.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        lab.close()

