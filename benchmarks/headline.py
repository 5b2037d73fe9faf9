"""The README's headline tables from one benchmark run: overall figures with their intervals
(strict TCS first), per-object strict TCS, the ablation against DA-GRD-PI on the same
episodes, and the cameras' registration error per object.

    dagrd bench --methods all,ablation ... --seed 23 --out runs/headline-seed23
    python benchmarks/headline.py runs/headline-seed23 [--episodes K] [--write docs/results.md]

``--episodes K`` keeps episodes 0..K-1 only, so that a run stopped part-way is reported on the
episodes every object and method finished. ``--write PAGE`` puts the tables into the docs page
between its ``<!-- headline:begin -->`` and ``<!-- headline:end -->`` lines (the results page
is written from a run, not by hand), leaving the rest of the page as it is.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from dagrd.policies import ABLATION, ADDITIONS, MAIN_METHODS
from trials.results.log import read_log
from trials.results.report import PAPER, _ci, summarize


def _cell(row: dict | None, key: str, ci: str, probes: bool = False) -> str:
    if row is None or row.get(key) is None:
        return "–"
    return _ci(row[key], row.get(ci), 1.0, "{:.2f}") if probes else _ci(row[key], row.get(ci))


def tables(records: list[dict]) -> str:
    s = summarize(records)
    overall = {o["method"]: o for o in s["overall"]}
    cells = {(r["method"], r["object"]): r for r in s["results"]}
    objects = sorted({r["object"] for r in s["results"]})
    n = {m: sum(r["episodes"] for r in s["results"] if r["method"] == m) for m in overall}
    out = ["| method | episodes | lift % | TCS % strict | TCS % mod symmetry | probes | paper lift / TCS / probes |",
           "|---|---:|---|---|---|---|---|"]
    for m in [m for m in MAIN_METHODS if m in overall]:
        o, p = overall[m], PAPER.get(m)
        paper = "–" if p is None else f"{p[0]} / {p[1]}" + (f" / {p[2]}" if p[2] else "")
        out.append(f"| {m} | {n[m]} | {_cell(o, 'lift_rate', 'lift_ci95')} | **{_cell(o, 'task_rate', 'task_ci95')}** | "
                   f"{_cell(o, 'task_rate_symmetric', 'task_symmetric_ci95')} | {_cell(o, 'mean_probes', 'probes_ci95', True)} "
                   f"| {paper} |")
    main = [m for m in ("lgws-a", "da-grd-pi-paper", "da-grd-ps-paper", "da-grd-pi", "da-grd-ps") if m in overall]
    out += ["", "Per object, strict TCS % [95 %] (lift %, mean probes):", "",
            "| object | " + " | ".join(main) + " |", "|---" * (len(main) + 1) + "|"]
    for ob in objects:
        row = []
        for m in main:
            r = cells.get((m, ob))
            row.append("–" if r is None else f"{_ci(r['task_rate'], r['task_ci95'])} ({100 * r['lift_rate']:.0f}, "
                       + ("–" if r["mean_probes"] is None else f"{r['mean_probes']:.2f}") + ")")
        out.append(f"| {ob} | " + " | ".join(row) + " |")
    abl = [m for m in ABLATION if m in overall]
    if len(abl) > 1:
        what = {f"da-grd-pi-{k}": w for k, (w, _) in ADDITIONS.items()}
        what.update({"da-grd-pi": "as built", "da-grd-pi-paper": "every addition above off (the paper's algorithm)"})
        pair = {(c["b"], c["metric"]): c for c in s["paired"] if c["a"] == "da-grd-pi"}
        out += ["", "Ablation (DA-GRD-PI, the same episodes; paired difference PI minus the variant, in points):", "",
                "| variant | what | lift % | TCS % strict | probes | PI − variant, TCS | PI − variant, lift |",
                "|---|---|---|---|---|---|---|"]
        for m in abl:
            o = overall[m]
            t, lf = pair.get((m, "task_success")), pair.get((m, "lift_success"))
            diff = (lambda c: "–" if c is None else f"{_ci(c['difference'], c['difference_ci95'])} (p {c['p_mcnemar']:.2g})")
            out.append(f"| {m} | {what.get(m, '')} | {_cell(o, 'lift_rate', 'lift_ci95')} | {_cell(o, 'task_rate', 'task_ci95')} "
                       f"| {_cell(o, 'mean_probes', 'probes_ci95', True)} | {diff(t)} | {diff(lf)} |")
    others = [c for c in s["paired"] if c["a"] != "da-grd-pi" or not c["b"].startswith("da-grd-pi-")]
    if others:
        out += ["", "Paired comparisons on the same episodes (a − b in points):", "",
                "| a | b | metric | episodes | a − b [95 %] | only a | only b | McNemar p |", "|---|---|---|---:|---|---:|---:|---:|"]
        for c in others:
            out.append(f"| {c['a']} | {c['b']} | {c['metric'].replace('_success', '')} | {c['episodes']} | "
                       f"{_ci(c['difference'], c['difference_ci95'])} | {c['a_only']} | {c['b_only']} | {c['p_mcnemar']:.2g} |")
    regs, seen = {}, set()
    for r in records:  # every method of an episode sees the same perturbation: count it once
        e = (r.get("perturbation_measured") or {}).get("error")
        if e is not None and (r["object"], r["episode"]) not in seen:
            seen.add((r["object"], r["episode"]))
            regs.setdefault(r["object"], []).append(e)
    if regs:
        out += ["", "The perturbation as the cameras measured it, against the truth (each episode once):", "",
                "| object | episodes | position error median / max, mm | yaw error median / max, deg |", "|---|---:|---|---|"]
        for ob in sorted(regs):
            pos = sorted(e["pos_m"] for e in regs[ob])
            yaw = sorted(e["yaw_rad"] for e in regs[ob] if e["yaw_rad"] is not None)
            y = "not resolvable (every turn)" if not yaw else \
                f"{math.degrees(yaw[len(yaw) // 2]):.2f} / {math.degrees(yaw[-1]):.2f}"
            out.append(f"| {ob} | {len(pos)} | {1000 * pos[len(pos) // 2]:.2f} / {1000 * pos[-1]:.2f} | {y} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a bench --out directory")
    ap.add_argument("--episodes", type=int, help="keep episodes 0..K-1 only")
    ap.add_argument("--write", type=Path, metavar="PAGE", help="write the tables into this docs page, between its markers")
    args = ap.parse_args()
    records = read_log(args.run)
    if args.episodes is not None:
        records = [r for r in records if r["episode"] < args.episodes]
    text = tables(records)
    if args.write is None:
        print(text)
        return
    page = args.write.read_text()
    begin, end = "<!-- headline:begin -->", "<!-- headline:end -->"
    if page.count(begin) != 1 or page.count(end) != 1 or page.index(begin) > page.index(end):
        raise SystemExit(f"--write: {args.write} needs one {begin} line and one {end} line after it")
    head, rest = page.split(begin)
    args.write.write_text(f"{head}{begin}\n\n{text.strip()}\n\n{end}{rest.split(end, 1)[1]}")
    print(f"wrote the tables of {args.run} ({len(records)} episodes) into {args.write}")


if __name__ == "__main__":
    main()
