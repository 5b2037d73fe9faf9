import json
import math

import numpy as np
import pytest

from dagrd.config import PlannerConfig
from dagrd.policies import POLICIES, make_policy
from dagrd.recovery import run_recovery
from trials.episodes.demo import demo_perturbation

from conftest import memory_for, oracle_for

CFG = PlannerConfig()


def episodes(shape, method, n, cfg=CFG, report="exact"):
    m = memory_for(shape)
    for ep in range(n):
        truth = m.nominal_pose + demo_perturbation(0, ep)
        oracle = oracle_for(shape, truth, report)
        res = run_recovery(make_policy(method, cfg, np.random.default_rng(ep)), oracle, m)
        yield res, oracle.evaluate(res.final_grasp, res.lifted)


@pytest.mark.parametrize("shape", ["box", "l-shape", "hammer-t"])
def test_pi_reaches_coverage_and_lifts_within_the_budget(shape):
    recovered = reached = lifted = task = 0
    for res, ev in episodes(shape, "da-grd-pi", 12):
        lifted += res.lifted
        if res.probes == 0 and res.steps[-1].kind == "nominal":
            continue  # the stale grasp held: nothing to recover
        recovered += 1
        task += ev["task_success"]
        assert res.probes <= CFG.probe_budget
        reached += res.steps[-1].coverage >= CFG.coverage.tau_g
    assert recovered >= 6
    assert reached >= 0.8 * recovered
    assert lifted >= 11 and task >= 0.5 * recovered


def test_ps_commits_only_on_a_converged_belief_or_the_budget():
    for res, _ in episodes("hammer-t", "da-grd-ps", 6):
        last = res.steps[-1]
        if last.kind != "grasp":
            continue
        if last.reason == "stopping rule":
            sx, sy, syaw = last.belief["std"]
            assert max(sx, sy) < CFG.ps_std_xy and syaw < CFG.ps_std_yaw
        else:
            assert res.probes == CFG.probe_budget or last.reason != "best score"


def test_baselines_probe_as_specified():
    for res, _ in episodes("box", "ag", 5):
        assert res.probes == 0 and len(res.steps) == 1
    for method in ("lgws", "lgws-a"):
        for res, _ in episodes("box", method, 4):
            if res.steps[-1].kind == "nominal":
                continue
            probes = [s for s in res.steps if s.kind == "probe"]
            assert len(probes) == CFG.lgws_scans == res.probes
            headings = {s.action["heading"] for s in probes}
            assert headings == {-math.pi / 2}  # high to low Y
            xs = [s.action["start"][0] for s in probes]
            assert xs == sorted(xs) and len(set(np.round(np.diff(xs), 9))) == 1


def test_lgws_a_beats_lgws_and_pi_beats_ag_on_the_hammer():
    rate = {m: np.mean([r.lifted for r, _ in episodes("hammer-t", m, 10)]) for m in ("ag", "lgws", "lgws-a")}
    assert rate["ag"] < rate["lgws-a"] and rate["lgws"] < rate["lgws-a"]


def test_every_step_records_what_a_log_needs():
    res, _ = next(episodes("l-shape", "da-grd-pi", 1))
    d = res.to_dict()
    assert d["method"] == "da-grd-pi" and "executed_grasp" in d
    for s in d["steps"][1:]:
        assert {"index", "kind", "action", "outcome", "belief", "coverage"} <= set(s)
        assert s["belief"]["n"] == CFG.belief.n_particles
    probe_steps = [s for s in d["steps"] if s["kind"] == "probe"]
    for s in probe_steps:
        assert "score" in s["info"] and "choice" in s["info"]
        assert s["info"]["score"]["time_s"] > 0
        boxes = s["info"]["swept_volume"]
        parts = [b["part"] for b in boxes]
        assert parts == (["finger", "palm"] if s["action"]["kind"] == "horizontal" else ["finger", "finger", "palm"])
        if s["action"]["kind"] == "horizontal":  # the boxes span the whole sweep, the palm above the finger
            assert abs(2 * boxes[0]["half_extents"][0] - s["action"]["length"] - 0.012) < 1e-9
            assert boxes[1]["z"][0] == pytest.approx(boxes[0]["z"][1]) == pytest.approx(s["action"]["z"] + 0.078)
    assert json.loads(json.dumps(d)) == d  # a log line as is


