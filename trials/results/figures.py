"""The pictures of a run: the bar plot of its summary, and one episode drawn over the object's
outline (particles, probes, contacts, grasps)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dagrd.types import FingerGeometry
from drivers.errors import InputError


def bar_plot(summary: dict, path: Path) -> None:
    """Lift, strict TCS and mean probes per object and method, each with its 95 % interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = summary["results"]
    if not res:  # nothing counted yet (every episode an error)
        return
    methods = [o["method"] for o in summary["overall"]]
    objects = sorted({r["object"] for r in res})
    cell = {(r["method"], r["object"]): r for r in res}
    counts = sorted({r["episodes"] for r in res})
    per = f"{counts[0]} episodes" if len(counts) == 1 else f"{counts[0]}-{counts[-1]} episodes"
    fig, axes = plt.subplots(3, 1, figsize=(max(7, 1.2 * len(objects) + 3), 8.5), sharex=True)
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(objects))
    panels = (("lift_rate", "lift_ci95", 100.0, "lift success (%)"), ("task_rate", "task_ci95", 100.0,
              "task success, strict (%)"), ("mean_probes", "probes_ci95", 1.0, "probes over lifts (count)"))
    for k, m in enumerate(methods):
        colour = plt.cm.tab10(k) if len(methods) <= 10 else plt.cm.tab20(k % 20)
        for ax, (key, ci, scale, _) in zip(axes, panels):
            have = [(m, o) in cell and cell[(m, o)][key] is not None for o in objects]
            vals = np.array([scale * cell[(m, o)][key] if h else np.nan for o, h in zip(objects, have)])
            bounds = [cell[(m, o)].get(ci) if h else None for o, h in zip(objects, have)]
            lo = np.array([scale * c[0] if c else v for c, v in zip(bounds, vals)])
            hi = np.array([scale * c[1] if c else v for c, v in zip(bounds, vals)])
            err = np.nan_to_num(np.vstack((vals - lo, hi - vals)))
            ax.bar(x + (k - (len(methods) - 1) / 2) * width, np.nan_to_num(vals), width, label=m, color=colour,
                   yerr=err, capsize=1.5, error_kw={"lw": 0.6})
    for ax, (_, _, scale, label) in zip(axes, panels):
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
        if scale == 100.0:
            ax.set_ylim(0, 105)
    axes[2].set_xticks(x, objects, rotation=20)
    axes[2].set_xlabel("object")
    fig.suptitle(f"{len(objects)} object(s) x {len(methods)} method(s), {per} per cell; bars: 95 % intervals "
                 "(Wilson for rates, bootstrap for probes)", fontsize=9)
    axes[0].legend(ncol=min(len(methods), 4), fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 1.02))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def finger_boxes(g: dict, hand: FingerGeometry = FingerGeometry()):
    """The two fingertip rectangles of a grasp (world xy corners)."""
    thickness, pad = hand.thickness, hand.pad_width
    u = np.array([np.cos(g["yaw"]), np.sin(g["yaw"])])
    v = np.array([-u[1], u[0]])
    out = []
    for sign in (1, -1):
        c = np.array([g["x"], g["y"]]) + sign * (g["width"] / 2 + thickness / 2) * u
        corners = [c + a * thickness / 2 * u + b * pad / 2 * v for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1))]
        out.append(np.array(corners))
    return out




