"""Each calibration procedure in the twin (the same code as on the robot): thresholds that
separate rest from touch in fresh recordings, the gripper's counts, the camera transform within
2 mm and 0.5 deg; the files they write load back into the drivers' settings; bad runs fail clearly."""

import numpy as np
import pytest

from calibration.camera import BoardSpec, register_camera
from calibration.contact import CalibrationFailed, calibrate_fsr, record
from calibration.files import load
from drivers.contact import ContactDetector, ContactThresholds
from drivers.robotiq import GripperCalibration
from sim_twin.rig import BLOCK, BLOCK_XY, CalibrationRig
from trials.lab.calibrate import PadPresser, calibrate_sim, pose_error
from trials.cli import main


def test_fsr_thresholds_separate_rest_from_touch(tmp_path):
    path, rep = calibrate_sim("fsr", tmp_path)
    assert rep.ok and rep.false_triggers == 0 and rep.detected == rep.validation_presses == 4
    band = 6 * max(rep.noise)
    assert band < rep.release < rep.trigger < min(min(p) for p in rep.press_peaks)
    cal = load(path, "fsr", "twin-fsr")
    assert cal.values["trigger_counts"] == rep.trigger and cal.figures["false_triggers"] == 0


def test_ft_bias_noise_and_fz_threshold(tmp_path):
    path, rep = calibrate_sim("ft", tmp_path)
    assert rep.ok and rep.detected == 2
    assert rep.bias[0] == pytest.approx(0.8, abs=0.05)  # the twin's FT300 bias, Fx
    assert 0.1 < rep.noise[2] < 0.2 and rep.trigger >= 6 * rep.noise[2]
    assert load(path, "ft", "twin-ft300").values["fz_release_n"] == pytest.approx(rep.trigger / 2)


def test_gripper_counts_of_the_emulated_unit(tmp_path):
    path, rep = calibrate_sim("gripper", tmp_path, unit="g1")
    assert (rep.open_counts, rep.closed_counts) == (3, 228)  # what the emulated unit reports at its stops
    v = load(path, "gripper", "g1").values
    g = GripperCalibration(v["open_counts"], v["closed_counts"], v["max_width_m"])
    assert g.width(3) == pytest.approx(0.14) and g.width(228) == 0.0


def test_camera_registration_matches_the_twin_camera(tmp_path):
    path, rep = calibrate_sim("camera", tmp_path)
    cal = load(path, "camera", "twin-front-left")
    assert cal.figures["twin_truth_error_mm"] <= 2.0 and cal.figures["twin_truth_error_deg"] <= 0.5
    assert max(rep.residual_mm) <= 2.0 and max(rep.residual_deg) <= 0.5
    assert np.asarray(cal.values["T_world_camera"]).shape == (4, 4)


@pytest.fixture(scope="module")
def rig():
    spec = BoardSpec()
    return spec, CalibrationRig(spec.size_m, spec.image(2000.0), 2000.0)


def test_presses_that_do_not_touch_are_refused(rig):
    _, r = rig
    f = r.sim.cfg
    miss = PadPresser(r.arm, r.gripper, BLOCK_XY[0], BLOCK.half[0], BLOCK_XY[1], f.table_z + 0.02, f.finger_thickness,
                      overtravel=-0.01)
    with pytest.raises(CalibrationFailed, match="too close to the noise band"):
        calibrate_fsr(r.fsr, miss, unit="u", rate_hz=500.0, rest_s=0.5, presses=1)


def test_an_invisible_board_is_refused(rig):
    spec, r = rig
    t_wb = r.place_board(0.55, -0.1, 0.0)
    blank = np.zeros((r.camera.spec.height, r.camera.spec.width, 3), np.uint8)
    with pytest.raises(CalibrationFailed, match="not visible enough in placement 1"):
        register_camera(spec, [(t_wb, blank)], unit="c", K=r.camera.K, size=(1280, 960), held_out=0)


def test_calibrated_thresholds_keep_rest_quiet_in_a_fresh_recording(rig, tmp_path):
    _, r = rig
    path, rep = calibrate_sim("fsr", tmp_path, seed=3)
    v = load(path, "fsr").values
    det = ContactDetector(ContactThresholds(v["trigger_counts"], v["release_counts"]))
    calm = record(r.fsr, 4.0, 500.0)
    det.tare(fsr=calm[0])
    assert all(det.update_fsr(s) is None for s in calm[1:])


def test_pose_error_measures_translation_and_rotation():
    a = np.eye(4)
    b = np.eye(4)
    b[:3, 3] = (0.003, 0.0, 0.004)
    assert pose_error(a, b) == pytest.approx((5.0, 0.0))


def test_the_cli_writes_the_file_and_refuses_bad_requests(tmp_path, capsys):
    out = tmp_path / "cal"
    assert main(["calibrate", "gripper", "--backend", "sim", "--out", str(out), "--unit", "x"]) == 0
    assert "wrote" in capsys.readouterr().out and (out / "gripper-x.toml").is_file()
    assert main(["calibrate", "fsr", "--backend", "real", "--out", str(out)]) == 2
    assert "--config" in capsys.readouterr().err
    assert main(["calibrate", "fsr", "--backend", "real", "--config", str(tmp_path / "nope.toml")]) == 2
    assert "lab config not found" in capsys.readouterr().err


def test_a_twin_calibration_given_the_lab_config_is_named_by_its_unit_id(tmp_path, capsys):
    """The twin's files were named twin-fsr, emulated-2f140, ids no lab.toml names: with
    --config the file takes the id the lab will look it up by."""
    from trials.lab.config import write_template

    lab = write_template(tmp_path / "lab.toml")
    out = tmp_path / "cal"
    assert main(["calibrate", "gripper", "--backend", "sim", "--config", str(lab), "--out", str(out)]) == 0
    assert (out / "gripper-2f140-1.toml").is_file() and "gripper-2f140-1.toml" in capsys.readouterr().out
    assert main(["calibrate", "gripper", "--backend", "sim", "--config", str(lab), "--unit", "x"]) == 2
    assert "--unit" in capsys.readouterr().err