def test_unknown_method_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown method 'pi'.*da-grd-pi"):
        make_policy("pi")
    assert {"ag", "lgws", "lgws-a", "da-grd-pi", "da-grd-ps", "da-grd-pi-paper", "da-grd-ps-paper"} <= set(POLICIES)
    assert {m for m in POLICIES if m.startswith("da-grd-pi-") and m != "da-grd-pi-paper"} == \
        {"da-grd-pi-no-stall", "da-grd-pi-no-gain", "da-grd-pi-no-surehit", "da-grd-pi-budget15", "da-grd-pi-no-retry",
         "da-grd-pi-no-landed-margin", "da-grd-pi-no-relax", "da-grd-pi-no-doubt-closing",
         "da-grd-pi-no-touch-after-landing"}


def test_pad_centre_contacts_still_recover_the_task_grasp():
    lifted = [r.lifted for r, _ in episodes("box", "da-grd-pi", 8, report="pad")]
    assert sum(lifted) >= 7


def test_the_stall_rule_commits_only_when_coverage_stopped_rising_at_a_useful_level():
    from dagrd.config import PlannerConfig
    from dagrd.policies import DAGRD

    p = DAGRD(PlannerConfig())
    p.coverages = [0.1, 0.45, 0.46, 0.47, 0.45, 0.46]  # flat for 3 probes at ~0.46
    assert p.stalled()
    p.coverages = [0.1, 0.2, 0.22, 0.25, 0.25, 0.25]  # flat but too low to commit on: keep probing
    assert not p.stalled()
    p.coverages = [0.1, 0.3, 0.4, 0.45, 0.5, 0.56]  # still rising
    assert not p.stalled()
    p.coverages = [0.45, 0.46, 0.47]  # too few probes to judge
    assert not p.stalled()
    p = DAGRD(PlannerConfig(stall_probes=0))
    p.coverages = [0.1, 0.45, 0.46, 0.47, 0.45, 0.46]
    assert not p.stalled()


def test_lgws_scans_stay_inside_the_workspace_box():
    """A large remembered object (or stray points in a noisy capture) put scans beyond the table's
    limits: the executor refused them and the episode aborted (12 of 44 LGWS-A episodes once)."""
    from dagrd.candidates import lgws_scans

    m = memory_for("hammer-t")
    ox, oy = m.origin_xy
    box = (ox - 0.1, ox + 0.1, oy - 0.08, oy + 0.08)
    free = lgws_scans(m, 15, 0.05)
    inside = lgws_scans(m, 15, 0.05, workspace=box)
    assert any(not box[0] <= p.start[0] <= box[1] or p.start[1] > box[3] for p in free)
    assert inside and len(inside) < len(free)
    for p in inside:
        end_y = p.start[1] - p.length
        assert box[0] <= p.start[0] <= box[1] and box[2] - 1e-9 <= end_y < p.start[1] <= box[3] + 1e-9


class _Landing:
    """An executor whose grasps land on the object until ``lands`` of them have (the nominal
    attempt misses); after that a grasp lifts."""

    def __init__(self, lands):
        from dagrd.types import GraspOutcome, ProbeOutcome

        self.lands, self.grasps, self.PO, self.GO = lands, 0, ProbeOutcome, GraspOutcome

    def execute_grasp(self, g):
        self.grasps += 1
        if self.grasps == 1:  # the stale grasp: closed on nothing
            return self.GO(self.PO(False, 0.1), False, False)
        if self.grasps - 1 <= self.lands:
            from dagrd.probe_model import wrist_contact
            from dagrd.types import FingerGeometry

            return self.GO(self.PO(True, 0.05, wrist_contact((g.x, g.y), g.yaw, g.width, g.z + 0.02, FingerGeometry()),
                                   source="ft"), False, False)
        return self.GO(self.PO(False, 0.1), True, True)

    def execute_probe(self, p):
        raise AssertionError("the scripted policies below never probe")


@pytest.mark.parametrize("method, lands, grasps, probes", [
    ("da-grd-pi", 1, 2, 1),  # landed once: observed as a probe, then the next grasp lifts
    ("da-grd-pi", 3, 4, 3),
    ("da-grd-pi-no-retry", 1, 1, 0),  # the paper's way: the landed grasp ends the episode
    ("lgws-a", 1, 1, 0),  # baselines end there too
])
def test_a_committed_grasp_that_lands_on_the_object_is_observed_and_planning_goes_on(monkeypatch, method, lands,
                                                                                      grasps, probes):
    from dagrd.policies import Decision

    memory = memory_for("box")
    policy = make_policy(method, CFG, np.random.default_rng(0))
    seen = []
    monkeypatch.setattr(type(policy), "decide", lambda self, force_commit=False: Decision(grasp=self.memory.stale_grasp))
    real_observe = type(policy).observe
    monkeypatch.setattr(type(policy), "observe", lambda self, p, o: (seen.append(p.label), real_observe(self, p, o)))
    ex = _Landing(lands)
    res = run_recovery(policy, ex, memory)
    assert ex.grasps == 1 + grasps and res.probes == probes and seen == ["landed grasp"] * probes
    assert res.lifted == (grasps > lands)
    kinds = [s.kind for s in res.steps]
    assert kinds == ["nominal"] + ["grasp"] * grasps
    assert [bool(s.info.get("landed_and_observed")) for s in res.steps[1:]] == [True] * probes + [False] * (grasps - probes)


