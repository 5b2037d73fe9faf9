"""``dagrd demo`` (the recovery loop on a synthetic shape) and ``dagrd twin-demo`` (one sweep and
one grasp in the twin)."""

from __future__ import annotations

import json
import math

from dagrd.config import CONTACT_MODELS, PlannerConfig
from dagrd.oracle import CONTACT_REPORTS
from dagrd.policies import POLICIES
from dagrd.shapes import SHAPES
from sim_twin.objects import OBJECT_NAMES

from trials.episodes.executor import CONTACT_POSITIONS
from trials.cli.common import positive_int


def run_demo_command(args) -> int:
    from trials.episodes.demo import run_demo

    cfg = PlannerConfig().with_overrides(belief={"contact_model": args.contact_model})
    print(f"geometric demo: shape={args.shape} method={args.method} episodes={args.episodes} "
          f"seed={args.seed} contacts={args.contact_report} contact_model={args.contact_model}")
    lifts = tasks = 0
    probes_on_lift = []
    for ep in run_demo(args.shape, args.method, args.episodes, args.seed, contact_report=args.contact_report, cfg=cfg):
        r, ev, p = ep.result, ep.evaluation, ep.perturbation
        lifts += r.lifted
        tasks += ev["task_success"]
        if r.lifted:
            probes_on_lift.append(r.probes)
        if args.json:
            print(json.dumps({"episode": ep.episode, "perturbation": p.tolist(), **r.to_dict(), **ev}))
            continue
        seq = " ".join(("H" if s.outcome.get("hit") else "m") for s in r.steps if s.kind == "probe")
        cov = r.steps[-1].coverage
        print(f"  ep {ep.episode:2d}  dx {p[0] * 1000:+6.1f} mm  dy {p[1] * 1000:+6.1f} mm  "
              f"dyaw {math.degrees(p[2]):+6.1f} deg | probes {r.probes:2d} [{seq:<s}] "
              f"coverage {'-' if cov is None else f'{cov:.2f}'} | "
              f"{'LIFT' if r.lifted else 'fail'} {'TASK' if ev['task_success'] else ''}"
              f" (grasp error {ev['pos_err'] * 1000:.1f} mm, {math.degrees(ev['yaw_err']):.1f} deg)")
    n = args.episodes
    mean_p = sum(probes_on_lift) / len(probes_on_lift) if probes_on_lift else float("nan")
    print(f"summary: lift {lifts}/{n} ({100 * lifts / n:.0f}%), task {tasks}/{n} ({100 * tasks / n:.0f}%), "
          f"mean probes over lifts {mean_p:.2f}")
    return 0


def run_twin_demo_command(args) -> int:
    from trials.episodes.twin_demo import run_twin_demo

    run_twin_demo(args.object, seed=args.seed, perturbation=args.perturbation,
                  contact_position=args.contact_position, viewer=args.viewer)
    return 0


def add_parsers(sub) -> None:
    demo = sub.add_parser("demo", help="run the recovery loop on a synthetic shape (geometric oracle, no physics)")
    demo.add_argument("--shape", default="hammer-t", choices=sorted(SHAPES), help="the synthetic shape")
    demo.add_argument("--method", default="da-grd-pi", choices=list(POLICIES), help="the recovery method")
    demo.add_argument("--episodes", type=positive_int, default=5, help="how many episodes")
    demo.add_argument("--seed", type=int, default=0, help="seeds the perturbations and the planner")
    demo.add_argument("--contact-report", default="exact", choices=CONTACT_REPORTS,
                      help="what the oracle's sensor reports: the exact contact point or only the pad centre")
    demo.add_argument("--contact-model", default=PlannerConfig().belief.contact_model, choices=CONTACT_MODELS,
                      help="how the belief matches contacts: projected to xy (paper) or with heights")
    demo.add_argument("--json", action="store_true", help="one JSON object per episode instead of a table")
    demo.set_defaults(func=run_demo_command)
    twin = sub.add_parser("twin-demo", help="in the MuJoCo twin: capture, hide a perturbation, one sweep and "
                                            "one grasp, and print what was sensed")
    twin.add_argument("--object", default="hammer", choices=OBJECT_NAMES, help="the twin object")
    twin.add_argument("--seed", type=int, default=0, help="seeds the perturbation and the twin's noise")
    twin.add_argument("--perturbation", default="random", choices=("random", "none"),
                      help="random: a hidden displacement drawn from the seed; none: the object is not moved")
    twin.add_argument("--contact-position", default="pad", choices=CONTACT_POSITIONS,
                      help="what a lateral contact reports: the pad centre (as the hardware) or the exact point")
    twin.add_argument("--viewer", action="store_true", help="open MuJoCo's passive viewer (needs a display)")
    twin.set_defaults(func=run_twin_demo_command)
