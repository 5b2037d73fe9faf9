"""The lab realism profile: reproducible per (seed, episode), different between episodes, each
factor on its own stream, every factor acting through the twin's physics or devices, and the
draw reaching the planner only through them."""

import dataclasses
import math

import numpy as np
import pytest

from dagrd.perception import segment_object
from sim_twin import realism as rz
from sim_twin.objects import get_object
from sim_twin.realism import FACTORS, RealismError, draw, load_profile
from sim_twin.scene import SceneConfig
from sim_twin.world import TwinConfig, TwinWorld
from trials.episodes import runner, spec as trial_spec
from trials.episodes.capture import on_known_table
from trials.episodes.executor import tcp_pose_for
from trials.limits import MotionLimits
from trials.episodes.spec import NOMINAL, TrialSpec
from trials.episodes.twin_world import run_twin_episode as run_episode

LAB = load_profile("lab")


def world(draw_=None, obj="hammer", **cfg):
    w = TwinWorld(get_object(obj), NOMINAL, TwinConfig(**cfg), seed=3, realism=draw_)
    for d in w.devices():
        d.connect()
    w.gripper.activate()
    return w


def test_a_draw_is_reproducible_per_seed_and_episode_and_differs_between_them():
    a, b = draw(LAB, 4, 7), draw(LAB, 4, 7)
    assert a == b and a.to_dict() == b.to_dict()
    assert draw(LAB, 4, 8) != a and draw(LAB, 5, 7) != a
    assert draw(LAB, 4, 8).cameras[0].registration != a.cameras[0].registration
    assert a.factors == FACTORS


def test_each_factor_draws_alone_exactly_as_in_the_whole_profile():
    whole = draw(LAB, 2, 3)
    for f in FACTORS:
        alone = draw(LAB.only([f]), 2, 3)
        assert alone.factors == (f,)
        field = {"camera": "cameras"}.get(f, f)
        assert getattr(alone, field) == getattr(whole, field), f
        others = [g for g in FACTORS if g != f]
        assert all(getattr(alone, {"camera": "cameras"}.get(g, g)) in (None, False) for g in others)


def test_nominal_draws_nothing():
    d = draw(load_profile("nominal"), 0, 0)
    assert d.to_dict() == {"profile": "nominal"}


@pytest.mark.parametrize("text, error", [
    ("[camera]\nregistration_translation_m = 0.002\n", "registration_rotation_deg is missing"),
    ("[fsr]\nscale_factor = [1.3, 0.7]\nrest_counts = 40\nnoise_counts = 3\ndrift_counts_per_s = 0\nrelax_s = 0\n",
     "scale_factor = [1.3, 0.7]"),
    ("[weather]\nrain = 1\n", "[weather] is not a realism factor"),
    ("[inertia]\nenabled = 1\n", "need true or false"),
    ("[inertia]\nenabled = true\nmass = 2\n", "mass: unknown field"),
    ("[object]\nmass_factor = 1\nmaterials = ['wood']\npad_friction = {}\ntable_friction = {wood = 0.3}\n",
     "pad_friction.wood is missing"),
    ("not toml = = 1", "not valid TOML"),
])
def test_a_bad_profile_file_names_the_file_and_the_field(tmp_path, text, error):
    f = tmp_path / "mylab.toml"
    f.write_text(text)
    with pytest.raises(RealismError) as e:
        load_profile(path=f)
    assert error in str(e.value) and str(f) in str(e.value)


def test_unknown_profile_and_factor_are_refused_with_the_choices():
    with pytest.raises(RealismError, match="choose nominal, lab"):
        load_profile("moon")
    with pytest.raises(RealismError, match="unknown wind"):
        LAB.only(["wind"])


