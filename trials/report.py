"""Summaries, the paper's two tables and plots, regenerated from an episode log."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

PAPER = {  # simulation figures of the paper, overall: lift %, TCS %, probes
    "ag": (9.1, 4.9, None), "lgws": (21.2, 6.3, None), "lgws-a": (63.7, 49.2, None),
    "da-grd-pi": (84.7, 57.3, 4.13), "da-grd-ps": (78.2, 57.6, 7.70),
}
METHOD_ORDER = ("ag", "lgws", "lgws-a", "da-grd-pi", "da-grd-ps")


def summarize(records: list[dict]) -> dict:
    """Per (method, object) rates and mean probes over lift-success episodes (a nominal success
    counts 0); overall = mean of the per-object figures, as in the paper."""
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in records:
        groups[(r["method"], r["object"])].append(r)
    results = []
    for (method, obj), rs in sorted(groups.items(), key=lambda kv: (_order(kv[0][0]), kv[0][1])):
        lifts = [r for r in rs if r["lift_success"]]
        results.append({"method": method, "object": obj, "episodes": len(rs),
                        "lift_rate": len(lifts) / len(rs),
                        "task_rate": sum(bool(r["task_success"]) for r in rs) / len(rs),
                        "mean_probes": float(np.mean([r["probes"] for r in lifts])) if lifts else None,
                        "aborted": sum(r["outcome"] == "aborted" for r in rs)})
    overall = []
    for method in sorted({r["method"] for r in results}, key=_order):
        mine = [r for r in results if r["method"] == method]
        probes = [r["mean_probes"] for r in mine if r["mean_probes"] is not None]
        overall.append({"method": method, "lift_rate": float(np.mean([r["lift_rate"] for r in mine])),
                        "task_rate": float(np.mean([r["task_rate"] for r in mine])),
                        "mean_probes": float(np.mean(probes)) if probes else None})
    return {"results": results, "overall": overall}


def _order(method: str) -> int:
    return METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER)


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def tables_md(summary: dict) -> str:
    res, overall = summary["results"], summary["overall"]
    methods = [o["method"] for o in overall]
    objects = sorted({r["object"] for r in res})
    cell = {(r["method"], r["object"]): r for r in res}
    lines = ["# Trial results", "", "## Lift success (%)", "",
             "| method | " + " | ".join(objects) + " | overall | paper |",
             "|---" * (len(objects) + 3) + "|"]
    for m, o in zip(methods, overall):
        row = [_pct(cell[(m, ob)]["lift_rate"]) if (m, ob) in cell else "-" for ob in objects]
        paper = PAPER.get(m, (None,) * 3)[0]
        lines.append(f"| {m} | " + " | ".join(row) + f" | **{_pct(o['lift_rate'])}** | {paper or '-'} |")
    lines += ["", "## Task-conditioned success (%) / mean probes over lift successes", "",
              "| object | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
    for ob in objects:
        row = []
        for m in methods:
            r = cell.get((m, ob))
            if r is None:
                row.append("-")
            else:
                p = "" if r["mean_probes"] is None else f" / {r['mean_probes']:.2f}"
                row.append(f"{_pct(r['task_rate'])}{p}")
        lines.append(f"| {ob} | " + " | ".join(row) + " |")
    row = []
    for o in overall:
        p = "" if o["mean_probes"] is None else f" / {o['mean_probes']:.2f}"
        row.append(f"**{_pct(o['task_rate'])}{p}**")
    lines.append("| overall | " + " | ".join(row) + " |")
    paper = [f"{PAPER[m][1]}" + (f" / {PAPER[m][2]}" if PAPER[m][2] else "") if m in PAPER else "-" for m in methods]
    lines.append("| paper | " + " | ".join(paper) + " |")
    return "\n".join(lines) + "\n"


def bar_plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = summary["results"]
    methods = [o["method"] for o in summary["overall"]]
    objects = sorted({r["object"] for r in res})
    cell = {(r["method"], r["object"]): r for r in res}
    fig, axes = plt.subplots(2, 1, figsize=(max(6, 1.2 * len(objects) + 2), 6), sharex=True)
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(objects))
    for k, m in enumerate(methods):
        for ax, key in zip(axes, ("lift_rate", "task_rate")):
            vals = [100 * cell[(m, o)][key] if (m, o) in cell else 0 for o in objects]
            ax.bar(x + (k - (len(methods) - 1) / 2) * width, vals, width, label=m)
    axes[0].set_ylabel("lift success %")
    axes[1].set_ylabel("task success %")
    axes[1].set_xticks(x, objects, rotation=20)
    axes[0].legend(ncol=len(methods), fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 1.25))
    for ax in axes:
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def read_log(out: Path) -> list[dict]:
    path = out / "episodes.jsonl"
    if not path.exists():
        raise ValueError(f"{out}: no episodes.jsonl here (is it a trial or bench --out directory?)")
    recs = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            recs.append(json.loads(line))
        except json.JSONDecodeError:
            if n != len(path.read_text().splitlines()):
                raise ValueError(f"{path}:{n}: corrupted episode record") from None
    if not recs:
        raise ValueError(f"{path}: holds no finished episode yet")
    return recs


def write_report(out: Path, records: list[dict] | None = None) -> dict:
    """summary.json, tables.md and results.png in ``out``."""
    records = read_log(out) if records is None else records
    summary = summarize(records)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "tables.md").write_text(tables_md(summary))
    bar_plot(summary, out / "results.png")
    return summary


def summary_table(summary: dict) -> str:
    lines = [f"{'method':<10} {'object':<16} {'episodes':>8} {'lift %':>7} {'task %':>7} {'probes':>7}"]
    for r in summary["results"]:
        p = "-" if r["mean_probes"] is None else f"{r['mean_probes']:.2f}"
        lines.append(f"{r['method']:<10} {r['object']:<16} {r['episodes']:>8} {_pct(r['lift_rate']):>7} "
                     f"{_pct(r['task_rate']):>7} {p:>7}")
    for o in summary["overall"]:
        p = "-" if o["mean_probes"] is None else f"{o['mean_probes']:.2f}"
        lines.append(f"{o['method']:<10} {'OVERALL':<16} {'':>8} {_pct(o['lift_rate']):>7} {_pct(o['task_rate']):>7} {p:>7}")
    return "\n".join(lines)


def _finger_boxes(g: dict, thickness: float = 0.012, pad: float = 0.027):
    """The two fingertip rectangles of a grasp (world xy corners)."""
    u = np.array([np.cos(g["yaw"]), np.sin(g["yaw"])])
    v = np.array([-u[1], u[0]])
    out = []
    for sign in (1, -1):
        c = np.array([g["x"], g["y"]]) + sign * (g["width"] / 2 + thickness / 2) * u
        corners = [c + a * thickness / 2 * u + b * pad / 2 * v for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1))]
        out.append(np.array(corners))
    return out


def episode_figure(out: Path, object_name: str, method: str, episode: int) -> Path:
    """Particles, probes, contacts and the committed grasp over the object outline (true pose,
    and where the memory saw it), for one logged episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dagrd.memory import VisualMemory
    from dagrd.se2 import to_world_frame

    recs = [r for r in read_log(out) if (r["object"], r["method"], r["episode"]) == (object_name, method, episode)]
    if not recs:
        raise ValueError(f"{out}: no logged episode {object_name}:{method}:{episode}")
    rec = recs[-1]
    mem_path = out / "memory" / f"{object_name}-{method}-{episode:04d}.npz"
    memory, _ = VisualMemory.load(mem_path)
    pts, _ = memory.geometry.outline(0.003)
    fig, ax = plt.subplots(figsize=(7, 7))
    seen = to_world_frame(memory.nominal_pose[None], pts)[0]
    ax.scatter(seen[:, 0], seen[:, 1], s=2, c="0.75", label="object as captured")
    if "true_pose" in rec:
        true = to_world_frame(np.asarray(rec["true_pose"])[None], pts)[0]
        ax.scatter(true[:, 0], true[:, 1], s=3, c="tab:red", label="object, true pose")
    if "final_belief" in rec:
        poses = np.asarray(rec["final_belief"]["poses"])
        w = np.asarray(rec["final_belief"]["weights"])
        ax.scatter(poses[:, 0], poses[:, 1], s=8, c=w, cmap="viridis", label="hypotheses (O origin)")
        ax.quiver(poses[:, 0], poses[:, 1], np.cos(poses[:, 2]), np.sin(poses[:, 2]), w, cmap="viridis",
                  scale=40, width=0.002)
    for k, s in enumerate(st for st in rec["steps"] if st["kind"] == "probe"):
        a, o = s["action"], s["outcome"]
        if a["kind"] == "horizontal":
            d = np.array([np.cos(a["heading"]), np.sin(a["heading"])])
            p0 = np.asarray(a["start"])
            p1 = p0 + o["travel"] * d
            ax.plot(*np.c_[p0, p1], "-" if o["hit"] else "--", c="tab:blue", lw=1)
            ax.annotate(str(k + 1), p0, fontsize=7, color="tab:blue")
        else:
            for box in _finger_boxes(a["grasp"]):
                ax.plot(box[:, 0], box[:, 1], c="tab:purple", lw=0.8)
        if o.get("contact"):
            c = np.asarray(o["contact"]["points"])
            ax.scatter(c[:, 0], c[:, 1], marker="x", c="k", s=30, zorder=5)
    final = rec["steps"][-1]
    if final["kind"] == "grasp" or rec.get("executed_grasp"):
        for box in _finger_boxes(rec["executed_grasp"]):
            ax.plot(box[:, 0], box[:, 1], c="tab:green", lw=2)
    if "true_task_grasp" in rec:
        for box in _finger_boxes(rec["true_task_grasp"]):
            ax.plot(box[:, 0], box[:, 1], c="k", lw=1, ls=":")
    ax.set_aspect("equal")
    ax.set_title(f"{object_name} / {method} / episode {episode}: {rec['outcome']}, {rec['probes']} probes\n"
                 "probes blue (dashed: miss), contacts x,\ncommitted grasp green, true task grasp dotted", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    path = out / f"episode-{object_name}-{method}-{episode}.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
