"""Summaries, the paper's two tables and plots, regenerated from an episode log. Every rate
carries its 95 % interval (see ``evaluate``); the strict task figure comes first."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from dagrd.policies import ABLATION
from drivers.errors import InputError

from trials.results.figures import bar_plot
from trials.results.log import ERROR, read_log
from trials.results.evaluate import bootstrap_mean, overall_interval, paired, wilson

PAPER = {  # simulation figures of the paper, overall: lift %, TCS %, probes
    "ag": (9.1, 4.9, None), "lgws": (21.2, 6.3, None), "lgws-a": (63.7, 49.2, None),
    "da-grd-pi": (84.7, 57.3, 4.13), "da-grd-ps": (78.2, 57.6, 7.70),
    "da-grd-pi-paper": (84.7, 57.3, 4.13), "da-grd-ps-paper": (78.2, 57.6, 7.70),
}
METHOD_ORDER = ("ag", "lgws", "lgws-a", "da-grd-pi-paper", "da-grd-ps-paper", "da-grd-pi", "da-grd-ps")
COMPARISONS = (("da-grd-pi", "lgws-a"), ("da-grd-pi", "da-grd-pi-paper"), ("da-grd-ps", "da-grd-ps-paper"),
               ("da-grd-pi-paper", "lgws-a"))


def _symmetric(r: dict) -> bool:
    """An episode's task success modulo the object's symmetry (strict where it has none: every
    record has the key, null there)."""
    sym = r.get("task_success_symmetric")
    return bool(r["task_success"] if sym is None else sym)


def _rate(rs: list[dict], fn) -> tuple[float, list[float]]:
    k = sum(bool(fn(r)) for r in rs)
    return k / len(rs), wilson(k, len(rs))


def _overall_ci(groups: list[list[dict]], fn) -> list[float] | None:
    """The interval of the mean of per-object rates: Wilson on the pooled episodes where every
    object ran as many (the mean is then the pooled rate), else a bootstrap within each object."""
    if len({len(rs) for rs in groups}) == 1:
        return wilson(sum(bool(fn(r)) for rs in groups for r in rs), sum(len(rs) for rs in groups))
    return overall_interval([[float(bool(fn(r))) for r in rs] for rs in groups])


def summarize(records: list[dict]) -> dict:
    """Per (method, object): rates with Wilson intervals, mean probes over lift-success episodes
    (a nominal success counts 0) with a bootstrap interval. Overall = the mean of the per-object
    figures, as in the paper, its interval from a bootstrap within each object. ``task_rate`` is
    strict; ``task_rate_symmetric`` (objects whose true shape has a symmetry a perturbation can
    reach) scores the grasp modulo that symmetry. ``paired``: methods compared on the same
    episodes."""
    errors = [r for r in records if r["outcome"] == ERROR]
    records = [r for r in records if r["outcome"] != ERROR]
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in records:
        groups[(r["method"], r["object"])].append(r)
    results = []
    for (method, obj), rs in sorted(groups.items(), key=lambda kv: (_order(kv[0][0]), kv[0][1])):
        probes = [r["probes"] for r in rs if r["lift_success"]]
        lift, lift_ci = _rate(rs, lambda r: r["lift_success"])
        task, task_ci = _rate(rs, lambda r: r["task_success"])
        row = {"method": method, "object": obj, "episodes": len(rs), "lift_rate": lift, "lift_ci95": lift_ci,
               "task_rate": task, "task_ci95": task_ci,
               "mean_probes": float(np.mean(probes)) if probes else None, "probes_ci95": bootstrap_mean(probes),
               "aborted": sum(r["outcome"] == "aborted" for r in rs),
               "not_upright": sum(r.get("upright") is False for r in rs)}
        if any(r.get("task_success_symmetric") is not None for r in rs):
            row["task_rate_symmetric"], row["task_symmetric_ci95"] = _rate(rs, _symmetric)
        errs = [r["perturbation_measured"]["error"] for r in rs if "error" in (r.get("perturbation_measured") or {})]
        if errs:
            pos = np.array([e["pos_m"] for e in errs])
            yaw = np.array([e["yaw_rad"] for e in errs if e["yaw_rad"] is not None])
            row["registration"] = {"episodes": len(errs), "median_pos_m": float(np.median(pos)),
                                   "max_pos_m": float(pos.max()),
                                   "median_yaw_rad": float(np.median(yaw)) if len(yaw) else None,
                                   "max_yaw_rad": float(yaw.max()) if len(yaw) else None}
        results.append(row)
    overall = []
    for method in sorted({r["method"] for r in results}, key=_order):
        mine = [groups[(method, r["object"])] for r in results if r["method"] == method]
        cells = [r for r in results if r["method"] == method]
        probes = [r["mean_probes"] for r in cells if r["mean_probes"] is not None]
        lifted = [[bool(r["lift_success"]) for r in rs] for rs in mine]
        row = {"method": method, "objects": len(cells),
               "lift_rate": float(np.mean([r["lift_rate"] for r in cells])),
               "lift_ci95": _overall_ci(mine, lambda r: r["lift_success"]),
               "task_rate": float(np.mean([r["task_rate"] for r in cells])),
               "task_ci95": _overall_ci(mine, lambda r: r["task_success"]),
               "mean_probes": float(np.mean(probes)) if probes else None,
               "probes_ci95": overall_interval([[r["probes"] or 0.0 for r in rs] for rs in mine], lifted=lifted)
               if probes else None}
        if any("task_rate_symmetric" in r for r in cells):
            row["task_rate_symmetric"] = float(np.mean([r.get("task_rate_symmetric", r["task_rate"]) for r in cells]))
            row["task_symmetric_ci95"] = _overall_ci(mine, _symmetric)
        overall.append(row)
    methods = {r["method"] for r in records}
    pairs = [(a, b) for a, b in COMPARISONS if a in methods and b in methods]
    pairs += [("da-grd-pi", m) for m in ABLATION if m in methods and m not in ("da-grd-pi", "da-grd-pi-paper")]
    comparisons = [c for a, b in pairs for key in ("task_success", "lift_success")
                   if (c := paired(records, a, b, key)) is not None]
    return {"results": results, "overall": overall, "paired": comparisons, "mujoco_warnings": mujoco_warnings(records),
            "errors": {"episodes": len(errors), "first": [f"{r['object']}:{r['method']}:{r['episode']}: {r.get('error')}"
                                                          for r in errors[:5]]},
            "realism": sorted({r["realism"].get("profile", "nominal") for r in records if r.get("realism")}),
            "backends": sorted({r.get("backend", "sim") for r in records}),
            "dry_run": sum(bool(r.get("dry_run")) for r in records),
            "code": sorted({r["code"] for r in records if r.get("code")})}


def mujoco_warnings(records: list[dict]) -> dict | None:
    """MuJoCo's warnings over the twin's episodes (None: no twin episode in the log): how many
    episodes had any, the counts by kind, and the first episodes with them."""
    twin = [r for r in records if r.get("mujoco_warnings") is not None]  # null on the lab's backends
    if not twin:
        return None
    hit = [r for r in twin if r["mujoco_warnings"]]
    kinds: dict[str, int] = defaultdict(int)
    for r in hit:
        for k, n in r["mujoco_warnings"].items():
            kinds[k] += n
    return {"episodes": len(twin), "with_warnings": len(hit), "kinds": dict(kinds),
            "first": [f"{r['object']}:{r['method']}:{r['episode']}" for r in hit[:10]]}


def errors_line(summary: dict) -> str | None:
    e = summary.get("errors") or {}
    if not e.get("episodes"):
        return None
    return (f"errors: {e['episodes']} episode(s) could not be run and are not counted above (--resume runs them "
            f"again); first: {'; '.join(e['first'])}")


def dry_run_line(summary: dict) -> str | None:
    n = summary.get("dry_run") or 0
    if not n:
        return None
    return (f"DRY RUN: {n} episode(s) moved nothing (their motions were printed, not sent); "
            "their outcomes measure nothing")


def warnings_line(summary: dict) -> str | None:
    w = summary.get("mujoco_warnings")
    if w is None:
        return None
    if not w["with_warnings"]:
        return f"MuJoCo warnings: none in {w['episodes']} twin episodes"
    kinds = ", ".join(f"{k} x{n}" for k, n in sorted(w["kinds"].items()))
    return (f"MuJoCo warnings in {w['with_warnings']} of {w['episodes']} twin episodes: {kinds} "
            f"(first: {', '.join(w['first'])}; see each record's mujoco_warnings)")


def _order(method: str) -> tuple[int, str]:
    return (METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER), method)


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def _ci(v, ci, scale: float = 100.0, fmt: str = "{:.1f}") -> str:
    """``57.3 [47.5, 66.6]``."""
    if v is None:
        return "-"
    s = fmt.format(scale * v)
    return s if ci is None else s + " [" + ", ".join(fmt.format(scale * c) for c in ci) + "]"


def tables_md(summary: dict) -> str:
    res, overall = summary["results"], summary["overall"]
    methods = [o["method"] for o in overall]
    objects = sorted({r["object"] for r in res})
    cell = {(r["method"], r["object"]): r for r in res}
    sym = any("task_rate_symmetric" in o for o in overall)
    lines = ["# Trial results", ""] + ([f"**{dry}.**", ""] if (dry := dry_run_line(summary)) else []) + ["Each figure with its 95 % interval (Wilson for rates, bootstrap for probes; overall "
             "figures are the mean of the per-object figures: Wilson on the pooled episodes where each object ran as many, "
             "else bootstrapped within each object). Task-conditioned "
             "success (TCS) is strict: the executed grasp within 10 mm and 10 deg of the true task grasp.", "",
             "## Overall", "",
             "| method | lift % | TCS % (strict) |" + (" TCS % modulo symmetry |" if sym else "") +
             " probes | paper lift / TCS / probes |",
             "|---|---|---|" + ("---|" if sym else "") + "---|---|"]
    for o in overall:
        paper = PAPER.get(o["method"])
        p = "-" if paper is None else f"{paper[0]} / {paper[1]}" + (f" / {paper[2]}" if paper[2] else "")
        s = f" {_ci(o.get('task_rate_symmetric'), o.get('task_symmetric_ci95'))} |" if sym else ""
        lines.append(f"| {o['method']} | {_ci(o['lift_rate'], o['lift_ci95'])} | **{_ci(o['task_rate'], o['task_ci95'])}** |"
                     f"{s} {_ci(o['mean_probes'], o['probes_ci95'], 1.0, '{:.2f}')} | {p} |")

    def per_object(title: str, value, ci_key: str, scale=100.0, fmt="{:.1f}", only=None):
        rows = ["", f"## {title}", "", "| object | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
        for ob in objects:
            if only is not None and not only(ob):
                continue
            row = [_ci(value(cell[(m, ob)]), cell[(m, ob)].get(ci_key), scale, fmt) if (m, ob) in cell else "-"
                   for m in methods]
            rows.append(f"| {ob} | " + " | ".join(row) + " |")
        return rows

    lines += per_object("Task-conditioned success, strict (%)", lambda r: r["task_rate"], "task_ci95")
    if sym:
        has_sym = {r["object"] for r in res if "task_rate_symmetric" in r}
        lines += per_object("Task-conditioned success modulo the object's symmetry (%)",
                            lambda r: r.get("task_rate_symmetric"), "task_symmetric_ci95", only=has_sym.__contains__)
    lines += per_object("Lift success (%)", lambda r: r["lift_rate"], "lift_ci95")
    lines += per_object("Mean probes over lift successes", lambda r: r["mean_probes"], "probes_ci95", 1.0, "{:.2f}")
    if summary.get("paired"):
        lines += ["", "## Paired comparisons (same episodes)", "",
                  "| a | b | metric | episodes | a % | b % | a - b (points) [95 %] | only a | only b | McNemar p |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for c in summary["paired"]:
            lines.append(f"| {c['a']} | {c['b']} | {c['metric'].replace('_success', '')} | {c['episodes']} | "
                         f"{_pct(c['a_rate'])} | {_pct(c['b_rate'])} | {_ci(c['difference'], c['difference_ci95'])} | "
                         f"{c['a_only']} | {c['b_only']} | {c['p_mcnemar']:.3g} |")
    regs = [r for r in res if "registration" in r]
    if regs:
        lines += ["", "## The perturbation as the cameras measured it (against the truth)", "",
                  "| object | method | episodes | median mm | max mm | median deg | max deg |", "|---|---|---|---|---|---|---|"]
        for r in regs:
            g = r["registration"]
            deg = (lambda v: "not resolvable" if v is None else f"{math.degrees(v):.2f}")
            lines.append(f"| {r['object']} | {r['method']} | {g['episodes']} | {1000 * g['median_pos_m']:.2f} | "
                         f"{1000 * g['max_pos_m']:.2f} | {deg(g['median_yaw_rad'])} | {deg(g['max_yaw_rad'])} |")
    if summary.get("realism") and summary["realism"] != ["nominal"]:
        lines += ["", f"Twin realism profile: {', '.join(summary['realism'])} (each episode's draw is in its record, "
                      "under `realism`)."]
    if (w := warnings_line(summary)) is not None:
        lines += ["", w + "."]
    if (e := errors_line(summary)) is not None:
        lines += ["", e]
    return "\n".join(lines) + "\n"


def write_report(out: Path, records: list[dict] | None = None) -> dict:
    """summary.json, tables.md and results.png in ``out``."""
    records = read_log(out) if records is None else records
    summary = summarize(records)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "tables.md").write_text(tables_md(summary))
    bar_plot(summary, out / "results.png")
    return summary


def summary_table(summary: dict) -> str:
    """The console's table: strict TCS, and modulo symmetry where one applies."""
    def ci(v, c):
        return "-" if v is None else f"{100 * v:5.1f} [{100 * c[0]:3.0f}-{100 * c[1]:3.0f}]"

    head = f"{'method':<20} {'object':<14} {'n':>4} {'lift % [95%]':>16} {'TCS % [95%]':>16} {'mod sym %':>9} {'probes':>6}"
    lines = [head] if (dry := dry_run_line(summary)) is None else [dry, head]
    for r in summary["results"] + [{**o, "object": "OVERALL", "episodes": ""} for o in summary["overall"]]:
        p = "-" if r["mean_probes"] is None else f"{r['mean_probes']:.2f}"
        lines.append(f"{r['method']:<20} {r['object']:<14} {r['episodes']:>4} {ci(r['lift_rate'], r['lift_ci95']):>16} "
                     f"{ci(r['task_rate'], r['task_ci95']):>16} {_pct(r.get('task_rate_symmetric')):>9} {p:>6}")
    if summary.get("realism") and summary["realism"] != ["nominal"]:
        lines.append(f"twin realism: {', '.join(summary['realism'])}")
    if (w := warnings_line(summary)) is not None:
        lines.append(w)
    if (e := errors_line(summary)) is not None:
        lines.append(e)
    return "\n".join(lines)


