"""The real backend end to end with every device emulated: lab.toml and calibration files ->
the real drivers -> bytes on ptys and the fake UR controller -> the twin as the plant -> the
episode log. Also the lab config, calibration files, dry run, operator prompts and safety stops."""

import json
import threading

import numpy as np
import pytest

from conftest import controller_said
from calibration.files import Calibration, CalibrationError, file_name, load
from trials.cli import main
from trials.lab.virtual_backend import emulated_backend
from trials.lab.config import TEMPLATE, LabConfigError, load_lab_config, write_template
from trials.episodes.operators import ConsoleOperator
from trials.episodes.spec import TrialSpec
from trials.lab.devices import build_devices
from trials.lab.trial import run_lab_trial


def test_the_real_code_path_runs_episodes_against_emulated_devices(tmp_path):
    spec = TrialSpec("hammer", "da-grd-pi", episodes=2, seed=0)
    lab, devices, operator, grounder = emulated_backend(spec, tmp_path)
    fsr, ft, gripper = devices.fsr, devices.wrench, devices.gripper
    from trials.view.sinks import ViewSinks

    view = ViewSinks(save=tmp_path / "view.rrd")  # streamed from the drivers' reader threads
    records = run_lab_trial(spec, lab, tmp_path, operator, backend="emulated", devices=devices, grounder=grounder,
                            progress=False, echo=lambda *a: None, view=view).records
    assert [r["episode"] for r in records] == [0, 1], \
        ([(r["episode"], r["outcome"], r["abort_reason"]) for r in records], controller_said(tmp_path / "virtual-lab"))
    assert all(r["outcome"] in ("task_success", "lift_only", "failure") for r in records), records[-1].get("abort_reason")
    # Each episode recovered to a grasp that held the hammer, and one at least lifted it the
    # evaluator's 40 mm. Not a given episode: the emulated devices run in real time, and a loaded
    # machine shifts a contact by a fraction of a millimetre, enough to change the next probe
    # (3 of 14 runs beside two busy loops failed on episode 0; the one read in full committed
    # after two probes, not three, 42 mm off the task grasp, and raised the hammer 39.5 mm).
    why = [([(s["kind"], s["reason"], s["outcome"]) for s in r["steps"] if s["kind"] != "probe"], r["outcome"],
            r.get("grasp_error")) for r in records], controller_said(tmp_path / "virtual-lab")
    assert all(r["steps"][-1]["outcome"]["lifted"] for r in records), why  # still held when raised
    assert any(r["lift_success"] for r in records), why
    assert records[1]["probes"] >= 1 and any(s["kind"] == "probe" for s in records[1]["steps"])
    # The cameras measured each perturbation (the twin moved the object as the operator was told)
    # and the task was judged against that measurement, the operator's placement beside it.
    for r in records:
        m, d = r["perturbation_measured"], r["perturbation"]
        assert m["residual_m"] < 0.004 and r["judged_against"] == "cameras", m
        assert abs(m["dx_m"] - d["dx_m"]) < 0.002 and abs(m["dy_m"] - d["dy_m"]) < 0.002
        assert abs(m["dyaw_rad"] - d["dyaw_rad"]) < 0.02 and "task_success_stated" in r
    # The bytes really went through the drivers' parsers, cleanly.
    assert fsr.lines_ok > 1000 and fsr.lines_bad == 0 and fsr.overruns == 0
    assert ft.frames_ok > 100 and ft.frames_bad == 0 and ft.overruns == 0
    # A try retried is what the retries are for: a loaded machine (four workers on two cores)
    # delays an emulated reply past its 0.3 s now and then; a garbled link fails them all.
    assert gripper.requests > 100 and gripper.failed_requests <= max(2, gripper.requests // 50)
    logged = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert [r["episode"] for r in logged] == [0, 1] and logged[1]["backend"] == "emulated"
    assert (tmp_path / "lab.toml").read_text().startswith("# written by dagrd")
    saved = sorted(p.name for p in (tmp_path / "calibration").iterdir())
    assert saved == ["fsr-emulated-fsr.toml", "ft-emulated-ft300.toml", "gripper-emulated-2f140.toml"]
    for r in records:
        check_recording(tmp_path, r)
    from test_view import rrd_rows

    rows = rrd_rows(tmp_path / "view.rrd")  # every sample of every series, none lost between threads
    recorded = sum(r["recording"]["samples"]["fsr"] for r in records)
    assert rows["/signals/fsr/ch0"] == rows["/signals/fsr/ch1"] >= 0.98 * recorded
    assert len({rows[f"/signals/wrench/{c}"] for c in ("fx", "fy", "fz", "mx", "my", "mz")}) == 1
    # An episode's first probe is logged, and again with its label off once a second one comes.
    first = sum(1 + (r["probes"] >= 2) for r in records if r["probes"] >= 1)
    assert rows["/belief/particles"] >= 1 and rows["/probes/1"] == first


def rate(t) -> float:
    """Samples per second of a stream's times: one over Theil-Sen's slope of time against sample
    number, so that lines written late and together at either end (an emulator's process starved
    for a moment) do not set it, as they set the end-to-end span (252.8 lines/s by the board's
    clock in a background stress run, the board steady at 250)."""
    from scipy.stats import theilslopes

    t = np.asarray(t, float)
    k = np.arange(0, len(t), max(1, len(t) // 300))
    return 1.0 / theilslopes(t[k], k).slope


def check_recording(run, rec):
    """Every raw sample of the episode, at each device's rate: the emulated Arduino's 250 lines/s
    without a gap in its sequence, the FT300's 100 frames/s, the arm's RTDE packages (8 ms) once each."""
    import time

    from trials.results.recording import read_recording

    files = read_recording(run / rec["recording"]["dir"])
    assert sorted(files) == ["arm", "fsr", "gripper", "wrench"]
    col = lambda name, c: np.asarray(files[name][0].column(c).to_numpy(zero_copy_only=False))  # noqa: E731
    seq, t_dev, t_host = col("fsr", "seq"), col("fsr", "t_device_s"), col("fsr", "t_host_s")
    assert len(seq) > 500 and np.all(np.diff(seq) == 1)  # none lost, none twice
    assert rate(t_dev) == pytest.approx(250, rel=0.01)
    assert rate(t_host) == pytest.approx(250, rel=0.05)
    t_sampled = col("fsr", "t_sampled_s")  # by the board's clock: never after the read
    assert np.all(t_sampled <= t_host + 1e-9) and np.median(t_host - t_sampled) < 0.02
    assert set(col("fsr", "ch0")) and col("fsr", "ch1").max() <= 1023
    tw = col("wrench", "t_host_s")
    assert rate(tw) == pytest.approx(100, rel=0.05)
    assert np.isfinite(col("wrench", "fz_n")).all()
    tc, meta = col("arm", "t_controller_s"), files["arm"][1]
    packages = round((tc[-1] - tc[0]) / 0.008) + 1
    # ur_rtde's recorder thread (the installed one, in the arm's child process) drifts by its own
    # running time: packages are skipped, every one counted; 22 % were once with the suite
    # running beside other work, so the share is only bounded loosely
    assert len(tc) + meta["missed"] == packages and len(tc) >= 0.5 * packages
    assert np.all(np.diff(tc) > 0) and meta["repeated"] >= 0  # one row per package
    assert col("arm", "z_m").min() > 0 and np.ptp(col("arm", "q5_rad")) > 0  # the arm moved, the wrist turned
    w = col("gripper", "width_m")
    assert len(w) > 5 and 0 <= w.min() < w.max() <= 0.141
    assert set(col("gripper", "object_status")) <= {0, 1, 2, 3}
    assert rec["recording"]["samples"] == {name: t.num_rows for name, (t, _) in files.items()}
    # the host clock turns into the wall clock through the files' metadata: the episode ran minutes ago
    assert 0 < time.time() - (t_host[0] + files["fsr"][1]["epoch_minus_monotonic_s"]) < 300


def test_a_protective_stop_mid_episode_aborts_it_safely_and_is_logged(tmp_path):
    spec = TrialSpec("hammer", "da-grd-pi", episodes=3, seed=0)
    lab, devices, operator, grounder = emulated_backend(spec, tmp_path)
    robot = devices.owned[-1].controller
    perturb = operator.perturb

    def perturb_then_stop(d, pivot):
        perturb(d, pivot)
        threading.Timer(0.5, lambda: robot.call("protective_stop")).start()

    operator.perturb = perturb_then_stop
    lines, at_abort = [], []

    def echo(line):  # before the devices (and the virtual lab) close
        if line.startswith("stopped after episode"):
            at_abort.append(robot.state())
        lines.append(line)

    records = run_lab_trial(spec, lab, tmp_path, operator, backend="emulated", devices=devices, grounder=grounder,
                            progress=False, echo=echo).records
    assert len(records) == 1 and records[0]["outcome"] == "aborted"
    assert "protective stop" in records[0]["abort_reason"] and records[0]["safety"] == "protective_stop"
    assert "--resume" in lines[-1]  # the trial stops and says how to go on
    (st,) = at_abort  # the arm stands in the protective stop (ur_rtde sends no command during one)
    assert st["safety_mode"] == "PROTECTIVE_STOP" and not st["moving"]


def test_dry_run_prints_motions_and_moves_nothing(tmp_path, capsys):
    rc = main(["trial", "--backend", "emulated", "--dry-run", "--object", "hammer", "--episodes", "1",
               "--perturbation", "none", "--out", str(tmp_path / "dry"), "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0 and "DRY RUN" in out
    rec = json.loads((tmp_path / "dry" / "episodes.jsonl").read_text())
    assert out.count("[dry-run] moveL") >= 3 and "[dry-run] gripper" in out, (rec["outcome"], rec["abort_reason"])
    assert not rec["lift_success"]  # nothing moved, so nothing was lifted
    assert rec["dry_run"] is True and rec["code"]  # marked, and which code ran it
    assert "DRY RUN: 1 episode(s) moved nothing" in out  # the summary says so too
    assert json.loads((tmp_path / "dry" / "summary.json").read_text())["dry_run"] == 1


def test_declining_the_plan_runs_nothing(tmp_path):
    spec = TrialSpec("hammer", "da-grd-pi", episodes=1)
    lab, devices, _, grounder = emulated_backend(spec, tmp_path)
    asked = []
    op = ConsoleOperator(ask=lambda q: asked.append(q) or "n", echo=lambda *a: None)
    assert run_lab_trial(spec, lab, tmp_path, op, devices=devices, grounder=grounder, progress=False,
                         echo=lambda *a: None).declined
    assert asked == ["Start the trial with this plan? [y/N] "]
    assert not (tmp_path / "episodes.jsonl").exists() or not (tmp_path / "episodes.jsonl").read_text()


def test_console_operator_reads_a_measured_perturbation_and_the_lift():
    answers = iter(["twelve", "12 -8 15", "maybe", "y"])
    said = []
    op = ConsoleOperator(ask=lambda q: next(answers), echo=said.append)
    dx, dy, dyaw = op.measure_perturbation()
    assert (dx, dy) == pytest.approx((0.012, -0.008)) and dyaw == pytest.approx(0.2618, abs=1e-4)
    assert op.judge_lift() and said == ["  three numbers, e.g. 12 -8 15"]


def test_the_template_loads_and_config_init_never_overwrites(tmp_path):
    path = write_template(tmp_path / "lab.toml")
    lab = load_lab_config(path)
    assert lab.robot.host == "192.168.1.10" and lab.gripper.slave_id == 9
    assert lab.calibration_dir == tmp_path / "calibration"
    with pytest.raises(LabConfigError, match="exists already"):
        write_template(path)
    assert main(["config", "init", str(path)]) == 2


@pytest.mark.parametrize("edit, message", [
    (("[fsr]", "[fsrr]"), r"unknown section \[fsrr\]"),
    (('host = "192.168.1.10"', 'hots = "x"'), r"\[robot\] hots: unknown key"),
    (("max_speed = 0.25", 'max_speed = "fast"'), r"\[limits\] max_speed = 'fast': input should be a valid number"),
    (('connection = "modbus"', 'connection = "usb"'), r"\[gripper\] connection = 'usb': input should be 'modbus' or 'urcap'"),
    (("probe_speed = 0.05", "probe_speed = 0.5"), r"probe_speed = 0.5 exceeds max_speed = 0.25"),
    (("[calibration]", "[calibration]\n["), "not valid TOML"),
])
def test_a_bad_lab_config_names_file_section_and_key(tmp_path, edit, message):
    path = tmp_path / "lab.toml"
    path.write_text(TEMPLATE.replace(*edit, 1))
    with pytest.raises(LabConfigError, match=message):
        load_lab_config(path)
    with pytest.raises(LabConfigError, match="not found"):
        load_lab_config(tmp_path / "none.toml")


def test_calibration_files_round_trip_and_refuse_stale_or_broken_ones(tmp_path):
    c = Calibration("gripper", "2f140-7", {"open_counts": 4, "closed_counts": 229, "max_width_m": 0.14},
                    {"open_width_mm": 140.2})
    path = c.save(tmp_path / file_name("gripper", "2f140-7"))
    back = load(path, "gripper", "2f140-7")
    assert back.values == c.values and back.figures == c.figures and back.date == c.date
    with pytest.raises(CalibrationError, match="unit is '2f140-7' but the lab config names unit '2f140-8'"):
        load(path, "gripper", "2f140-8")
    with pytest.raises(CalibrationError, match="kind is 'gripper', expected 'fsr'"):
        load(path, "fsr")
    path.write_text(path.read_text().replace("closed_counts = 229", "closed_counts = \"x\""))
    with pytest.raises(CalibrationError, match=r"\[values\] closed_counts = 'x' has the wrong type"):
        load(path, "gripper")
    path.write_text("calibration = 3")
    with pytest.raises(CalibrationError, match="no \\[calibration\\] header"):
        load(path, "gripper")
    with pytest.raises(CalibrationError, match="not found .*dagrd calibrate fsr"):
        load(tmp_path / "fsr-x.toml", "fsr")


def test_the_real_backend_needs_calibration_files_for_the_configured_units(tmp_path, capsys):
    path = write_template(tmp_path / "lab.toml")
    with pytest.raises(CalibrationError, match="fsr-fsr-1.toml: calibration file not found"):
        build_devices(load_lab_config(path))
    rc = main(["trial", "--backend", "real", "--config", str(path), "--object", "hammer", "--out", str(tmp_path / "o"),
               "--part-box", "handle:0:10,10,50,50"])
    assert rc == 2 and "calibration file not found" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing written for a run that could not start
    rc = main(["trial", "--backend", "real", "--object", "hammer", "--out", str(tmp_path / "o")])
    assert rc == 2 and "--config" in capsys.readouterr().err


def test_the_real_path_takes_any_object_label_and_logs_it_with_its_instruction(tmp_path):
    from trials.episodes.spec import validate

    spec = TrialSpec("mallet", "da-grd-pi", episodes=1, seed=0, perturbation="none",
                     part_boxes=("handle:0:0,0,319,239",))
    validate(spec, any_label=True)  # no model of a mallet needed on the robot
    with pytest.raises(ValueError, match=r"unknown object 'mallet'.*any label on --backend real"):
        validate(spec)  # the twin needs one
    with pytest.raises(ValueError, match="names no known part"):
        validate(TrialSpec("mallet", "da-grd-pi", part_boxes=("head:0:0,0,9,9",), instruction="grasp the handle"),
                 any_label=True)
    # The lab's code path with a label: the emulated devices stand in for the robot (their plant
    # happens to be a hammer), grounding comes from the drawn box only.
    lab, devices, operator, _ = emulated_backend(TrialSpec("hammer", "da-grd-pi", 1), tmp_path)
    records = run_lab_trial(spec, lab, tmp_path / "run", operator, backend="real", devices=devices,
                            progress=False, echo=lambda *a: None).records
    rec = records[0]
    assert rec["object"] == "mallet" and rec["instruction"] == "grasp the mallet by the handle"
    assert rec["outcome"] in ("task_success", "lift_only", "failure") and rec["capture"]["region"]["part"] == "handle"
    assert json.loads((tmp_path / "run" / "run.json").read_text())["object"] == "mallet"


def test_the_arm_recording_keeps_each_package_once_as_ur_rtde_writes_them(tmp_path):
    """ur_rtde's recorder writes the latest package once a cycle of its own thread (6 decimals,
    header ``name_k`` per vector entry): a row repeating the package before is dropped, a
    skipped package is counted."""
    from trials.results.recording import ArmRecording

    head = ["timestamp", *(f"actual_TCP_pose_{k}" for k in range(6)), *(f"actual_q_{k}" for k in range(6))]
    rows = [0.0, 0.008, 0.008, 0.016, 0.032, 0.040]  # package 0.008 written twice, 0.024 skipped
    lines = [",".join(head)] + [",".join(f"{v:.6f}" for v in [t, 0.4, 0.1, 0.2 + t, 3.14, 0.0, 0.0, *[t] * 6])
                                for t in rows]
    path = tmp_path / "arm-rtde.csv"
    path.write_text("\n".join(lines) + "\n")
    rec = ArmRecording(None, path)
    rec.t_host_start = 100.0
    table, missed, repeated, clock = rec.table()
    assert table.column("t_controller_s").to_pylist() == [0.0, 0.008, 0.016, 0.032, 0.040]
    assert (missed, repeated, clock) == (1, 1, 100.0) and not path.exists()
