"""The bench's engines: a failing episode is a record, not the end of the bench; Ray runs the
same jobs as the local worker pool, record for record, and retries a task whose worker died."""

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from trials.episodes import bench
from trials.episodes.bench import run_bench
from trials.cli import main
from trials.results.log import read_log, without_timings as comparable


def logged(out: Path) -> dict:
    lines = (out / "episodes.jsonl").read_text().splitlines()
    recs = [json.loads(line) for line in lines]
    keys = [(r["object"], r["method"], r["episode"]) for r in recs]
    assert len(keys) == len(set(keys)), "an episode logged twice"
    return {k: comparable(r) for k, r in zip(keys, recs)}


def test_an_episode_that_raises_is_an_error_record_the_bench_goes_on_and_resume_runs_it(tmp_path, monkeypatch,
                                                                                        capsys):
    real = bench.run_episode

    def noisy(spec, episode, *a, **kw):
        if episode == 1:
            raise ValueError("no object points above the table")
        return real(spec, episode, *a, **kw)

    monkeypatch.setattr(bench, "run_episode", noisy)  # the workers fork with it
    out = tmp_path / "run"
    recs = run_bench(["cube"], ["ag"], 4, 0, 2, out, progress=False, base=bench.TrialSpec("cube", "ag", perturbation="none"))
    outcomes = {r["episode"]: r["outcome"] for r in recs}
    assert outcomes[1] == "error" and all(outcomes[k] != "error" for k in (0, 2, 3)), outcomes
    err = next(r for r in recs if r["episode"] == 1)
    assert err["error"] == "ValueError: no object points above the table" and "noisy" in err["traceback"]
    monkeypatch.setattr(bench, "run_episode", real)
    assert main(["report", str(out)]) == 0
    text = capsys.readouterr().out
    assert "cube" in text and "errors: 1 episode(s) could not be run and are not counted above" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["results"][0]["episodes"] == 3 and summary["errors"]["episodes"] == 1
    assert main(["bench", "--objects", "cube", "--methods", "ag", "--episodes", "4", "--perturbation", "none",
                 "--out", str(out), "--resume", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "--resume: 3 episode(s) logged already, skipped; 1 to run, 1 of them again after an error (cube:ag:1)" in text
    counted = read_log(out)
    assert sorted(r["episode"] for r in counted) == [0, 1, 2, 3] and all(r["outcome"] != "error" for r in counted)
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 5  # the error stays in the log, superseded


def _kill_one_ray_task(stop: threading.Event, killed: list) -> None:
    """SIGKILL the first process running a bench job (Ray names it ray::_ray_job)."""
    while not stop.is_set() and not killed:
        for pid in os.listdir("/proc"):
            if not pid.isdigit():
                continue
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if cmd.startswith(b"ray::_ray_job"):
                time.sleep(1.0)  # mid-episode
                stat = Path(f"/proc/{pid}/stat").read_text()
                nice = int(stat[stat.rindex(")") + 2:].split()[16])  # field 19 of proc(5)
                os.kill(int(pid), signal.SIGKILL)
                killed.append((int(pid), nice))
                return
        time.sleep(0.05)


def test_ray_gives_the_local_engines_records_and_retries_a_task_whose_worker_died(tmp_path):
    ray = pytest.importorskip("ray")
    args = (["cube"], ["da-grd-pi"], 2, 0, 2)
    run_bench(*args, tmp_path / "local", progress=False)
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_one_ray_task, args=(stop, killed), daemon=True)
    killer.start()
    try:
        run_bench(*args, tmp_path / "ray", progress=False, engine="ray", echo_line=lambda line: None)
    finally:
        stop.set()
        killer.join(2)
    assert killed, "no Ray worker was running a job"
    assert killed[0][1] == os.nice(0), "the bench's Ray workers run below its own priority (they starve when busy)"
    assert not ray.is_initialized()  # the bench shut down the instance it started
    local, on_ray = logged(tmp_path / "local"), logged(tmp_path / "ray")
    assert local == on_ray  # every episode once, each as the local engine ran it (the killed one retried)
    for sub in ("memory", "belief"):
        assert sorted(p.name for p in (tmp_path / "ray" / sub).iterdir()) == \
            sorted(p.name for p in (tmp_path / "local" / sub).iterdir())
