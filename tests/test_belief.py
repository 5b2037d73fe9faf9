"""Belief updates keep the true pose and reject what the evidence contradicts."""

import math

import numpy as np
import pytest

from dagrd.belief import Belief
from dagrd.candidates import horizontal_candidates, vertical_candidates
from dagrd.config import BeliefConfig, PlannerConfig
from dagrd.candidates import lgws_scans
from dagrd.se2 import wrap_angle
from dagrd.types import ContactObservation, HorizontalProbe, ProbeOutcome

from conftest import memory_for, oracle_for, random_truth

CFG = PlannerConfig()


def _scaled(poses, symmetric_yaw):
    """Pose coordinates in which 1 mm and 1 degree weigh the same."""
    yaw = np.zeros(len(poses)) if symmetric_yaw else np.degrees(wrap_angle(poses[:, 2]))
    return np.column_stack((poses[:, 0] * 1000, poses[:, 1] * 1000, yaw))


def near_truth(belief: Belief, truth, symmetric_yaw: bool) -> bool:
    """Some hypothesis is about as close to the truth as the particles are to each other
    (at least 15 mm / 15 deg): a belief that drifted off the truth fails this."""
    from scipy.spatial import cKDTree

    p = _scaled(belief.poses, symmetric_yaw)
    diff = _scaled(belief.poses - np.asarray(truth), symmetric_yaw)
    nn = cKDTree(p).query(p, k=2)[0][:, 1]
    return bool(np.linalg.norm(diff, axis=1).min() <= max(15.0, 2.5 * np.median(nn)))


def start_belief(name, truth, rng, cfg: BeliefConfig = CFG.belief, report="exact"):
    m = memory_for(name)
    oracle = oracle_for(name, truth, report)
    b = Belief(m.model, m.nominal_pose, cfg, rng)
    nominal = oracle.execute_grasp(m.stale_grasp)
    b.apply_grasp_outcome(m.stale_grasp, nominal, m.finger, m.approach_z)
    return m, oracle, b, nominal


def assert_all_particles_agree(b: Belief):
    """Every particle lies in the support, in no stored free space, and explains every contact."""
    ok, loglik = b.check(b.poses)
    assert ok.all()
    # Updates check the particles against new evidence only; what they carry is what a full check gives.
    assert np.allclose(loglik, b.loglik, atol=1e-9)
    assert len(b.poses) == b.cfg.n_particles
    assert math.isclose(b.weights.sum(), 1.0)


@pytest.mark.parametrize("report", ["exact", "pad"])
@pytest.mark.parametrize("seed", range(4))
def test_random_probe_sequences_keep_the_truth(shape_name, seed, report):
    rng = np.random.default_rng(seed)
    m = memory_for(shape_name)
    truth = random_truth(m, rng)
    m, oracle, b, nominal = start_belief(shape_name, truth, rng, report=report)
    symmetric = shape_name == "torus"
    if nominal.lifted:
        return
    assert b.check(truth[None])[0][0], "the nominal attempt's evidence rejected the true pose"
    assert near_truth(b, truth, symmetric)
    explored = np.zeros(m.geometry.n_patches)
    for step in range(6):
        probes = horizontal_candidates(b.poses, b.weights, m, explored, CFG.candidates)
        probes += vertical_candidates(b.poses, b.weights, m, CFG.candidates, CFG.coverage)
        probe = probes[rng.integers(len(probes))]
        outcome = oracle.execute_probe(probe)
        b.update(probe, outcome)
        assert b.unexplained == 0
        assert b.check(truth[None])[0][0], f"step {step}: {probe.label} ({outcome.hit}) rejected the true pose"
        assert_all_particles_agree(b)
        assert near_truth(b, truth, symmetric), f"step {step}: no hypothesis near the truth"


def test_a_miss_rejects_every_hypothesis_it_contradicts():
    rng = np.random.default_rng(0)
    m = memory_for("box")
    b = Belief(m.model, m.nominal_pose, CFG.belief, rng)
    b.initialise()
    probe = lgws_scans(m, 15, 0.05)[11]  # through the nominal object, near its +x end
    before_hit, _ = m.model.hits(b.poses, [probe], shrink=CFG.belief.free_shrink)
    assert before_hit.mean() > 0.3
    b.update(probe, ProbeOutcome(False, probe.length))
    hit, _ = m.model.hits(b.poses, [probe], shrink=CFG.belief.free_shrink)
    assert not hit.any()
    assert_all_particles_agree(b)
    # The nominal pose lies right across the scan: a miss must have rejected it for good.
    assert not b.check(m.nominal_pose[None])[0][0]


