"""Trial protocol, episode logs, resume, reports and the CLI's errors (the twin backend)."""

import json

import numpy as np
import pytest

from dagrd.memory import VisualMemory
from trials.cli import main
from trials.episodes.spec import TrialSpec
from trials.episodes.trial import run_trial
from trials.results.record import FIELDS as RECORD_FIELDS
from trials.results.report import read_log, summarize


def test_a_trial_logs_every_episode_and_writes_its_report(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["trial", "--backend", "sim", "--object", "cube", "--method", "ag", "--episodes", "2",
                 "--seed", "1", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert text.count("cube ag ep") == 2 and "OVERALL" in text
    recs = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert [r["episode"] for r in recs] == [0, 1]
    for r in recs:
        assert set(r) == set(RECORD_FIELDS)  # every key of the schema, in every record
        assert set(r["perturbation"]) == {"dx_m", "dy_m", "dyaw_rad", "mode"} and r["perturbation"]["mode"] == "random"
        assert r["outcome"] in ("task_success", "lift_only", "failure", "aborted")
        assert r["steps"][0]["kind"] == "nominal"
    summary = json.loads((out / "summary.json").read_text())
    row = summary["results"][0]
    assert {"method", "object", "episodes", "lift_rate", "task_rate", "mean_probes"} <= set(row)
    assert row["episodes"] == 2 and 0 <= row["lift_rate"] <= 1
    assert {"method", "lift_rate", "task_rate", "mean_probes"} <= set(summary["overall"][0])
    assert "## Lift success" in (out / "tables.md").read_text()
    assert (out / "results.png").stat().st_size > 1000
    assert json.loads((out / "run.json").read_text())["object"] == "cube"
    # Each episode's visual memory is saved and loads back.
    mem, meta = VisualMemory.load(sorted((out / "memory").glob("*.npz"))[0])
    assert meta["part"] == "body" and len(meta["cameras"]) == 2
    assert len(mem.geometry.points) > 100


def test_the_same_perturbations_for_every_method(tmp_path):
    a = run_trial(TrialSpec("cube", "ag", 2, 5), tmp_path / "a", progress=False, echo=lambda s: None).records
    b = run_trial(TrialSpec("cube", "lgws", 1, 5), tmp_path / "b", progress=False, echo=lambda s: None).records
    assert a[0]["perturbation"] == b[0]["perturbation"]
    assert a[0]["capture"]["stale_grasp"] == b[0]["capture"]["stale_grasp"]


def test_resume_reruns_a_killed_episode_and_never_duplicates(tmp_path):
    out = tmp_path / "run"
    spec = TrialSpec("cube", "ag", 2, 2)
    run_trial(spec, out, progress=False, echo=lambda s: None)
    log = out / "episodes.jsonl"
    first, second = log.read_text().splitlines()
    log.write_text(first + "\n" + second[: len(second) // 2])  # killed while writing episode 1
    with pytest.raises(ValueError, match="--resume"):
        run_trial(spec, out, progress=False, echo=lambda s: None)
    assert log.read_text().startswith(first)  # nothing overwritten
    res = run_trial(TrialSpec("cube", "ag", 3, 2), out, resume=True, progress=False, echo=lambda s: None)
    assert res.ran == 2
    recs = read_log(out)
    assert [r["episode"] for r in recs] == [0, 1, 2] and recs[0] == json.loads(first)
    with pytest.raises(ValueError, match="different run .*seed"):
        run_trial(TrialSpec("cube", "ag", 3, 9), out, resume=True, progress=False, echo=lambda s: None)


def test_the_bench_shares_captures_streams_records_and_resumes(tmp_path):
    """On two workers: every (object, method) episode once, each method's record what a
    separate trial gives (the capture is shared, not changed), and a resumed bench runs only
    what the log lacks."""
    from trials.episodes.bench import run_bench

    out = tmp_path / "bench"
    recs = run_bench(["cube", "phone"], ["ag", "lgws"], 1, 4, 2, out, progress=False)
    assert sorted((r["object"], r["method"]) for r in recs) == [
        ("cube", "ag"), ("cube", "lgws"), ("phone", "ag"), ("phone", "lgws")]
    assert sorted(r["capture"]["shared"] for r in recs) == [False, False, True, True]
    alone = run_trial(TrialSpec("cube", "lgws", 1, 4), tmp_path / "alone", progress=False,
                      echo=lambda s: None).records[0]
    shared = [r for r in recs if r["object"] == "cube" and r["method"] == "lgws"][0]
    for key in ("perturbation", "outcome", "probes", "executed_grasp", "true_task_grasp"):
        assert shared[key] == alone[key]
    log = out / "episodes.jsonl"
    lines = log.read_text().splitlines()
    log.write_text("\n".join(lines[:3]) + "\n")  # the last episode's record lost with the run
    again = run_bench(["cube", "phone"], ["ag", "lgws"], 1, 4, 2, out, resume=True, progress=False)
    assert len(again) == 4 and len(read_log(out)) == 4
    assert [json.loads(x) for x in log.read_text().splitlines()[:3]] == [json.loads(x) for x in lines[:3]]


def test_summary_means_probes_over_lifts_and_overall_over_objects():
    recs = [
        {"method": "m", "object": "a", "lift_success": True, "task_success": True, "probes": 4, "outcome": "task_success"},
        {"method": "m", "object": "a", "lift_success": True, "task_success": False, "probes": 0, "outcome": "lift_only"},
        {"method": "m", "object": "a", "lift_success": False, "task_success": False, "probes": 9, "outcome": "failure"},
        {"method": "m", "object": "b", "lift_success": True, "task_success": True, "probes": 2, "outcome": "task_success"},
    ]
    s = summarize(recs)
    a = [r for r in s["results"] if r["object"] == "a"][0]
    assert a["lift_rate"] == pytest.approx(2 / 3) and a["mean_probes"] == pytest.approx(2.0)
    o = s["overall"][0]
    assert o["lift_rate"] == pytest.approx((2 / 3 + 1) / 2) and o["mean_probes"] == pytest.approx(2.0)


@pytest.mark.parametrize("args,needle", [
    (["trial", "--object", "teapot", "--out", "X"], "--object"),
    (["trial", "--method", "pi", "--out", "X"], "--method"),
    (["trial", "--object", "hammer", "--instruction", "grasp it by the claw", "--out", "X"], "known parts: handle, head"),
    (["trial", "--object-mesh", "missing.stl", "--out", "X"], "no such mesh file"),
    (["report", "nowhere"], "no episodes.jsonl"),
    (["bench", "--objects", "cube,teapot", "--episodes", "1", "--out", "X"], "--objects"),
    (["trial", "--object", "hammer", "--backend", "real", "--out", "X"], "--config: --backend real needs the lab config"),
    (["trial", "--object", "hammer", "--backend", "real", "--config", "missing.toml", "--out", "X"], "lab config not found"),
    (["trial", "--object", "hammer", "--dry-run", "--out", "X"], "--dry-run is for --backend real or emulated"),
    (["trial", "--object", "hammer", "--perturbation", "free", "--out", "X"], "free needs an operator"),
])
def test_bad_input_is_a_one_line_error(tmp_path, monkeypatch, capsys, args, needle):
    args = [str(tmp_path / a) if a == "X" else a for a in args]
    monkeypatch.chdir(tmp_path)  # the relative paths name nothing
    try:
        rc = main(args)
    except SystemExit as e:  # argparse's errors
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err.strip().splitlines()[-1], err  # the last line names the problem


def test_report_regenerates_from_logs(tmp_path, capsys):
    out = tmp_path / "run"
    run_trial(TrialSpec("cube", "ag", 1, 0), out, progress=False, echo=lambda s: None)
    assert not (out / "summary.json").exists()  # run_trial logs; reports come from the logs
    assert main(["report", str(out)]) == 0
    assert (out / "summary.json").exists() and (out / "tables.md").exists()
    assert np.isfinite(json.loads((out / "summary.json").read_text())["overall"][0]["lift_rate"])


def test_a_box_drawn_on_the_image_grounds_the_trial(tmp_path):
    spec = TrialSpec("cube", "ag", 1, 0, perturbation="none", instruction="grasp the cube by the top",
                     part_boxes=("top:0:0,0,319,239",))
    rec = run_trial(spec, tmp_path / "run", progress=False, echo=lambda s: None).records[0]
    assert rec["capture"]["region"]["part"] == "top" and rec["capture"]["part_boxes"] == ["top:0:0,0,319,239"]
    assert rec["lift_success"]
    with pytest.raises(ValueError, match="--part-box"):
        run_trial(TrialSpec("cube", "ag", 1, 0, part_boxes=("top:0:1,2",)), tmp_path / "bad", progress=False)


def test_trial_viewer_without_a_display_says_so(tmp_path, monkeypatch, capsys):
    for var in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    rc = main(["trial", "--object", "cube", "--method", "ag", "--episodes", "1", "--out", str(tmp_path / "r"),
               "--viewer", "--quiet"])
    out = capsys.readouterr()
    assert rc == 0 and "--viewer: no display found" in out.err and "cube ag ep" in out.out


def test_report_draws_one_episode_on_request(tmp_path, capsys):
    """An episode that probed (its final belief drawn) and one whose nominal grasp held (no
    belief: its record's final_belief is None)."""
    out = tmp_path / "run"
    run_trial(TrialSpec("cube", "da-grd-pi", 2, 3), out, progress=False, echo=lambda s: None)
    recs = read_log(out)
    assert sorted(bool(r["probes"]) for r in recs) == [False, True]  # seed 3: episode 0 held, 1 probed
    for rec in recs:
        assert main(["report", str(out), "--episode", f"cube:da-grd-pi:{rec['episode']}"]) == 0
        png = out / f"episode-cube-da-grd-pi-{rec['episode']}.png"
        assert png.exists() and png.stat().st_size > 5000
        assert (rec["final_belief"] is None) == (not rec["probes"])
        if rec["probes"]:
            assert len(rec["final_belief"]["poses"]) == 256
    assert main(["report", str(out), "--episode", "cube:da-grd-pi:7"]) == 2
    assert "no logged episode" in capsys.readouterr().err


@pytest.mark.parametrize("box, says", [
    ("handle:5:10,10,40,40", "camera 5 does not exist (this capture has cameras 0..1)"),
    ("handle:0:100,100,400,120", "leaves camera 0's 320 x 240 image"),
    ("handle:0:0,0,8,8", "covers none of the object's segmented points"),
])
def test_a_bad_part_box_is_one_line_and_leaves_no_run_directory(tmp_path, capsys, box, says):
    from trials.cli import main

    out = tmp_path / "run"
    rc = main(["trial", "--object", "hammer", "--episodes", "1", "--part-box", box, "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and says in err and f"--part-box {box}" in err and err.count("\n") == 1, err
    assert not out.exists()


def test_a_mesh_trial_is_logged_under_the_mesh_name():
    from trials.cli import build_parser
    from trials.cli.trial import trial_spec

    spec = trial_spec(build_parser().parse_args(["trial", "--object-mesh", "lab/spray-bottle.stl", "--out", "X"]))
    assert spec.object == "spray-bottle" and spec.run_key()["object"] == "spray-bottle"
    assert spec.run_key()["mesh"] == "lab/spray-bottle.stl"


def test_a_failed_capture_ends_its_episode_not_the_trial(tmp_path, monkeypatch):
    """Under lab realism a capture can fail (one grounding failure must not cost a whole trial):
    the episode is logged as aborted with the reason, the others run."""
    from trials.episodes import capture as cap

    real = cap.segment_object
    calls = []

    def flaky(frames, *a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise ValueError("segmentation: nothing stands on the table inside the workspace")
        return real(frames, *a, **k)

    monkeypatch.setattr(cap, "segment_object", flaky)
    res = run_trial(TrialSpec("cube", "ag", episodes=3), tmp_path / "run", progress=False, echo=lambda s: None)
    recs = {r["episode"]: r for r in res.records}
    assert sorted(recs) == [0, 1, 2]
    assert recs[1]["outcome"] == "aborted" and recs[1]["abort_reason"].startswith("capture: segmentation")
    assert recs[0]["outcome"] != "aborted" and recs[2]["outcome"] != "aborted"
    assert summarize(read_log(tmp_path / "run"))["results"][0]["aborted"] == 1


def test_the_report_counts_mujoco_warnings_and_says_none_when_healthy():
    from trials.results.report import summary_table

    def rec(ep, warn):
        return {"method": "ag", "object": "cube", "episode": ep, "seed": 0, "outcome": "failure", "lift_success": False,
                "task_success": False, "probes": 0, "mujoco_warnings": warn}

    healthy = summarize([rec(0, {}), rec(1, {})])
    assert healthy["mujoco_warnings"]["with_warnings"] == 0
    assert "MuJoCo warnings: none in 2 twin episodes" in summary_table(healthy)
    sick = summarize([rec(0, {}), rec(1, {"BADQACC": 3}), rec(2, {"BADQACC": 1, "CONTACTFULL": 2})])
    w = sick["mujoco_warnings"]
    assert w == {"episodes": 3, "with_warnings": 2, "kinds": {"BADQACC": 4, "CONTACTFULL": 2},
                 "first": ["cube:ag:1", "cube:ag:2"]}
    assert "BADQACC x4, CONTACTFULL x2" in summary_table(sick)
    lab_robot = {k: v for k, v in rec(0, {}).items() if k != "mujoco_warnings"}  # no twin, no line
    assert summarize([lab_robot])["mujoco_warnings"] is None and "MuJoCo" not in summary_table(summarize([lab_robot]))


def test_an_object_without_symmetry_has_no_modulo_symmetry_rate_and_one_with_it_counts_its_turns():
    """Every record carries ``task_success_symmetric``, null where the object has no symmetry: a
    null is no figure (the console printed 0.0 % beside a strict 80 % for the hammer)."""
    base = {"method": "m", "lift_success": True, "probes": 2, "outcome": "task_success"}
    recs = [{**base, "object": "hammer", "task_success": True, "task_success_symmetric": None},
            {**base, "object": "hammer", "task_success": False, "task_success_symmetric": None},
            {**base, "object": "torus", "task_success": False, "task_success_symmetric": True},
            {**base, "object": "torus", "task_success": False, "task_success_symmetric": False}]
    rows = {r["object"]: r for r in summarize(recs)["results"]}
    assert "task_rate_symmetric" not in rows["hammer"] and rows["hammer"]["task_rate"] == 0.5
    assert rows["torus"]["task_rate_symmetric"] == 0.5 and rows["torus"]["task_rate"] == 0.0