# long: one figure drawn layer by layer (outline, belief, probes, contacts, grasps, strip) over shared axes
def episode_figure(out: Path, object_name: str, method: str, episode: int, *, strip: bool = False) -> Path:
    """Particles, probes, contacts and the committed grasp over the object outline (true pose,
    and where the memory saw it), for one logged episode. ``strip``: below it, every step's
    belief from the episode's belief trace."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    from dagrd.se2 import to_world_frame

    from trials.results.trace import BeliefTrace, logged_episode, trace_path

    rec, memory = logged_episode(out, object_name, method, episode)
    trace = None
    if strip:
        tp = trace_path(out, object_name, method, episode)
        if not tp.exists():
            raise InputError(f"--strip: {tp} is missing (a run logged before belief traces were kept)")
        trace = BeliefTrace.load(tp)
    pts, _ = memory.geometry.outline(0.003)
    steps_shown = [k for k in range(len(trace)) if len(trace.poses[k])] if trace else []
    cols = max(len(steps_shown), 1)
    fig = plt.figure(figsize=(8.5, 7.5 + (2.6 if steps_shown else 0)))
    grid = fig.add_gridspec(2 if steps_shown else 1, cols, height_ratios=[3, 1] if steps_shown else [1])
    ax = fig.add_subplot(grid[0, :])
    seen = to_world_frame(memory.nominal_pose[None], pts)[0]
    ax.scatter(seen[:, 0], seen[:, 1], s=2, c="0.75", label="object as captured")
    if "true_pose" in rec:
        true = to_world_frame(np.asarray(rec["true_pose"])[None], pts)[0]
        ax.scatter(true[:, 0], true[:, 1], s=3, c="tab:red", label="object, true pose (evaluator)")
    norm = None
    if rec.get("final_belief"):  # None where the nominal grasp held and no belief was made
        poses = np.asarray(rec["final_belief"]["poses"])
        w = np.asarray(rec["final_belief"]["weights"])
        norm = Normalize(0, max(float(w.max()), 1e-12))
        sc = ax.scatter(poses[:, 0], poses[:, 1], s=8, c=w, cmap="viridis", norm=norm, label="hypotheses (O origin)")
        ax.quiver(poses[:, 0], poses[:, 1], np.cos(poses[:, 2]), np.sin(poses[:, 2]), w, cmap="viridis", norm=norm,
                  scale=40, width=0.002)
        fig.colorbar(sc, ax=ax, fraction=0.04, pad=0.02, label="final weight")
    placed: list[np.ndarray] = []
    for k, st in enumerate(st for st in rec["steps"] if st["kind"] == "probe"):
        a, o = st["action"], st["outcome"]
        if a["kind"] == "horizontal":
            d = np.array([np.cos(a["heading"]), np.sin(a["heading"])])
            p0 = np.asarray(a["start"][:2])
            p1 = p0 + o["travel"] * d
            ax.plot(*np.c_[p0, p1], "-" if o["hit"] else "--", c="tab:blue", lw=1)
            at = p0 - 0.008 * d  # behind the start, along the sweep: away from the object
        else:
            for box in finger_boxes(a["grasp"]):
                ax.plot(box[:, 0], box[:, 1], c="tab:purple", lw=0.8)
            at = np.array([a["grasp"]["x"], a["grasp"]["y"]]) + 0.012
        while any(np.linalg.norm(at - q) < 0.009 for q in placed):  # labels that would collide move up
            at = at + [0.0, 0.009]
        placed.append(at)
        ax.annotate(str(k + 1), at, fontsize=7, color="tab:blue", ha="center", va="center",
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8})
        if o.get("contact"):
            c = np.asarray(o["contact"]["points"])
            ax.scatter(c[:, 0], c[:, 1], marker="x", c="k", s=30, zorder=5)
    if rec.get("executed_grasp"):
        for box in finger_boxes(rec["executed_grasp"]):
            ax.plot(box[:, 0], box[:, 1], c="tab:green", lw=2)
    if "true_task_grasp" in rec:
        for box in finger_boxes(rec["true_task_grasp"]):
            ax.plot(box[:, 0], box[:, 1], c="k", lw=1, ls=":")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m, robot base frame)")
    ax.set_ylabel("y (m)")
    probes = "-" if rec["probes"] is None else rec["probes"]
    ax.set_title(f"{object_name} / {method} / episode {episode}: {rec['outcome']}, {probes} probes\n"
                 "probes blue and numbered (dashed: miss), contacts x, committed grasp green, "
                 "true task grasp dotted", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.08), ncol=3, frameon=False)
    ax.grid(alpha=0.3)
    if steps_shown:
        around = np.vstack([seen] + ([true] if "true_pose" in rec else []))  # the object, where hypotheses are
        lo, hi = around.min(axis=0) - 0.06, around.max(axis=0) + 0.06
        lim = ((lo[0], hi[0]), (lo[1], hi[1]))
        for j, k in enumerate(steps_shown):
            sx = fig.add_subplot(grid[1, j])
            p, w = np.asarray(trace.poses[k], float), np.asarray(trace.weights[k], float)
            sx.scatter(seen[:, 0], seen[:, 1], s=0.5, c="0.8")
            sx.scatter(p[:, 0], p[:, 1], s=3, c=w, cmap="viridis", norm=Normalize(0, max(float(w.max()), 1e-12)))
            sx.set_xlim(*lim[0])
            sx.set_ylim(*lim[1])
            sx.set_aspect("equal", adjustable="box")
            sx.set_title(f"step {trace.steps[k]}: {trace.kinds[k]}", fontsize=7)
            sx.set_xticks([])
            sx.set_yticks([])
        fig.text(0.5, 0.01, "the belief after each step (particles coloured by weight, each step's own scale)",
                 ha="center", fontsize=8)
    path = out / f"episode-{object_name}-{method}-{episode}.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
