import math

import numpy as np

from dagrd.config import PlannerConfig
from dagrd.scoring import explored_update, is_repeat, score_candidates
from dagrd.types import HorizontalProbe

from conftest import memory_for

CFG = PlannerConfig()


def bimodal(m):
    """Two compact clusters of box poses, 80 mm apart in y."""
    rng = np.random.default_rng(0)
    a = m.nominal_pose + [0, -0.04, 0] + rng.normal(0, 1, (128, 3)) * [0.0005, 0.0005, 0.005]
    b = m.nominal_pose + [0, 0.04, 0] + rng.normal(0, 1, (128, 3)) * [0.0005, 0.0005, 0.005]
    return np.concatenate((a, b)), np.full(256, 1 / 256)


def sweep_x(m, y):
    ox = m.origin_xy[0]
    return HorizontalProbe((ox - 0.25, float(y)), 0.0, 0.5, m.table_z + 0.01, f"y={y:.3f}")


def terms(m, poses, w, probes, explored=None, history=()):
    explored = np.zeros(m.geometry.n_patches) if explored is None else explored
    return score_candidates(poses, w, m, probes, explored, list(history), np.asarray(m.origin_xy),
                            CFG.score, CFG.coverage, CFG.candidates)


def test_miss_mass_and_counterfactual_gain_on_a_bimodal_belief():
    m = memory_for("box")
    poses, w = bimodal(m)
    oy = m.origin_xy[1]
    only_a, both = sweep_x(m, oy - 0.04), HorizontalProbe((m.origin_xy[0], oy - 0.2), math.pi / 2, 0.4,
                                                        m.table_z + 0.01)
    t = terms(m, poses, w, [only_a, both])
    assert math.isclose(t.miss_mass[0], 0.5, abs_tol=1e-9)
    assert math.isclose(t.miss_mass[1], 1.0, abs_tol=1e-9)
    # A miss on the first leaves one cluster: coverage goes from 0.5 to 1.
    assert math.isclose(t.gain[0], 0.5, abs_tol=0.02)
    # The second cannot miss under this belief: no counterfactual gain.
    assert t.gain[1] == 0.0


def test_repeats_and_explored_surface_lower_the_score():
    m = memory_for("box")
    poses, w = bimodal(m)
    p = sweep_x(m, m.origin_xy[1] - 0.04)
    fresh = terms(m, poses, w, [p])
    again = terms(m, poses, w, [p], history=[p])
    assert again.repeats[0] == 1 and math.isclose(fresh.total[0] - again.total[0], CFG.score.lam_r)
    explored = explored_update(poses, w, m, p, np.zeros(m.geometry.n_patches))
    assert explored.sum() > 0.4
    seen = terms(m, poses, w, [p], explored=explored)
    assert seen.novelty[0] < fresh.novelty[0]


def test_is_repeat_is_about_the_line_not_the_label():
    m = memory_for("box")
    p = sweep_x(m, 0.0)
    assert is_repeat(p, HorizontalProbe((p.start[0] + 0.05, 0.004), 0.0, 0.3, p.z, "other"))
    assert not is_repeat(p, HorizontalProbe(p.start, 0.0, 0.5, p.z + 0.0, "x") if False else
                         HorizontalProbe((p.start[0], 0.02), 0.0, 0.5, p.z))
    assert not is_repeat(p, HorizontalProbe(p.start, math.radians(30), 0.5, p.z))


def test_expected_gain_counts_what_a_hit_reads_too():
    """A sweep along the clusters' axis hits under both, so a miss teaches nothing (G_miss 0),
    but where it hits tells them apart: the coverage it is expected to leave is all of it."""
    from dataclasses import replace

    m = memory_for("box")
    poses, w = bimodal(m)
    oy = m.origin_xy[1]
    both = HorizontalProbe((m.origin_xy[0], oy - 0.2), math.pi / 2, 0.4, m.table_z + 0.01)
    far = sweep_x(m, oy + 0.3)  # beside both clusters: always a miss, nothing learnt
    def scored(lam_e):
        return score_candidates(poses, w, m, [both, far], np.zeros(m.geometry.n_patches), [],
                                np.asarray(m.origin_xy), replace(CFG.score, lam_E=lam_e), CFG.coverage,
                                CFG.candidates)

    t, without = scored(1.0), scored(0.0)
    assert t.gain[0] == 0.0
    assert math.isclose(t.expected_gain[0], 0.5, abs_tol=0.02)
    assert abs(t.expected_gain[1]) < 1e-6
    assert np.allclose(t.total - t.expected_gain, without.total)
