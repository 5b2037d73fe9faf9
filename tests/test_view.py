"""The rerun view: a twin episode streamed to an .rrd and read back with rerun's own reader, the
belief trace kept beside the visual memory, and ``dagrd view`` replaying a logged episode."""

import json
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")

from trials.cli import main  # noqa: E402
from trials.results.trace import BeliefTrace  # noqa: E402

RERUN = Path(sys.executable).with_name("rerun")
CHUNK = re.compile(r"with (\d+) rows .* - (/\S+) - data columns: \[(.*)\]")


def rrd_rows(path: Path) -> Counter:
    """Rows per entity, as ``rerun rrd print`` reads the file."""
    out = subprocess.run([str(RERUN), "rrd", "print", str(path)], capture_output=True, text=True, check=True).stdout
    rows: Counter = Counter()
    for m in CHUNK.finditer(out):
        rows[m.group(2)] += int(m.group(1))
    return rows


@pytest.fixture(scope="module")
def twin_run(tmp_path_factory):
    """One DA-GRD episode that probes (hammer, seed 4, episode 0: three probes), streamed to a file."""
    out = tmp_path_factory.mktemp("view") / "run"
    rrd = out.parent / "live.rrd"
    rc = main(["trial", "--object", "hammer", "--episodes", "1", "--seed", "4", "--out", str(out), "--quiet",
               "--view-save", str(rrd)])
    assert rc == 0
    rec = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    return out, rrd, rec


def test_a_twin_episode_streams_its_belief_probes_and_signals_to_an_rrd(twin_run):
    out, rrd, rec = twin_run
    probes = [s for s in rec["steps"] if s["kind"] == "probe"]
    assert len(probes) >= 2, "the episode was chosen for its probes"
    rows = rrd_rows(rrd)
    believed = [s for s in rec["steps"] if s["belief"] is not None]
    assert rows["/belief/particles"] == len(believed)  # one batch per update
    assert rows["/belief/yaw"] == len(believed) and rows["/belief/best/1"] == len(believed)
    for n in range(1, len(probes) + 1):  # each probe once, and its label turned off when the next one comes
        assert rows[f"/probes/{n}"] == (2 if n < len(probes) else 1)
    assert rows[f"/probes/{len(probes) + 1}"] == 0
    touched = [n for n, p in enumerate(probes, 1) if p["outcome"].get("contact")]
    assert touched and sum(rows[k] for k in rows if k.startswith("/contacts/")) == \
        sum(2 if n < len(probes) else 1 for n in touched)
    # The FSR at its 500 Hz through every sweep, the wrench at 100 Hz through every descent.
    sweep_s = sum(p["outcome"]["duration_s"] for p in probes if p["action"]["kind"] == "horizontal")
    assert rows["/signals/fsr/ch0"] == rows["/signals/fsr/ch1"] >= 500 * sweep_s * 0.9
    assert all(rows[f"/signals/wrench/{c}"] > 50 for c in ("fx", "fy", "fz", "mx", "my", "mz"))
    assert rows["/signals/gripper/width_m"] > 10
    assert rows["/evaluator/true_pose"] == 1 and rows["/grasps/committed"] >= 2  # the nominal and the final
    assert rows["/world/capture/cloud"] == 1 and rows["/log"] == len(rec["steps"]) + 1


def test_the_recording_carries_a_layout_framed_on_the_object_and_labels_only_the_latest_probe(twin_run):
    """The web viewer gave the 3D scene a ninth of the screen, framed on the whole table, with
    every label piled up: a blueprint comes with the recording now."""
    out, rrd, rec = twin_run
    printed = subprocess.run([str(RERUN), "rrd", "print", "--verbose", str(rrd)], capture_output=True, text=True,
                             check=True).stdout
    assert "BlueprintActivationCommand" in printed  # a blueprint store beside the recording, made active
    views = set(re.findall(r" - (/view/[0-9a-f-]+) - data columns: \[\S+@ViewBlueprint:class_identifier", printed))
    assert len(views) == 6  # the scene, the belief from above, three signal series, the step log
    assert len(re.findall(r"/EyeControls3D@EyeControls3D:look_target", printed)) == 2  # both 3D views framed
    for entity in ("/grasps/candidates", "/belief/best/1", "/grasps/stale", "/grasps/best", "/grasps/committed",
                   "/evaluator/true_pose", "/evaluator/true_task_grasp"):  # labels off where they piled up
        assert re.search(rf" - {entity} - data columns: \[[^\]]*{entity}@\w+:show_labels", printed), entity


