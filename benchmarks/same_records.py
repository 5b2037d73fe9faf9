"""Whether two runs of the same episodes logged the same records, timings aside: what a change
that must not move the twin's figures is checked with (``dagrd report OLD NEW`` shows the figures).

    python benchmarks/same_records.py runs/before runs/after

A key the newer schema writes as null where the older log has none, and the perturbation's
``mode`` and the ``backend`` (both written since the one runner), are not differences.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from trials.results.log import episode_key, read_records, without_timings


def comparable(rec: dict, other: dict) -> dict:
    r = without_timings(rec)
    r = {k: v for k, v in r.items() if not (v is None and k not in other)}
    r.pop("backend", None)
    if r.get("perturbation"):
        r["perturbation"] = {k: v for k, v in r["perturbation"].items() if k != "mode"}
    return r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    args = ap.parse_args(argv)
    old = {episode_key(r): r for r in read_records(args.old / "episodes.jsonl")}
    new = {episode_key(r): r for r in read_records(args.new / "episodes.jsonl")}
    both = sorted(set(old) & set(new))
    differ = []
    for key in both:
        a, b = comparable(old[key], new[key]), comparable(new[key], old[key])
        if a != b:
            differ.append((key, sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))))
    for (obj, method, k), keys in differ:
        print(f"  {obj}:{method}:{k} differs in {', '.join(keys)}")
    only = len(set(old) ^ set(new))
    print(f"{len(both)} episodes in both runs, {len(differ)} differ (timings aside)"
          + (f"; {only} in one run only" if only else ""))
    print(json.dumps({"episodes": len(both), "differ": len(differ), "one_run_only": only}))
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