def test_a_lab_file_with_some_factors_keeps_the_others_nominal(tmp_path):
    f = tmp_path / "ours.toml"
    f.write_text("[gripper]\nspeed_range_m_s = [0.03, 0.25]\nforce_range_n = [10, 125]\nforce_gain = 0.9\n")
    p = load_profile(path=f)
    d = draw(p, 0, 0)
    assert d.gripper.force_gain == 0.9 and d.cameras is None and d.fsr is None
    with pytest.raises(RealismError, match=r"has no \[camera\] table"):
        p.only(["camera"])


# ----- each factor acts on the physics or a device -------------------------------------------
def test_object_factor_sets_material_frictions_and_mass():
    d = draw(LAB.only(["object"]), 0, 1)
    w, plain = world(d), world()
    m, b = w.sim.model, w.body
    geoms = np.flatnonzero(m.geom_bodyid == b)
    assert np.allclose(m.geom_friction[geoms, 0], d.object.table_friction)
    assert np.allclose(m.geom_friction[m.geom("finger_a").id, 0], d.object.pad_friction)
    assert math.isclose(m.body_mass[b], plain.sim.model.body_mass[b] * d.object.mass_factor)


def test_camera_factor_reports_a_registration_off_the_truth_and_real_depth_artefacts():
    d = draw(LAB.only(["camera"]), 0, 2)
    w, plain = world(d), world()
    f, g = w.cameras[0].capture(), plain.cameras[0].capture()
    t_err = np.linalg.norm(f.T_world_camera[:3, 3] - w.cameras[0].T[:3, 3])
    assert math.isclose(t_err, np.linalg.norm(d.cameras[0].registration[:3]), rel_tol=1e-6) and t_err > 0
    assert np.allclose(g.T_world_camera, plain.cameras[0].T)
    holes = ((f.depth_m == 0) & (g.depth_m > 0)).mean()
    assert holes > 0.8 * d.cameras[0].hole_fraction
    # noise grows with distance squared: farther pixels scatter more around the clean depth
    clean = world(dataclasses.replace(d, cameras=(dataclasses.replace(
        d.cameras[0], depth_noise_at_0_8_m=0.0, hole_fraction=0.0, edge_hole_probability=0.0,
        flying_pixel_probability=0.0),) * 2)).cameras[0].capture().depth_m
    ok = (f.depth_m > 0) & (clean > 0)
    err = (f.depth_m - clean)[ok]
    near, far = clean[ok] < 0.8, clean[ok] > 1.0
    assert err[far].std() > 1.3 * err[near].std()


def test_shape_factor_moves_the_captured_surface_of_the_object_only():
    d = draw(LAB.only(["shape"]), 0, 3)
    w, plain = world(d), world()
    geom, _ = w.cameras[0].cast()
    on_obj = np.isin(geom, np.flatnonzero(w.sim.model.geom_bodyid == w.body)).reshape(w.cameras[0].spec.height, -1)
    diff = np.abs(w.cameras[0].capture().depth_m - plain.cameras[0].capture().depth_m)
    assert np.median(diff[on_obj]) > 0.3e-3 and diff[on_obj].max() <= 3 * d.shape.amplitude_m + d.shape.edge_rounding_m + 0.01
    assert np.median(diff[~on_obj & (geom.reshape(diff.shape) >= 0)]) < 2.5e-3  # the table: the nominal noise only


def test_fsr_factor_gives_each_pad_its_rest_drift_and_hysteresis():
    d = draw(LAB.only(["fsr"]), 0, 4)
    w = world(d)
    first = np.mean([w.fsr.read(0.1).counts for _ in range(200)], axis=0)
    assert np.allclose(first, [p.rest_counts for p in d.fsr], atol=2.0)
    w.sim.advance(20.0)
    later = np.mean([w.fsr.read(0.1).counts for _ in range(200)], axis=0)
    assert np.allclose(later - first, [20 * p.drift_counts_per_s for p in d.fsr], atol=2.5)
    # hysteresis: a pad released from a press reads above rest for about relax_s
    pad = w.fsr.pads[0]
    w.fsr._f_eff[0] = 20.0
    w.fsr.read(0.1)
    assert w.fsr.counts_now()[0] > pad.rest_counts + pad.drift_counts_per_s * w.sim.t + 100