def test_every_steps_belief_is_kept_beside_the_memory_and_ends_on_the_truth(twin_run):
    out, _, rec = twin_run
    trace = BeliefTrace.load(out / "belief" / "hammer-da-grd-pi-0000.npz")
    assert trace.timeline == "sim_time" and trace.steps == [s["index"] for s in rec["steps"]]
    assert trace.kinds == [s["kind"] for s in rec["steps"]]
    assert np.all(np.diff(trace.t) > 0)  # sim times, in order
    for s, p, w in zip(rec["steps"], trace.poses, trace.weights):
        if s["belief"] is not None:
            assert len(p) == len(w) == s["belief"]["n"]
    # the last belief is the one the log keeps, and its weighted mean is on the true pose (after a
    # resampling every weight is the same, so no single hypothesis is the heaviest)
    final = np.asarray(rec["final_belief"]["poses"])
    assert np.allclose(trace.poses[-1], final, atol=1e-4)
    mean = np.average(trace.poses[-1][:, :2], weights=trace.weights[-1], axis=0)
    assert rec["outcome"] == "task_success"
    assert np.hypot(*(mean - rec["true_pose"][:2])) < 0.005


def test_dagrd_view_replays_a_logged_episode(twin_run, tmp_path, capsys):
    out, live, rec = twin_run
    replayed = tmp_path / "replay.rrd"
    assert main(["view", str(out), "--episode", "hammer:da-grd-pi:0", "--view-save", str(replayed)]) == 0
    assert "hammer:da-grd-pi:0 (task_success" in capsys.readouterr().out
    rows, live_rows = rrd_rows(replayed), rrd_rows(live)
    for entity in ("/belief/particles", "/belief/best/1", "/grasps/candidates", "/grasps/committed",
                   "/evaluator/true_pose", "/world/capture/cloud"):
        assert rows[entity] == live_rows[entity], entity
    assert sorted(k for k in rows if k.startswith("/probes/")) == sorted(k for k in live_rows if k.startswith("/probes/"))
    # a run logged before belief traces were kept, and an episode that is not in the log
    (out / "belief" / "hammer-da-grd-pi-0000.npz").rename(tmp_path / "kept.npz")
    try:
        assert main(["view", str(out), "--episode", "hammer:da-grd-pi:0", "--view-save", str(replayed)]) == 2
        assert "hammer-da-grd-pi-0000.npz is missing" in capsys.readouterr().err
    finally:
        (tmp_path / "kept.npz").rename(out / "belief" / "hammer-da-grd-pi-0000.npz")
    assert main(["view", str(out), "--episode", "hammer:da-grd-pi:7", "--view-save", str(replayed)]) == 2
    assert "no logged episode hammer:da-grd-pi:7" in capsys.readouterr().err


def test_the_episode_figure_draws_every_steps_belief(twin_run, capsys):
    out, _, _ = twin_run
    assert main(["report", str(out), "--episode", "hammer:da-grd-pi:0", "--strip"]) == 0
    png = out / "episode-hammer-da-grd-pi-0.png"
    assert png.exists() and f"episode figure: {png}" in capsys.readouterr().out


def test_a_viewer_without_a_display_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rc = main(["trial", "--object", "hammer", "--episodes", "1", "--out", str(tmp_path / "r"), "--view", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "--view: no display" in err and "--view-save" in err and err.count("\n") == 1
    assert not (tmp_path / "r").exists()


def test_view_serve_listens_on_this_machine_only_unless_told(capsys):
    """rerun's own serve_grpc and serve_web_viewer listen on every interface (on a lab network,
    the robot's live data for anyone); --view-serve binds 127.0.0.1, --view-host another address."""
    import psutil

    from trials.view.sinks import ViewSinks

    said = []
    sinks = ViewSinks(serve=True, echo=said.append)
    try:
        procs = [psutil.Process(sinks._server.proc.pid)]
        procs += procs[0].children(recursive=True)
        listening = {c.laddr.ip for p in procs for c in p.net_connections() if c.status == psutil.CONN_LISTEN}
        assert listening == {"127.0.0.1"}, listening
        assert said and said[0].startswith("view: open http://127.0.0.1:") and said[0].endswith("on this machine")
        stream = sinks.open("cube:ag:0")
        sinks.close(stream)
    finally:
        sinks._server.close()
    assert not any(p.is_running() and p.status() != psutil.STATUS_ZOMBIE for p in procs)  # the server ends with it
    assert main(["trial", "--object", "cube", "--episodes", "1", "--out", "x", "--view-host", "0.0.0.0"]) == 2
    assert capsys.readouterr().err.strip() == "dagrd trial: --view-host: only with --view-serve"


def test_a_file_of_several_episodes_verifies_and_holds_each_as_its_own_recording(tmp_path):
    """Episodes appended byte for byte made a file `rerun rrd verify` rejected ("Corrupt RRD
    manifest ... chunk IDs don't align"; one episode verified); each is merged in now."""
    rrd = tmp_path / "two.rrd"
    assert main(["trial", "--object", "cube", "--method", "ag", "--episodes", "2", "--out", str(tmp_path / "run"),
                 "--quiet", "--view-save", str(rrd)]) == 0
    r = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert r.returncode == 0 and "verified without error" in r.stdout + r.stderr, r.stdout + r.stderr
    printed = subprocess.run([str(RERUN), "rrd", "print", str(rrd)], capture_output=True, text=True, check=True).stdout
    assert len(set(re.findall(r'"(cube-ag-\d-\d+)"', printed))) == 2  # episode 0 and 1, apart
    assert not list(tmp_path.glob("two.rrd.*"))  # no part or merge file left beside it