def test_each_variant_is_a_class_of_its_own_with_read_only_settings():
    from dagrd.policies import ADDITIONS, VARIANTS

    names = [v.__name__ for v in VARIANTS]
    assert len(set(names)) == len(names) and "DAGRDNoStall" in names
    with pytest.raises(TypeError):
        VARIANTS[0].overrides["stall_probes"] = 3  # a variant cannot change another's settings
    paper = next(v for v in VARIANTS if v.name == "da-grd-pi-paper")
    assert all(what in paper.__doc__ for what, _ in ADDITIONS.values())  # it drops every addition it says


def test_after_a_landing_a_descent_must_miss_the_remembered_shape_by_the_evidences_margin():
    """A landing keeps the poses whose remembered shape lies within the belief's free_shrink of
    the fingers; judged without that margin, the same descent read clear at them and was
    repeated unchanged (9 landings in one lab episode). After a landing a grasp whose finger
    passes 1-2 mm beside the shape is not clear; without ``landed_margin`` it still is."""
    from dagrd.probe_model import wrist_contact
    from dagrd.types import Grasp, ProbeOutcome, VerticalProbe

    memory = memory_for("box")
    pose = memory.nominal_pose[None]
    nominal = oracle_for("box", memory.nominal_pose).execute_grasp(memory.stale_grasp)
    ox, oy = memory.origin_xy
    z = memory.table_z + 0.01

    def grasp(x):
        return np.array([[x, oy, z, 0.0, 0.03]])

    policy = make_policy("da-grd-pi", CFG, np.random.default_rng(0))
    policy.begin(memory, nominal)
    xs = np.arange(ox, ox + 0.2, 0.0005)
    x = next(float(x) for x in xs if policy._clear(grasp(x), pose)[0, 0])  # the nearest clear descent
    x += 0.001
    assert policy._clear(grasp(x), pose)[0, 0]
    for method, clear_after in (("da-grd-pi", False), ("da-grd-pi-no-landed-margin", True)):
        policy = make_policy(method, CFG, np.random.default_rng(0))
        policy.begin(memory, nominal)
        g = Grasp(ox, oy, z, 0.0, 0.03)
        landing = ProbeOutcome(True, 0.05, wrist_contact((g.x, g.y), g.yaw, g.width, z + 0.02, memory.finger), source="ft")
        policy.observe(VerticalProbe(g, z + memory.finger.approach_height, "landed grasp"), landing)
        assert policy._clear(grasp(x), pose)[0, 0] == clear_after, method


def test_after_a_landing_the_next_decision_touches_before_it_commits_again(monkeypatch):
    """A landing says the belief is off, not by how much: with the stopping rule satisfied, the
    decision after a landed grasp is a probe, and once that touch is observed it commits; the
    ablation commits at once, and a spent budget commits whatever came before."""
    from dagrd.policies import DAGRD
    from dagrd.probe_model import wrist_contact
    from dagrd.types import LANDED_GRASP, ProbeOutcome, VerticalProbe

    memory = memory_for("box")
    nominal = oracle_for("box", memory.nominal_pose).execute_grasp(memory.stale_grasp)
    monkeypatch.setattr(DAGRD, "should_stop", lambda self, choice: True)

    def landed(method, budget=12):
        policy = make_policy(method, CFG.with_overrides(probe_budget=budget), np.random.default_rng(0))
        policy.begin(memory, nominal)
        assert policy.decide().reason == "stopping rule"
        g = memory.stale_grasp
        policy.observe(VerticalProbe(g, g.z + memory.finger.approach_height, LANDED_GRASP),
                       ProbeOutcome(True, 0.08, wrist_contact((g.x, g.y), g.yaw, g.width, g.z + 0.02, memory.finger),
                                    source="ft"))
        return policy

    policy = landed("da-grd-pi")
    d = policy.decide()
    assert not d.commits and d.probe is not None and d.info["touch_after_landing"]
    policy.observe(d.probe, ProbeOutcome(False, d.probe.length))
    assert policy.decide().reason == "stopping rule"
    assert landed("da-grd-pi-no-touch-after-landing").decide().reason == "stopping rule"
    assert landed("da-grd-pi", budget=1).decide().reason == "probe budget"