def test_latency_factor_delivers_old_samples_in_batches():
    d = draw(LAB.only(["latency"]), 0, 5)
    w = world(d)
    got = [w.fsr.read(0.1) for _ in range(200)]
    lag = np.array([s.t_host_s - s.t_device_s for s in got])
    assert lag.min() >= d.latency.fsr_delay_s - 1e-9 and lag.max() <= d.latency.fsr_delay_s + d.latency.fsr_batch_s + 1e-6
    hosts = np.array([s.t_host_s for s in got])
    assert np.allclose(np.round(hosts / 0.016), hosts / 0.016, atol=1e-6)  # whole batches only
    assert len(set(np.round(hosts, 6))) < len(hosts) / 4  # eight 500 Hz samples per 16 ms batch


def test_gripper_factor_saturates_commands_into_the_vendor_ranges_and_applies_its_gain():
    d = draw(LAB.only(["gripper"]), 0, 6)
    w = world(d)
    w.gripper.command(0.05, 0.5, 300.0)  # the nominal twin refuses both
    assert w.gripper._speed == 0.25
    assert math.isclose(w.sim.model.actuator_forcerange[w.gripper._act[0], 1], 125.0 * d.gripper.force_gain)
    w.gripper.command(0.05, 0.001, 1.0)
    assert w.gripper._speed == 0.03 and math.isclose(w.sim.model.actuator_forcerange[w.gripper._act[0], 1],
                                                     10.0 * d.gripper.force_gain)


def _fz_during_upward_acceleration(kinematic: bool, inertia: bool) -> float:
    w = world(rz.Draw(inertia=inertia), scene=SceneConfig(kinematic_free_space=kinematic))
    w.arm.move_linear(tcp_pose_for(0.45, -0.2, 0.15, 0.0), 0.25, 1.0)
    base = np.mean([w.wrench.read(0.1).force[2] for _ in range(20)])
    w.arm.move_linear(tcp_pose_for(0.45, -0.2, 0.30, 0.0), 0.25, 2.0, wait=False)
    fz = [w.wrench.read(0.05).force[2] - base for _ in range(12)]
    return float(np.mean(fz))


def test_inertia_factor_gives_free_space_the_inertial_wrench_simulated_steps_have():
    simulated = _fz_during_upward_acceleration(kinematic=False, inertia=False)
    modelled = _fz_during_upward_acceleration(kinematic=True, inertia=True)
    left_out = _fz_during_upward_acceleration(kinematic=True, inertia=False)
    assert simulated < -0.5 and modelled < -0.5 and abs(left_out) < 0.2  # the hand pulled up: Fz in the tool frame < 0


def test_lab_camera_errors_leave_the_segmented_object_clean():
    """Each camera is aligned to its own table plane: with one plane through both, episode 4
    kept 15 k table points (and grounding then fails)."""
    ws = MotionLimits().workspace[:4]
    for ep in range(8):
        w = world(draw(LAB.only(["camera"]), 0, ep))
        seg = segment_object([c.capture() for c in w.cameras], ws, np.random.default_rng(0))
        h = seg.table.height(seg.points)
        assert 2500 < len(seg.points) < 5000 and np.percentile(h, 1) > 0.003, ep


def test_lab_camera_errors_leave_the_remembered_heights_true_under_the_object():
    """Each point is put at the known table height plus its height above the cameras' plane:
    shifted by the plane's height at the world origin instead, a plane tilted by the
    registration error put the phone (9 mm) 6.9-10.3 mm tall over these 8 draws."""
    ws = MotionLimits().workspace[:4]
    for ep in range(8):
        w = world(draw(LAB.only(["camera"]), 0, ep), obj="phone")
        seg = segment_object([c.capture() for c in w.cameras], ws, np.random.default_rng(0))
        level = on_known_table(seg, w.sim.cfg.table_z)
        assert abs(np.median(level.points[:, 2] - w.sim.cfg.table_z) - 0.009) < 0.0008, ep
        assert abs(level.table.height(level.points) - seg.table.height(seg.points)).max() < 1e-9


