"""What the robot believes, as a rerun recording: live during a trial (``--view``, ``--view-save``,
``--view-serve``) and replayed from a logged episode (``dagrd view``).

Live and replay log through the same ``EpisodeView`` from the same step records, so a replay
shows what the live view showed. Entities (world frame, metres):

* ``world/table``, ``world/capture/cloud`` (the segmented cloud as captured), ``world/memory``
  (the remembered footprint where it was seen);
* ``belief/particles`` (O of each hypothesis, coloured by weight, yellow is heavy) with
  ``belief/yaw`` (an arrow per particle), ``belief/best/K`` (the footprint of the K-th heaviest);
* ``probes/N`` (the N-th probe's path; green hit, grey miss), ``contacts/N``;
* ``grasps/candidates`` (the grasps the heaviest hypotheses induce, each labelled with its
  coverage of the belief), ``grasps/best`` (the grasp the planner chose, with its coverage),
  ``grasps/committed``;
* ``signals/fsr/chK`` (counts), ``signals/wrench/fx..mz`` (N, N m), ``signals/gripper/width_m``,
  and in a replay of a lab episode ``signals/tcp/x_m..z_m`` from its recording;
* ``evaluator/true_pose`` and ``evaluator/true_task_grasp``: the twin's truth, the evaluator's only;
* ``log``: one line per step.

The timeline is ``sim_time`` in the twin and ``wall_time`` on the robot.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np

from trials.results.trace import TIMELINES
from drivers.errors import InputError

FIELDS_WRENCH = ("fx", "fy", "fz", "mx", "my", "mz")
GREEN, GREY, RED, BLUE, PURPLE = (40, 170, 60), (150, 150, 150), (220, 40, 40), (40, 110, 220), (150, 60, 190)
BEST = 3  # the heaviest hypotheses whose footprints are drawn
CANDIDATES = 24  # the heaviest hypotheses whose induced grasps are drawn


def _rr():
    try:
        import rerun as rr
    except ImportError:  # an install without the extra
        raise InputError("--view: rerun is not installed (pip install 'dagrd[view]', or pip install rerun-sdk)") from None
    return rr


def _viridis(w: np.ndarray) -> np.ndarray:
    from matplotlib import colormaps

    w = np.asarray(w, float)
    top = w.max() if len(w) and w.max() > 0 else 1.0
    return (colormaps["viridis"](w / top)[:, :3] * 255).astype(np.uint8)


def episode_blueprint(target, table_z: float):
    """How an episode opens in the viewer: the 3D scene large and framed on the object
    (``target``: x, y, z of it), beside it the belief seen from above (particles, the remembered
    footprint, the contacts) over the FSR, wrench and gripper series stacked, the step log below."""
    import rerun.blueprint as rrb

    x, y, z = (float(v) for v in target)
    scene = rrb.Spatial3DView(name="scene", origin="/",
                              contents=["/world/**", "/grasps/**", "/probes/**", "/contacts/**", "/belief/particles",
                                        "/belief/best/**", "/evaluator/**"],
                              eye_controls=rrb.EyeControls3D(position=[x - 0.24, y - 0.24, z + 0.22], look_target=[x, y, z],
                                                             eye_up=[0.0, 0.0, 1.0]))
    above = rrb.Spatial3DView(name="belief from above", origin="/",
                              contents=["/belief/**", "/world/memory", "/contacts/**", "/evaluator/true_pose",
                                        "/grasps/best", "/grasps/committed"],
                              eye_controls=rrb.EyeControls3D(position=[x, y, table_z + 0.42],
                                                             look_target=[x, y, table_z], eye_up=[1.0, 0.0, 0.0]))
    series = [rrb.TimeSeriesView(name=name, origin=f"/signals/{name}") for name in ("fsr", "wrench", "gripper")]
    right = rrb.Vertical(above, *series, row_shares=[3, 1, 1, 1])
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(scene, right, column_shares=[3, 2]),
                                      rrb.TextLogView(name="steps", origin="/log"), row_shares=[5, 1]),
                         collapse_panels=True)


def _grasp_segment(g: dict, z: float | None = None) -> list[list[float]]:
    """The closing axis of a grasp, fingertip to fingertip."""
    u = np.array([math.cos(g["yaw"]), math.sin(g["yaw"])]) * g["width"] / 2
    zz = g["z"] if z is None else z
    return [[g["x"] - u[0], g["y"] - u[1], zz], [g["x"] + u[0], g["y"] + u[1], zz]]


def _finger_boxes(g: dict) -> list[list[list[float]]]:
    """The two fingertip rectangles of a grasp (the episode figure's), as closed strips at its height."""
    from trials.results.figures import finger_boxes

    return [[[float(x), float(y), g["z"]] for x, y in box] for box in finger_boxes(g)]


class EpisodeView:
    """One episode's recording stream. ``to_time``: a sample's clock to the timeline's (the
    twin's sim time is the timeline; the robot's monotonic host clock goes to the epoch)."""

    def __init__(self, stream, memory, timeline: str = "sim_time", *, to_time=None, truth: bool = False):
        if timeline not in TIMELINES:
            raise InputError(f"view: timeline {timeline!r} is not one of {TIMELINES}")
        self.rr, self.stream, self.memory = _rr(), stream, memory
        self.timeline, self.truth = timeline, truth
        self.to_time = to_time or (lambda t: t)
        self.probes = 0
        self._contacts: set[str] = set()
        self._outline = memory.geometry.outline(0.003)[0] if memory is not None else None
        self._signals: dict[str, tuple[list[float], list[float]]] = {}
        self._lock = threading.Lock()  # the lab drivers' taps append on their reader threads

    # ----- time and signals --------------------------------------------------------------------
    def at(self, t: float) -> None:
        if self.timeline == "sim_time":
            self.stream.set_time("sim_time", duration=float(t))
        else:
            self.stream.set_time("wall_time", timestamp=float(t))

    def _series(self, path: str, t: float, v: float) -> None:
        with self._lock:
            ts, vs = self._signals.setdefault(path, ([], []))
            ts.append(t)
            vs.append(v)

    def fsr(self, s) -> None:
        t = self.to_time(s.t_host_s)
        for k, c in enumerate(s.counts):
            self._series(f"signals/fsr/ch{k}", t, float(c))

    def wrench(self, w) -> None:
        t = self.to_time(w.t)
        for name, v in zip(FIELDS_WRENCH, (*w.force, *w.torque)):
            self._series(f"signals/wrench/{name}", t, float(v))

    def gripper(self, r) -> None:
        self._series("signals/gripper/width_m", self.to_time(r.t), float(r.width_m))

    def series(self, path: str, t, v) -> None:
        """A whole series at once (a replay from the recordings)."""
        with self._lock:
            ts, vs = self._signals.setdefault(path, ([], []))
            ts.extend(map(float, t))
            vs.extend(map(float, v))

    def flush_signals(self) -> None:
        """Send the samples gathered so far, one column batch per series (a log call per sample
        would cost more than the twin's physics)."""
        rr = self.rr
        with self._lock:
            gathered, self._signals = self._signals, {}
        for path, (ts, vs) in gathered.items():
            if not ts:
                continue
            if self.timeline == "sim_time":
                index = rr.TimeColumn("sim_time", duration=np.asarray(ts))
            else:
                index = rr.TimeColumn("wall_time", timestamp=np.asarray(ts))
            self.stream.send_columns(path, indexes=[index], columns=rr.Scalars.columns(scalars=np.asarray(vs)))

    # ----- the scene ---------------------------------------------------------------------------
    def _footprint(self, pose) -> np.ndarray:
        from dagrd.se2 import to_world_frame

        xy = to_world_frame(np.asarray(pose, float)[None], self._outline)[0]
        return np.c_[xy, np.full(len(xy), self.memory.table_z + 0.001)]

    def scene(self, workspace=None) -> None:
        """The static scene: the table, the captured cloud, the remembered footprint, and the
        blueprint that lays the views out around the object."""
        rr, m, s = self.rr, self.memory, self.stream
        height = float(np.ptp(m.capture_points[:, 2])) if m.capture_points is not None and len(m.capture_points) else 0.05
        s.send_blueprint(episode_blueprint([*np.asarray(m.nominal_pose, float)[:2], m.table_z + height / 2], m.table_z))
        if workspace is not None:
            x0, x1, y0, y1 = workspace[:4]
            s.log("world/table", rr.Boxes3D(centers=[[(x0 + x1) / 2, (y0 + y1) / 2, m.table_z - 0.005]],
                                             half_sizes=[[(x1 - x0) / 2, (y1 - y0) / 2, 0.005]],
                                             colors=[(120, 100, 80)], fill_mode="solid"), static=True)
        if m.capture_points is not None:
            pts = m.capture_points + [m.origin_xy[0], m.origin_xy[1], m.table_z]
            s.log("world/capture/cloud", rr.Points3D(pts, radii=0.0008, colors=[(160, 160, 200)]), static=True)
        s.log("world/memory", rr.Points3D(self._footprint(m.nominal_pose), radii=0.001, colors=[GREY],
                                          labels=None), static=True)
        tg = m.stale_grasp.to_dict()
        s.log("grasps/stale", rr.LineStrips3D(_finger_boxes(tg), colors=[GREY], radii=0.0006,
                                              labels=["stale task grasp (as seen)", ""], show_labels=False), static=True)

    # ----- the steps ---------------------------------------------------------------------------
    def step(self, t: float, step: dict, poses: np.ndarray, weights: np.ndarray) -> None:
        """A step of the recovery loop: its probe or grasp and the belief after it."""
        rr, s, m = self.rr, self.stream, self.memory
        self.at(t)
        self.flush_signals()
        a, o = step["action"], step["outcome"]
        label = ""
        if step["kind"] == "probe":
            self.probes += 1
            n = self.probes
            hit = o["hit"]
            if a["kind"] == "horizontal":
                d = np.array([math.cos(a["heading"]), math.sin(a["heading"]), 0.0])
                p0 = np.array([*a["start"][:2], a["z"]])
                strips = [[p0.tolist(), (p0 + o["travel"] * d).tolist()]]
            else:
                g = a["grasp"]
                stop = a["z_start"] - o["travel"]
                strips = [[[g["x"], g["y"], a["z_start"]], [g["x"], g["y"], stop]]] + _finger_boxes({**g, "z": stop})
            label = f"probe {n}: {'hit' if hit else 'miss'} ({a['kind']})"
            if n > 1:  # labels on the latest probe only; the earlier ones show theirs when selected
                s.log(f"probes/{n - 1}", rr.LineStrips3D.from_fields(show_labels=False))
                if f"contacts/{n - 1}" in self._contacts:
                    s.log(f"contacts/{n - 1}", rr.Points3D.from_fields(show_labels=False))
            s.log(f"probes/{n}", rr.LineStrips3D(strips, colors=[GREEN if hit else GREY], radii=0.0012,
                                                 labels=[label] + [""] * (len(strips) - 1), show_labels=True))
            if o.get("contact"):
                self._contacts.add(f"contacts/{n}")
                s.log(f"contacts/{n}", rr.Points3D(o["contact"]["points"], colors=[RED], radii=0.003,
                                                   labels=[f"contact {n}"] * len(o["contact"]["points"]),
                                                   show_labels=True))
        elif step["kind"] in ("grasp", "nominal"):
            desc = o.get("descent", {})
            what = "nominal (stale) grasp" if step["kind"] == "nominal" else "grasp"
            landed = desc.get("hit") and not o.get("caught")
            label = f"{what}: {'lifted' if o.get('lifted') else 'landed on the object' if landed else 'not lifted'}"
            s.log("grasps/committed", rr.LineStrips3D(_finger_boxes(a), colors=[GREEN if o.get("lifted") else RED],
                                                      radii=0.0015, labels=[label, ""], show_labels=False))
        if len(poses):
            w = np.asarray(weights, float)
            colours = _viridis(w)
            z = m.table_z + 0.002
            pos = np.c_[poses[:, :2], np.full(len(poses), z)]
            s.log("belief/particles", rr.Points3D(pos, colors=colours, radii=0.0015))
            vec = np.c_[np.cos(poses[:, 2]), np.sin(poses[:, 2]), np.zeros(len(poses))] * 0.008
            s.log("belief/yaw", rr.Arrows3D(vectors=vec, origins=pos, colors=colours, radii=0.0003))
            order = np.argsort(-w)
            for k in range(BEST):
                if k < len(order):
                    i = order[k]
                    s.log(f"belief/best/{k + 1}", rr.Points3D(self._footprint(poses[i]), radii=0.0008,
                                                              colors=[tuple(colours[i])],
                                                              labels=[f"hypothesis {k + 1}: w {w[i]:.3f}"] + [""] * (len(self._outline) - 1),
                                                              show_labels=False))
                else:
                    s.log(f"belief/best/{k + 1}", rr.Clear(recursive=False))
            from dagrd.config import PlannerConfig
            from dagrd.coverage import coverage, induced_grasps

            every = induced_grasps(m.grasp_poses(np.asarray(poses, float)), m.task_grasp, m.table_z)
            top = order[:CANDIDATES]
            cov = coverage(every[top], every, w / max(w.sum(), 1e-12), PlannerConfig().coverage)
            segs = [_grasp_segment({"x": g[0], "y": g[1], "z": g[2], "yaw": g[3], "width": g[4]}) for g in every[top]]
            s.log("grasps/candidates", rr.LineStrips3D(segs, colors=colours[top], radii=0.0005,
                                                       labels=[f"C {c:.2f}" for c in cov], show_labels=False))
        choice = (step.get("info") or {}).get("choice")
        cov = step.get("coverage")
        if choice:
            s.log("grasps/best", rr.LineStrips3D(_finger_boxes(choice["grasp"]), colors=[BLUE], radii=0.001,
                                                 labels=[f"best grasp: coverage {choice['coverage']:.2f}", ""],
                                                 show_labels=False))
        text = f"step {step['index']}: {label or step['kind']}"
        if step.get("reason"):
            text += f"; {step['reason']}"
        if cov is not None:
            text += f"; coverage {cov:.2f}"
        s.log("log", rr.TextLog(text))

    def outcome(self, rec: dict) -> None:
        """The episode's end: its outcome, and (twin) the evaluator's truth on its own entities."""
        rr, s = self.rr, self.stream
        self.flush_signals()
        if self.truth and rec.get("true_pose") is not None and self.memory is not None:
            s.log("evaluator/true_pose", rr.Points3D(self._footprint(rec["true_pose"]), colors=[RED], radii=0.001,
                                                     labels=["true pose (the evaluator's)"] + [""] * (len(self._outline) - 1),
                                                     show_labels=False),
                  static=True)
        if self.truth and rec.get("true_task_grasp"):
            s.log("evaluator/true_task_grasp", rr.LineStrips3D(_finger_boxes(rec["true_task_grasp"]), colors=[RED],
                                                               radii=0.0008, labels=["true task grasp", ""],
                                                               show_labels=False), static=True)
        probes = "-" if rec.get("probes") is None else rec["probes"]
        reason = f" ({rec['abort_reason']})" if rec.get("outcome") == "aborted" else ""
        s.log("log", rr.TextLog(f"episode {rec['episode']}: {rec['outcome']}{reason}, {probes} probes",
                                level="WARN" if rec.get("outcome") in ("failure", "aborted") else "INFO"))


def replay(run_dir: Path, obj: str, method: str, episode: int, sinks) -> dict:
    """A logged episode into rerun, as its live view showed it: the scene, every step's belief
    (from its belief trace), and on the robot every recorded sensor sample, into ``sinks`` (a
    ``trials.view.sinks.ViewSinks``). Returns its record."""
    from trials.limits import MotionLimits
    from trials.results.trace import BeliefTrace, logged_episode, trace_path

    rec, memory = logged_episode(run_dir, obj, method, episode)
    tp = trace_path(run_dir, obj, method, episode)
    if not tp.exists():
        raise InputError(f"--episode: {tp} is missing (a run logged before belief traces were kept); "
                         "`dagrd report --episode` still draws its final belief")
    trace = BeliefTrace.load(tp)
    lab = rec.get("backend", "sim") != "sim"  # real or emulated: wall time, recorded sensors
    recording = None
    if lab and rec.get("recording") and "failed" not in rec["recording"]:
        from trials.results.recording import read_recording

        recording = read_recording(run_dir / rec["recording"]["dir"])
    offset = 0.0
    if recording:
        offset = next(iter(recording.values()))[1].get("epoch_minus_monotonic_s", 0.0)
    stream = sinks.open(f"{obj}:{method}:{episode}")
    try:
        view = EpisodeView(stream, memory, trace.timeline, to_time=lambda t: t + offset, truth=not lab)
        view.at(trace.t[0] if len(trace) else 0.0)
        view.scene(MotionLimits().workspace if not lab else None)
        if recording:
            _recorded_series(view, recording, offset)
        by_index = {i: k for k, i in enumerate(trace.steps)}
        for step in rec["steps"]:
            k = by_index.get(step["index"])
            if k is None:
                continue
            view.step(trace.t[k], step, np.asarray(trace.poses[k], float), np.asarray(trace.weights[k], float))
        if len(trace):
            view.at(trace.t[-1])
        view.outcome(rec)
    finally:
        sinks.close(stream)
    return rec


def _recorded_series(view: EpisodeView, recording: dict, offset: float) -> None:
    """The recorded samples as the live view's series (host times to the wall clock)."""
    def col(table, name):
        return np.asarray(table.column(name).to_numpy(zero_copy_only=False), float)

    if "fsr" in recording:
        t, _ = recording["fsr"]
        th = col(t, "t_host_s") + offset
        for name in t.column_names:
            if name.startswith("ch"):
                view.series(f"signals/fsr/{name}", th, col(t, name))
    if "wrench" in recording:
        t, _ = recording["wrench"]
        th = col(t, "t_host_s") + offset
        for name, src in zip(FIELDS_WRENCH, ("fx_n", "fy_n", "fz_n", "mx_nm", "my_nm", "mz_nm")):
            view.series(f"signals/wrench/{name}", th, col(t, src))
    if "gripper" in recording:
        t, _ = recording["gripper"]
        view.series("signals/gripper/width_m", col(t, "t_host_s") + offset, col(t, "width_m"))
    if "arm" in recording and recording["arm"][1].get("host_minus_controller_s") is not None:
        t, meta = recording["arm"]
        th = col(t, "t_controller_s") + meta["host_minus_controller_s"] + offset
        for name in ("x_m", "y_m", "z_m"):
            view.series(f"signals/tcp/{name}", th, col(t, name))
    view.flush_signals()