def _labels(dirs: list[Path]) -> list[str]:
    names = [d.name or str(d) for d in dirs]
    return names if len(set(names)) == len(names) else [str(d) for d in dirs]


def _run_facts(d: Path, records: list[dict]) -> dict[str, str]:
    """What a comparison of runs must say when it differs: backend, dry run, twin realism,
    seed (from run.json where there is one, else the records) and the code that ran them."""
    run = json.loads((d / "run.json").read_text()) if (d / "run.json").exists() else {}

    def of(key, default):
        vals = sorted({str(r.get(key, default)) for r in records}) if key not in run else [str(run[key])]
        return ", ".join(vals) or str(default)

    realism = sorted({(r.get("realism") or {}).get("profile") for r in records if r.get("realism")})
    return {"backend": of("backend", "sim"), "dry run": "yes" if any(r.get("dry_run") for r in records) else "no",
            "realism": run.get("realism") or ", ".join(realism) or "none (lab)", "seed": of("seed", "?"),
            "code": ", ".join(sorted({r["code"] for r in records if r.get("code")})) or "not recorded"}


def compare(dirs: list[Path], *, mix_dry_runs: bool = False) -> dict:
    """Runs side by side: per (object, method) cell and per method overall, each run's figures
    with intervals, and each later run against the first on the episodes both ran (same object,
    method, seed and episode): paired differences with bootstrap intervals and McNemar's test.
    ``differs``: what the runs were not alike in. A dry run (nothing moved) is compared with one
    that moved only if ``mix_dry_runs``."""
    labels = _labels(dirs)
    records = [read_log(d) for d in dirs]
    facts = [_run_facts(d, rs) for d, rs in zip(dirs, records)]
    dry = {facts[i]["dry run"] for i in range(len(dirs))}
    if len(dry) > 1 and not mix_dry_runs:
        names = ", ".join(str(d) for d, f in zip(dirs, facts) if f["dry run"] == "yes")
        raise InputError(f"report: {names} is a dry run (nothing moved; its outcomes measure nothing) and the others "
                         "are not; pass --mix-dry-runs to compare them anyway")
    differs = [f"{key}: " + " vs ".join(f"{lab} {f[key]}" for lab, f in zip(labels, facts))
               for key in facts[0] if len({f[key] for f in facts}) > 1]
    summaries = [summarize(rs) for rs in records]
    cells = sorted({(r["method"], r["object"]) for sm in summaries for r in sm["results"]},
                   key=lambda c: (_order(c[0]), c[1]))
    rows = []
    for method, obj in cells + [(m, "OVERALL") for m in sorted({c[0] for c in cells}, key=_order)]:
        row = {"object": obj, "method": method, "runs": []}
        for sm in summaries:
            src = sm["overall"] if obj == "OVERALL" else sm["results"]
            hit = [r for r in src if r["method"] == method and (obj == "OVERALL" or r["object"] == obj)]
            if hit and obj == "OVERALL":
                hit[0] = {**hit[0], "episodes": sum(r["episodes"] for r in sm["results"] if r["method"] == method)}
            row["runs"].append(hit[0] if hit else None)
        row["paired"] = []
        base = [r for r in records[0] if r["method"] == method and obj in ("OVERALL", r["object"])]
        for label, rs in zip(labels[1:], records[1:]):
            mine = [r for r in rs if r["method"] == method and obj in ("OVERALL", r["object"])]
            both = [{**r, "method": "a"} for r in mine] + [{**r, "method": "b"} for r in base]
            row["paired"].append({"run": label, **{key: paired(both, "a", "b", key)
                                                   for key in ("task_success", "lift_success")}})
        rows.append(row)
    return {"runs": labels, "dirs": [str(d) for d in dirs], "rows": rows, "differs": differs}