def test_flying_pixels_are_dropped_from_the_segmented_object():
    """Edge pixels given a depth between the object and the table behind it: with the filter, at
    most a few segmented points lie more than 10 mm from the truthful capture's cloud; without
    it, dozens do (53-127 on these captures)."""
    from scipy.spatial import cKDTree
    ws = MotionLimits().workspace[:4]
    d = draw(LAB.only(["camera"]), 0, 0)
    flying = dataclasses.replace(d, cameras=tuple(dataclasses.replace(
        c, registration=(0.0,) * 6, depth_noise_at_0_8_m=0.0, hole_fraction=0.0, edge_hole_probability=0.0,
        flying_pixel_probability=0.4) for c in d.cameras))
    for obj in ("airplane", "stapler"):
        w = world(flying, obj)
        frames = [c.capture() for c in w.cameras]
        truth = segment_object([c.capture() for c in w.truthful_cameras()], ws, np.random.default_rng(0)).points
        off = {n: int((cKDTree(truth).query(segment_object(frames, ws, np.random.default_rng(0),
                                                           lone_neighbours=n).points)[0] > 0.01).sum())
               for n in (3, 0)}
        assert off[3] <= 3 and off[0] > 30, (obj, off)


def test_the_cameras_are_laid_on_each_other_along_the_table():
    """Registration errors alone (2 mm / 0.5 deg): each camera's segmented points registered onto
    the truthful capture's cloud say where that camera put the object; after the alignment the
    two cameras disagree by less than half what they did without it (max_shift=0), and by under
    1.5 mm each (on 2026-12-24: 0.9-4.3 mm without it, 0.1-0.6 mm with it)."""
    from dagrd.registration import register_se2
    ws = MotionLimits().workspace[:4]
    gap = {0.0: [], 0.012: []}
    for obj, ep in (("hammer", 0), ("stapler", 1), ("game-controller", 2), ("train", 3)):
        d = draw(LAB.only(["camera"]), 0, ep)
        reg = dataclasses.replace(d, cameras=tuple(dataclasses.replace(
            c, depth_noise_at_0_8_m=0.0, hole_fraction=0.0, edge_hole_probability=0.0,
            flying_pixel_probability=0.0) for c in d.cameras))
        w = world(reg, obj)
        frames = [c.capture() for c in w.cameras]
        truth = segment_object([c.capture() for c in w.truthful_cameras()], ws, np.random.default_rng(0)).points
        for max_shift in gap:
            seg = segment_object(frames, ws, np.random.default_rng(0), max_shift=max_shift)
            at = []
            for k in (0, 1):
                mine = seg.points[seg.frame_index == k]
                r = register_se2(mine, truth, mine[:, :2].mean(axis=0), yaw_starts=(0.0,))
                at.append(np.array([r["dx_m"], r["dy_m"]]))
            gap[max_shift].append(float(np.linalg.norm(at[0] - at[1])))
    assert np.mean(gap[0.012]) < 0.5 * np.mean(gap[0.0]) and max(gap[0.012]) < 0.0015, gap


