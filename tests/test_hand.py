"""The whole hand: fingers of their real length and the palm above them, in the twin, in every
swept volume the belief predicts, and in what the proposer may return."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dagrd.config import BeliefConfig
from dagrd.belief import Belief
from dagrd.grasp_proposal import AntipodalProposer
from dagrd.oracle import GeometricOracle, memory_from_shape
from dagrd.probe_model import footprint_samples, palm_samples, wrist_contact
from dagrd.shapes import BoxPrim, _centred
from dagrd.types import ContactObservation, FingerGeometry, Grasp, ProbeOutcome, VerticalProbe
from sim_twin.objects import KnownGrasp, TwinObject, _box
from sim_twin.scene import SceneConfig
from sim_twin.world import TwinWorld
from trials.episodes.executor import DeviceExecutor

HAND = FingerGeometry()
# A low slab with a 16 cm post on one end: beside the post the fingers find the slab, but the
# palm, 78 mm above the tips, lands on the post first.
POST = _centred("post", (BoxPrim(0, 0, 0.16, 0.05, 0.03), BoxPrim(0.06, 0, 0.04, 0.04, 0.16)),
                Grasp(-0.05, 0.0, 0.01, math.pi / 2, 0.08))


def test_the_twin_hand_is_built_from_the_planners_numbers():
    scene = SceneConfig()
    assert (scene.finger_thickness, scene.pad_width, scene.pad_height, scene.max_opening, scene.finger_length,
            scene.palm, scene.coupling) == (HAND.thickness, HAND.pad_width, HAND.pad_height, HAND.max_opening,
                                            HAND.finger_length, (HAND.palm_across, HAND.palm_along, HAND.palm_height),
                                            HAND.coupling)
    w = TwinWorld(TwinObject("block", (_box("body", 0.02, 0.02, 0.02),), 0.1, "grasp the block by the body",
                             KnownGrasp(0, 0, 0.01, 0, 0.07)))
    m = w.sim.model
    assert 2 * m.geom("finger_a").size[2] == pytest.approx(HAND.finger_length)
    assert 2 * m.geom("palm").size == pytest.approx([HAND.palm_across, HAND.palm_along, HAND.palm_height])
    assert m.site("tcp").pos[2] == pytest.approx(HAND.flange_to_tip, abs=1e-4)


def _descent_at(x, y, yaw, width=0.06):
    return VerticalProbe(Grasp(x, y, 0.003, yaw, width), 0.30)


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.09, 0.09), st.floats(-0.09, 0.09), st.floats(0, math.pi), st.floats(-0.5, 0.5))
def test_descents_stop_where_a_fingertip_or_the_palm_meets_a_top(x, y, yaw, dyaw):
    """The model's predicted stop (from the partial memory) matches the exact oracle's, palm
    stops included; a fingers-only hand would have gone 78 mm too deep."""
    m = memory_from_shape(POST)
    truth = np.array([*m.nominal_pose[:2], dyaw])
    probe = _descent_at(m.nominal_pose[0] + x, m.nominal_pose[1] + y, yaw)
    exact = GeometricOracle(POST, truth, m.table_z, HAND).execute_probe(probe)
    stop = probe.z_start - exact.travel
    big_hit, big_top, _ = m.model.descents(truth[None], [probe], shrink=-0.003, dense=True)
    # The remembered top can reach one 2 mm height-map cell and the scan's noise past the true
    # edge: 3 mm smaller, a fingertip 1.7 mm beside the post still meets its top (x = 70.3 mm),
    # 4 mm smaller it does not.
    small_hit, small_top, _ = m.model.descents(truth[None], [probe], shrink=0.004, dense=True)
    if exact.hit:  # a hand a little larger than the true one stops no lower
        assert big_hit[0, 0] and big_top[0, 0] >= stop - 0.004
    if small_hit[0, 0]:  # one a little smaller stops no higher
        assert exact.hit and small_top[0, 0] <= stop + 0.004


def test_a_palm_stop_keeps_the_true_pose_and_only_the_palm_explains_it():
    m = memory_from_shape(POST)
    truth = m.nominal_pose + np.array([0.01, -0.008, 0.1])
    c, s = math.cos(truth[2]), math.sin(truth[2])
    # 3 cm from the post's edge, closing across the slab: the open fingers pass either side of
    # it to the table, the palm's 75 mm is over the post.
    probe = _descent_at(truth[0] + c * 0.03, truth[1] + s * 0.03, truth[2] + math.pi / 2, width=0.12)
    out = GeometricOracle(POST, truth, m.table_z, HAND, contact_report="pad").execute_probe(probe)
    stop = probe.z_start - out.travel
    assert out.hit and stop == pytest.approx(0.16 - HAND.finger_length, abs=0.003)  # the palm, not a tip
    belief = Belief(m.model, m.nominal_pose, BeliefConfig(), np.random.default_rng(0))
    belief.initialise()
    belief.update(probe, out)
    assert belief.unexplained == 0
    d = np.hypot(*(belief.poses[:, :2] - truth[:2]).T)
    assert d.min() < 0.004
    ok, _ = belief.check(truth[None])
    assert ok[0]
    tips_only = ProbeOutcome(True, out.travel, dataclasses.replace(out.contact, alternatives=()))
    b2 = Belief(m.model, m.nominal_pose, BeliefConfig(), np.random.default_rng(0))
    b2.initialise()
    b2.update(probe, tips_only)
    ok, _ = b2.check(truth[None])
    assert not ok[0]  # read as a fingertip on a top, the contact rules out the truth


def test_the_proposer_takes_a_tall_object_high_or_says_why_it_cannot():
    m = memory_from_shape(POST)
    pts = POST.partial_cloud(seed=0) + [*m.nominal_pose[:2], 0.0]
    post = np.abs(pts[:, 0] - (m.nominal_pose[0] + 0.06)) < 0.021  # grounded: the post
    for scored in AntipodalProposer(HAND).propose(pts, post, 0.0):
        g = scored.grasp
        under_palm = POST.height_at(palm_samples(g, HAND) - m.nominal_pose[:2])
        under_tips = POST.height_at(footprint_samples(g, HAND) - m.nominal_pose[:2])
        assert np.nanmax(np.r_[under_palm, 0.0]) < g.z + HAND.finger_length  # high on the post
        assert np.nanmax(np.r_[under_tips, 0.0]) < g.z and g.z > 0.16 - HAND.finger_length
    # A part lower than the post beside it, too close for the palm: refused, with the reason.
    slab = (pts[:, 2] < 0.031) & (np.abs(pts[:, 0] - pts[:, 0].max()) < 0.05)
    with pytest.raises(ValueError, match=r"hand cannot reach the grounded part: .*16[01] mm tall under it.*78 mm fingers"):
        AntipodalProposer(HAND).propose(pts, slab, 0.0)


def test_in_the_twin_a_palm_stop_is_reported_at_the_tips_with_the_palm_as_the_other_explanation():
    tall = TwinObject("tower", (_box("body", 0.02, 0.02, 0.08),), 0.3, "grasp the tower by the body",
                      KnownGrasp(0, 0, 0.12, 0, 0.07))
    w = TwinWorld(tall, (0.5, 0.0, 0.0))
    for dev in w.devices():
        dev.connect()
    w.gripper.activate()
    ex = DeviceExecutor(w.arm, w.gripper, w.fsr, w.wrench, object_height=0.16)
    # The open hand 5 cm beside the tower, closing parallel to its face: the fingers pass it by,
    # the palm's 75 mm reaches over its edge.
    probe = VerticalProbe(Grasp(0.5, 0.05, 0.003, 0.0, 0.06), 0.22)
    out = ex.execute_probe(probe)
    stop = probe.z_start - out.travel
    assert out.hit and stop == pytest.approx(0.16 - HAND.finger_length, abs=0.006)
    assert isinstance(out.contact.alternatives[0], ContactObservation)
    assert out.contact.alternatives[0].z_low == pytest.approx(stop + HAND.finger_length)
    assert w.evaluator.on_table()
    ref = wrist_contact((0.5, 0.05), 0.0, 0.06, stop, HAND)
    assert np.allclose(ref.points, out.contact.points, atol=0.01)
