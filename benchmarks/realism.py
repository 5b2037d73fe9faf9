"""What the lab's world costs: the paper's table in the twin under the ``lab`` realism profile
beside ``nominal`` on the same episodes, and the sensitivity table (DA-GRD-PI with each factor
alone at its lab level, against nominal on the same episodes), so the lab knows what to fix first.

    python benchmarks/realism.py --seed 11 --episodes 10 --out runs/realism-seed11
    python benchmarks/realism.py --out runs/realism-seed11 --tables-only

Each setting is one ``dagrd bench`` run in OUT/<setting> (nominal, lab, lab-<factor>); a stopped
run resumes where it stopped. The tables go to OUT/realism.md and the console. Options:
``--methods`` for the table (default the paper's five), ``--factors`` for the sensitivity table
(default all; ``none`` skips it), ``--sensitivity-episodes`` (fewer episodes for the factors'
runs), ``--realism-file`` for a lab's own profile, ``--workers``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim_twin.objects import OBJECT_NAMES
from sim_twin.realism import FACTORS, load_profile
from trials.episodes.bench import KNOWN_METHODS, METHOD_GROUPS, parse_list, run_bench
from trials.results.log import read_log
from trials.results.evaluate import paired
from trials.episodes.spec import TrialSpec
from trials.results.report import PAPER, _ci, summarize

PAPER_METHODS = ("ag", "lgws", "lgws-a", "da-grd-pi", "da-grd-ps")
SENSITIVITY_METHOD = "da-grd-pi"


def settings(factors) -> list[tuple[str, str, tuple[str, ...]]]:
    """(directory, profile, factors) per run."""
    return [("nominal", "nominal", ()), ("lab", "lab", ())] + [(f"lab-{f}", "lab", (f,)) for f in factors]


def _row(o: dict | None) -> str:
    if o is None:
        return "– | – | –"
    p = "–" if o["mean_probes"] is None else _ci(o["mean_probes"], o["probes_ci95"], 1.0, "{:.2f}")
    return f"{_ci(o['lift_rate'], o['lift_ci95'])} | **{_ci(o['task_rate'], o['task_ci95'])}** | {p}"


def _diff(records_a, records_b, method, key) -> str:
    """``a`` minus ``b`` in points on the same episodes, with its paired interval."""
    tag = [dict(r, method="a") for r in records_a if r["method"] == method]
    tag += [dict(r, method="b") for r in records_b if r["method"] == method]
    c = paired(tag, "a", "b", key)
    if c is None:
        return "–"
    lo, hi = c["difference_ci95"]
    return f"{100 * c['difference']:+.1f} [{100 * lo:+.0f}, {100 * hi:+.0f}]"


def tables(out: Path, factors, methods) -> str:
    runs = {name: read_log(out / name) for name, _, _ in settings(factors) if (out / name / "episodes.jsonl").is_file()}
    summ = {name: {o["method"]: o for o in summarize(recs)["overall"]} for name, recs in runs.items()}
    lines = ["## The paper's table: nominal twin and lab realism, the same episodes", "",
             "| method | nominal lift % | nominal TCS % strict | nominal probes | lab lift % | lab TCS % strict | "
             "lab probes | lab − nominal, TCS | lab − nominal, lift | paper sim lift / TCS |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for m in methods:
        nom, lab = summ.get("nominal", {}).get(m), summ.get("lab", {}).get(m)
        if nom is None and lab is None:
            continue
        p = PAPER.get(m)
        d_task = _diff(runs.get("lab", []), runs.get("nominal", []), m, "task_success")
        d_lift = _diff(runs.get("lab", []), runs.get("nominal", []), m, "lift_success")
        lines.append(f"| {m} | {_row(nom)} | {_row(lab)} | {d_task} | {d_lift} | "
                     f"{'–' if p is None else f'{p[0]} / {p[1]}'} |")
    lab_cells = [r for r in summarize(runs["lab"])["results"] if r["method"] == SENSITIVITY_METHOD] if "lab" in runs else []
    if lab_cells:
        lines += ["", f"{SENSITIVITY_METHOD} under lab, per object: lift % (TCS %, probes)", "",
                  "| " + " | ".join(r["object"] for r in lab_cells) + " |", "|---" * len(lab_cells) + "|",
                  "| " + " | ".join(f"{100 * r['lift_rate']:.0f} ({100 * r['task_rate']:.0f}, "
                                    + ("–" if r["mean_probes"] is None else f"{r['mean_probes']:.1f}") + ")"
                                    for r in lab_cells) + " |"]
    sens = [(f, summ.get(f"lab-{f}", {}).get(SENSITIVITY_METHOD)) for f in factors]
    if any(o is not None for _, o in sens):
        # the sensitivity runs may have fewer episodes than the table's: nominal and lab on theirs
        ran = {(r["object"], r["episode"]) for f, _ in sens for r in runs.get(f"lab-{f}", [])}
        nom = [r for r in runs.get("nominal", []) if (r["object"], r["episode"]) in ran]
        lab = [r for r in runs.get("lab", []) if (r["object"], r["episode"]) in ran]

        def pi(recs):
            return {o["method"]: o for o in summarize(recs)["overall"]}.get(SENSITIVITY_METHOD) if recs else None
        lines += ["", f"## Sensitivity: {SENSITIVITY_METHOD} with one factor at its lab level, the rest nominal", "",
                  f"On the {len(ran)} (object, episode) pairs the factor runs share.", "",
                  "| factor | lift % | TCS % strict | probes | − nominal, TCS | − nominal, lift |", "|---|---|---|---|---|---|",
                  f"| none (nominal) | {_row(pi(nom))} | – | – |"]
        for f, o in sens:
            if o is None:
                continue
            recs = runs[f"lab-{f}"]
            lines.append(f"| {f} | {_row(o)} | {_diff(recs, nom, SENSITIVITY_METHOD, 'task_success')} | "
                         f"{_diff(recs, nom, SENSITIVITY_METHOD, 'lift_success')} |")
        lines.append(f"| all (lab) | {_row(pi(lab))} | {_diff(lab, nom, SENSITIVITY_METHOD, 'task_success')} | "
                     f"{_diff(lab, nom, SENSITIVITY_METHOD, 'lift_success')} |")
    n = {name: len(recs) for name, recs in runs.items()}
    lines += ["", "Episodes per run: " + ", ".join(f"{k} {v}" for k, v in n.items()) + ". Differences are in points "
              "with a paired bootstrap interval over the same (object, episode)."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--objects", default="all")
    ap.add_argument("--methods", default=",".join(PAPER_METHODS))
    ap.add_argument("--factors", default="all", help="comma-separated, all, or none")
    ap.add_argument("--sensitivity-episodes", type=int, help="episodes per object of each factor's run "
                                                             "(default --episodes; compared on the episodes they share)")
    ap.add_argument("--realism-file", help="a lab's own profile instead of the built-in lab")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--tables-only", action="store_true", help="write the tables from the runs already in --out")
    a = ap.parse_args(argv)
    try:
        objects = parse_list(a.objects, OBJECT_NAMES, "--objects")
        methods = parse_list(a.methods, KNOWN_METHODS, "--methods", METHOD_GROUPS)
        factors = [] if a.factors == "none" else parse_list(a.factors, FACTORS, "--factors")
        load_profile("lab", a.realism_file)
    except ValueError as e:
        print(f"realism benchmark: {e}", file=sys.stderr)
        return 2
    if not a.tables_only:
        for name, profile, only in settings(factors):
            ms = methods if not only else [SENSITIVITY_METHOD]
            n = a.episodes if not only else (a.sensitivity_episodes or a.episodes)
            print(f"== {name}: {', '.join(ms)}, {n} episodes x {len(objects)} objects, seed {a.seed}", flush=True)
            base = TrialSpec(objects[0], ms[0], n, a.seed, realism=profile,
                             realism_file=a.realism_file if profile == "lab" else None, realism_factors=only)
            run_bench(objects, ms, n, a.seed, a.workers, a.out / name, resume=(a.out / name).exists(),
                      base=base, progress=sys.stderr.isatty())
    text = tables(a.out, factors, methods)
    (a.out / "realism.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