# ----- the draw reaches the planner only through the devices ---------------------------------
def test_the_draw_reaches_the_planner_only_through_the_devices(monkeypatch):
    seen = {}

    def stop_before_recovery(policy, executor, memory, on_step=None):
        seen[spec.realism] = (policy, executor, memory)
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run_recovery", stop_before_recovery)
    for name in ("nominal", "lab"):
        spec = TrialSpec("hammer", "da-grd-pi", realism=name)
        with pytest.raises(KeyboardInterrupt):
            run_episode(spec, 0)
    (p0, _, m0), (p1, e1, m1) = seen["nominal"], seen["lab"]
    # the planner's config is what the nominal path makes of the captured memory: nothing else
    spec = TrialSpec("hammer", "da-grd-pi")
    assert p1.cfg == type(p1)(trial_spec.planner_config(spec, MotionLimits(), m1)).cfg
    assert dataclasses.replace(p1.cfg, candidates=p0.cfg.candidates) == p0.cfg  # the reach follows the captured height
    assert not np.allclose(m0.capture_points[:100], m1.capture_points[:100])  # the cameras saw differently

    def reaches_a_draw(obj, depth=0, seen_ids=None):
        seen_ids = seen_ids if seen_ids is not None else set()
        if depth > 4 or id(obj) in seen_ids or isinstance(obj, (str, bytes, int, float, np.ndarray)):
            return False
        seen_ids.add(id(obj))
        if type(obj).__module__ == rz.__name__:
            return True
        items = (obj.values() if isinstance(obj, dict) else obj if isinstance(obj, (list, tuple)) else
                 vars(obj).values() if hasattr(obj, "__dict__") else ())
        return any(reaches_a_draw(v, depth + 1, seen_ids) for v in items)

    assert not reaches_a_draw(p1) and not reaches_a_draw(m1)
    # the executor holds devices; the draw is inside them, not beside them
    inner = e1.inner
    assert not any(type(v).__module__ == rz.__name__ for v in vars(inner).values())


# ----- the lab's calibration files on the twin -----------------------------------------------
def write_calibration(d, fsr_base=(112.0, 95.0), fsr_noise=(4.0, 6.0), trigger=45.0):
    from calibration.files import Calibration

    Calibration("fsr", "pads-7", {"trigger_counts": trigger, "release_counts": trigger / 2,
                                  "baseline_counts": list(fsr_base), "noise_counts": list(fsr_noise)}).save(d / "fsr-pads-7.toml")
    Calibration("ft", "ft300-2", {"fz_trigger_n": 2.2, "fz_release_n": 1.1, "bias": [1.5, -2.0, 7.0, 0.1, 0.0, -0.05],
                                  "noise": [0.3, 0.3, 0.5, 0.01, 0.01, 0.01]}).save(d / "ft-ft300-2.toml")


def test_calibration_dir_gives_the_twin_the_labs_baselines_noise_and_thresholds(tmp_path):
    from trials.episodes.twin_setup import episode_world

    write_calibration(tmp_path)
    for realism in ("nominal", "lab"):
        spec = TrialSpec("hammer", "da-grd-pi", realism=realism, calibration=str(tmp_path))
        cfg, d, th, used = episode_world(spec, 0)
        w = world(d, fsr_pads=cfg.fsr_pads, wrench=cfg.wrench, calibrated=True)
        counts = np.array([w.fsr.read(0.1).counts for _ in range(400)], float)
        assert np.allclose(counts.mean(0), [112, 95], atol=1.5) and np.allclose(counts.std(0), [4, 6], atol=0.8)
        fz = [w.wrench.read(0.1).force[2] for _ in range(100)]
        assert abs(np.mean(fz) - 7.0) < 0.5 and abs(np.std(fz) - 0.5) < 0.15
        assert (th.fsr_trigger_counts, th.fz_trigger_n) == (45.0, 2.2) and used["fsr"] == "fsr-pads-7.toml"
    rec = run_episode(TrialSpec("hammer", "ag", calibration=str(tmp_path)), 0)
    assert rec["calibration"]["fz_trigger_n"] == 2.2 and rec["outcome"] != "aborted"


def test_calibration_dir_errors_name_the_dir_and_file(tmp_path):
    from calibration.files import CalibrationError
    from trials.episodes.twin_setup import calibrated

    with pytest.raises(CalibrationError, match="no fsr-<unit>.toml"):
        calibrated(str(tmp_path))
    write_calibration(tmp_path)
    (tmp_path / "fsr-other.toml").write_text((tmp_path / "fsr-pads-7.toml").read_text())
    with pytest.raises(CalibrationError, match="2 fsr files"):
        calibrated(str(tmp_path))