def _cell(r: dict | None) -> tuple[str, str, str, str]:
    if r is None:
        return "-", "-", "-", "-"
    n = r.get("episodes", "")
    return (str(n), _ci(r["lift_rate"], r["lift_ci95"]), _ci(r["task_rate"], r["task_ci95"]),
            _ci(r["mean_probes"], r["probes_ci95"], 1.0, "{:.2f}"))


def _diff(p: dict | None) -> str:
    if p is None:
        return "no shared episodes"
    return f"{_ci(p['difference'], p['difference_ci95'])} (n {p['episodes']}, p {p['p_mcnemar']:.2g})"


def compare_table(cmp: dict) -> str:
    """The comparison as a Markdown table (also the console's)."""
    runs = cmp["runs"]
    head = "| object | method | " + " | ".join(f"{r}: n, lift %, TCS %, probes" for r in runs)
    head += "".join(f" | TCS {r} - {runs[0]} (points)" for r in runs[1:]) + " |"
    lines = ["Runs: " + "; ".join(f"{r} = {d}" for r, d in zip(runs, cmp["dirs"])),
             ("The runs differ in " + "; ".join(cmp["differs"]) + ".") if cmp.get("differs")
             else "The runs share backend, dry run or not, realism, seed and code.",
             "Figures with 95 % intervals; differences are paired on the episodes both runs have "
             "(bootstrap interval, McNemar p).", "", head, "|---" * (head.count("|") - 1) + "|"]
    for row in cmp["rows"]:
        cells = [" / ".join(_cell(r)) for r in row["runs"]]
        diffs = [_diff(p["task_success"]) for p in row["paired"]]
        lines.append(f"| {row['object']} | {row['method']} | " + " | ".join(cells + diffs) + " |")
    return "\n".join(lines) + "\n"