def test_free_space_is_reapplied_to_later_hypotheses():
    rng = np.random.default_rng(1)
    m = memory_for("box")
    b = Belief(m.model, m.nominal_pose, CFG.belief, rng)
    b.initialise()
    scans = lgws_scans(m, 15, 0.05)
    for probe in scans[:3]:
        b.update(probe, ProbeOutcome(False, probe.length))
    assert b.unexplained == 0
    # A hit elsewhere regenerates hypotheses: none of the successors may sit in the old free space.
    truth = m.nominal_pose + np.array([0.045, 0.0, 0.0])
    oracle = oracle_for("box", truth)
    probe = scans[13]
    out = oracle.execute_probe(probe)
    assert out.hit
    b.update(probe, out)
    hit, _ = m.model.hits(b.poses, scans[:3], shrink=CFG.belief.free_shrink)
    assert not hit.any()
    assert b.check(truth[None])[0][0]


def test_a_hit_keeps_only_hypotheses_that_explain_the_contact():
    rng = np.random.default_rng(2)
    m = memory_for("l-shape")
    truth = m.nominal_pose + np.array([0.02, -0.03, 0.3])
    oracle = oracle_for("l-shape", truth)
    b = Belief(m.model, m.nominal_pose, CFG.belief, rng)
    b.initialise()
    probe = HorizontalProbe((m.origin_xy[0] - 0.25, m.origin_xy[1] - 0.03), 0.0, 0.5, m.table_z + 0.012)
    out = oracle.execute_probe(probe)
    assert out.hit
    b.update(probe, out)
    c = out.contact.points[0, :2]
    r = m.model.match_contact(b.poses, out.contact.points, CFG.belief.eps_c, None)
    assert np.all(r <= CFG.belief.eps_c)
    # ... and whose first contact along that sweep is the observed one.
    tol = CFG.belief.eps_c + CFG.belief.free_shrink
    _, first_sure, _ = m.model.sweeps(b.poses, [probe], shrink=CFG.belief.free_shrink)
    _, first_maybe, _ = m.model.sweeps(b.poses, [probe], shrink=-CFG.belief.free_shrink)
    assert np.all(first_sure[:, 0] >= out.travel - tol)
    assert np.all(first_maybe[:, 0] <= out.travel + tol + CFG.belief.free_shrink)
    assert near_truth(b, truth, False)
    assert np.linalg.norm(c - np.asarray(probe.start) - out.travel * probe.direction) < 0.02


def test_a_contact_nothing_can_explain_is_dropped_and_counted():
    rng = np.random.default_rng(3)
    m = memory_for("box")
    b = Belief(m.model, m.nominal_pose, CFG.belief, rng)
    b.initialise()
    before = b.poses.copy()
    probe = HorizontalProbe((m.origin_xy[0] + 0.3, m.origin_xy[1] + 0.3), 0.0, 0.2, m.table_z + 0.01)
    far = ContactObservation(np.array([[m.origin_xy[0] + 0.4, m.origin_xy[1] + 0.3, 0.02]]), 0.0, 0.02, math.inf)
    b.update(probe, ProbeOutcome(True, 0.1, far))
    assert b.unexplained == 1 and not b.contacts and b.relaxed == 0.0
    assert len(b.poses) == len(before)


def test_a_contact_just_past_the_margins_is_explained_once_they_widen():
    """A contact no pose explains with the whole history says the history's margins were too
    tight (a remembered shape wider than the object: the lab's train lost its true pose so and
    landed 7 times where nothing was). Reported 3 mm past what the box reaches inside the
    support, it is explained once every margin is widened a step (and the widening stays, so
    every particle agrees with the evidence as then judged); 10 mm past, it is set aside as
    before and the margins go back."""
    from dataclasses import replace

    m = memory_for("box")
    ox, oy = m.origin_xy
    probe = HorizontalProbe((ox + 0.3, oy), math.pi, 0.25, m.table_z + 0.01)

    def touched(reach_x, relax_step):
        b = Belief(m.model, m.nominal_pose, replace(CFG.belief, relax_step=relax_step), np.random.default_rng(3))
        b.initialise()
        c = ContactObservation(np.array([[ox + reach_x, oy, 0.02]]), 0.0, 0.02, math.inf)
        b.update(probe, ProbeOutcome(True, 0.3 - reach_x, c))
        return b

    tight = touched(0.103, 0.0)
    assert tight.unexplained == 1 and not tight.contacts
    b = touched(0.103, CFG.belief.relax_step)
    assert b.unexplained == 0 and len(b.contacts) == 1 and b.relaxed == pytest.approx(CFG.belief.relax_step)
    assert_all_particles_agree(b)
    too_far = touched(0.115, CFG.belief.relax_step)
    assert too_far.unexplained == 1 and not too_far.contacts and too_far.relaxed == 0.0


def test_vertical_contact_accepts_either_fingertip():
    rng = np.random.default_rng(4)
    m = memory_for("hammer-t")
    truth = m.nominal_pose + np.array([0.0, 0.035, 0.0])  # fingers land on the handle's side
    oracle = oracle_for("hammer-t", truth, report="pad")
    nominal = oracle.execute_grasp(m.stale_grasp)
    assert nominal.descent.hit and len(nominal.descent.contact.points) == 2
    b = Belief(m.model, m.nominal_pose, CFG.belief, rng)
    b.apply_grasp_outcome(m.stale_grasp, nominal, m.finger, m.approach_z)
    assert_all_particles_agree(b)
    assert b.check(truth[None])[0][0]
    # Hypotheses explained by each fingertip survive: the belief holds both sides.
    mirrored = m.nominal_pose + np.array([0.0, -0.035, 0.0])
    assert b.check(mirrored[None])[0][0]