def compare_csv(cmp: dict, path: Path) -> None:
    """One line per (object, method, run): the figures and their intervals, and the paired
    differences against the first run."""
    import csv

    cols = ["object", "method", "run", "episodes", "lift_rate", "lift_lo", "lift_hi", "task_rate", "task_lo", "task_hi",
            "mean_probes", "probes_lo", "probes_hi", "paired_episodes", "task_diff", "task_diff_lo", "task_diff_hi",
            "task_p_mcnemar", "lift_diff", "lift_diff_lo", "lift_diff_hi", "lift_p_mcnemar"]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for row in cmp["rows"]:
            for k, (run, r) in enumerate(zip(cmp["runs"], row["runs"])):
                if r is None:
                    continue
                ci = lambda key: r.get(key) or (None, None)  # noqa: E731
                line = [row["object"], row["method"], run, r.get("episodes", ""), r["lift_rate"], *ci("lift_ci95"),
                        r["task_rate"], *ci("task_ci95"), r["mean_probes"], *ci("probes_ci95")]
                p = row["paired"][k - 1] if k > 0 else None
                t, li = (p["task_success"], p["lift_success"]) if p else (None, None)
                line += [t["episodes"] if t else None]
                for d in (t, li):
                    line += [d["difference"], *d["difference_ci95"], d["p_mcnemar"]] if d else [None] * 4
                w.writerow(["" if v is None else v for v in line])