def test_caught_then_dropped_means_material_between_the_fingers():
    rng = np.random.default_rng(5)
    m = memory_for("box")
    b = Belief(m.model, m.nominal_pose, CFG.belief, rng)
    from dagrd.types import GraspOutcome
    descent = ProbeOutcome(False, m.finger.approach_height)
    b.apply_grasp_outcome(m.stale_grasp, GraspOutcome(descent, caught=True, lifted=False), m.finger, m.approach_z)
    assert_all_particles_agree(b)
    from dagrd.probe_model import closing_sweeps
    hit, _ = m.model.hits(b.poses, list(closing_sweeps(m.stale_grasp, m.finger)))
    assert hit.any(axis=1).all()


def test_xyz_model_uses_contact_height():
    """A vertical contact at the head's height is explained only by the head under xyz."""
    m = memory_for("hammer-t")
    head = [p for p in __import__("dagrd.shapes", fromlist=["SHAPES"]).SHAPES["hammer-t"].prims if p.h == 0.04][0]
    pt = np.array([[m.origin_xy[0] + head.cx, m.origin_xy[1] + head.cy, m.table_z + 0.04]])
    handle = np.array([[m.origin_xy[0] - 0.05, m.origin_xy[1], m.table_z + 0.04]])
    pose = m.nominal_pose[None]
    xyz = Belief(m.model, m.nominal_pose, BeliefConfig(contact_model="xyz"), np.random.default_rng(0))
    xy = Belief(m.model, m.nominal_pose, BeliefConfig(contact_model="xy"), np.random.default_rng(0))
    obs_head = ContactObservation(pt, 0.0, 0.04 + m.table_z, 0.04 + m.table_z)
    obs_handle = ContactObservation(handle, 0.0, 0.04 + m.table_z, 0.04 + m.table_z)
    r = lambda b, o: m.model.match_contact(pose, o.points, b._contact_radius(o), b._z_range(o))[0]
    assert np.isfinite(r(xyz, obs_head)) and np.isfinite(r(xy, obs_head))
    assert np.isinf(r(xyz, obs_handle)) and np.isfinite(r(xy, obs_handle))


def test_a_closing_no_pose_leaves_free_is_doubted_and_only_the_descent_kept():
    """A nominal grasp that closed on nothing says its fingers' paths were free; when under 1 %
    of the support leaves them free, the closing most likely touched the object and pushed it
    aside (two seed-0 lab episodes of the mouse emptied or misled the belief so, and failed).
    Fingers closing from 150 mm out sweep every box pose of the support: the paper's reading
    leaves no pose; ours keeps the descent's free space, and the truth with it. A closing that
    truly missed the moved box is read as before."""
    from dataclasses import replace

    from dagrd.types import Grasp, GraspOutcome

    m = memory_for("box")
    g = m.stale_grasp
    wide = Grasp(g.x, g.y, g.z, g.yaw, 0.30)
    missed = GraspOutcome(ProbeOutcome(False, m.finger.approach_height), caught=False, lifted=False)
    truth = m.nominal_pose + np.array([0.03, -0.02, 0.2])

    def after(grasp, outcome, cfg=CFG.belief):
        b = Belief(m.model, m.nominal_pose, cfg, np.random.default_rng(6))
        b.apply_grasp_outcome(grasp, outcome, m.finger, m.approach_z)
        return b

    paper = after(wide, missed, replace(CFG.belief, closing_free_min=0.0))
    assert paper.empty and not paper.closing_pushed
    b = after(wide, missed)
    assert b.closing_pushed and len(b.free) == 1 and not b.empty
    assert_all_particles_agree(b)
    assert b.check(truth[None])[0][0]

    h = memory_for("hammer-t")  # moved clear of the stale grasp: its closing truly missed
    moved = h.nominal_pose + np.array([0.045, 0.01, 0.7])
    outcome = oracle_for("hammer-t", moved).execute_grasp(h.stale_grasp)
    assert not outcome.caught and not outcome.descent.hit
    b = Belief(h.model, h.nominal_pose, CFG.belief, np.random.default_rng(6))
    b.apply_grasp_outcome(h.stale_grasp, outcome, h.finger, h.approach_z)
    assert not b.closing_pushed and len(b.free) == 3 and b.check(moved[None])[0][0]


@pytest.mark.parametrize("field, value", [("relax_step", -0.001), ("relax_max", -0.01), ("closing_free_min", 1.5),
                                          ("n_particles", 4)])
def test_a_belief_setting_out_of_range_is_an_error_naming_it(field, value):
    with pytest.raises(ValueError, match=f"^{field}: "):
        BeliefConfig(**{field: value})
