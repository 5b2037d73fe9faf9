"""``dagrd report A B``: runs side by side on the same cells, paired on the episodes both ran."""

import csv
import json

import pytest

from trials.cli import main
from trials.results.report import compare


def write_run(d, rows):
    d.mkdir(parents=True)
    with open(d / "episodes.jsonl", "w") as f:
        for method, obj, ep, lift, task in rows:
            f.write(json.dumps({"method": method, "object": obj, "episode": ep, "seed": 0, "probes": 2 if lift else None,
                                "lift_success": bool(lift), "task_success": bool(task),
                                "outcome": "task_success" if task else "lift_only" if lift else "failure"}) + "\n")


@pytest.fixture
def runs(tmp_path):
    a, b = tmp_path / "before", tmp_path / "after"
    write_run(a, [("da-grd-pi", "hammer", k, lift, task) for k, (lift, task) in enumerate([(1, 1), (1, 1), (1, 0), (0, 0)])])
    write_run(b, [("da-grd-pi", "hammer", k, lift, task) for k, (lift, task) in enumerate([(1, 1), (1, 0), (0, 0), (0, 0)])]
              + [("da-grd-pi", "hammer", 4, 1, 1), ("ag", "hammer", 0, 0, 0)])
    return a, b


def test_runs_are_compared_cell_by_cell_and_paired_on_shared_episodes(runs):
    cmp = compare(list(runs))
    assert cmp["runs"] == ["before", "after"]
    cell = next(r for r in cmp["rows"] if (r["object"], r["method"]) == ("hammer", "da-grd-pi"))
    before, after = cell["runs"]
    assert before["episodes"] == 4 and before["task_rate"] == 0.5
    assert after["episodes"] == 5 and after["task_rate"] == pytest.approx(2 / 5)
    t, lift = cell["paired"][0]["task_success"], cell["paired"][0]["lift_success"]
    assert t["episodes"] == 4  # episode 4 ran only after: not paired
    assert t["difference"] == pytest.approx(-0.25) and t["a_only"] == 0 and t["b_only"] == 1
    assert lift["difference"] == pytest.approx(-0.25)
    lo, hi = t["difference_ci95"]
    assert lo <= -0.25 <= hi
    ag = next(r for r in cmp["rows"] if (r["object"], r["method"]) == ("hammer", "ag"))
    assert ag["runs"][0] is None and ag["paired"][0]["task_success"] is None  # a cell only one run has
    overall = next(r for r in cmp["rows"] if (r["object"], r["method"]) == ("OVERALL", "da-grd-pi"))
    assert overall["runs"][1]["episodes"] == 5


def test_the_report_command_prints_the_table_and_writes_csv(runs, tmp_path, capsys):
    out = tmp_path / "cmp.csv"
    assert main(["report", *map(str, runs), "--csv", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| hammer | da-grd-pi | 4 / " in text and "-25.0 [" in text and "no shared episodes" in text
    rows = list(csv.DictReader(open(out)))
    mine = [r for r in rows if (r["object"], r["method"]) == ("hammer", "da-grd-pi")]
    assert [r["run"] for r in mine] == ["before", "after"]
    assert mine[0]["task_diff"] == "" and float(mine[1]["task_diff"]) == pytest.approx(-0.25)
    assert float(mine[1]["task_lo"]) < float(mine[1]["task_rate"]) < float(mine[1]["task_hi"])
    assert main(["report", *map(str, runs), "--episode", "hammer:da-grd-pi:0"]) == 2


def _set_run(d, **run):
    (d / "run.json").write_text(json.dumps({"kind": "trial", "seed": 0, "backend": "sim", "realism": "nominal", **run}))


def test_a_dry_run_is_marked_and_is_not_compared_with_runs_that_moved_unless_asked(runs, capsys):
    before, after = runs
    lines = (after / "episodes.jsonl").read_text().splitlines()
    (after / "episodes.jsonl").write_text("".join(json.dumps({**json.loads(l), "dry_run": True, "backend": "real"}) + "\n"
                                                  for l in lines))
    _set_run(before)
    _set_run(after, backend="real", dry_run=True, realism=None)
    assert main(["report", str(after)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("DRY RUN: 6 episode(s) moved nothing")
    assert "**DRY RUN: 6 episode(s) moved nothing" in (after / "tables.md").read_text()
    assert json.loads((after / "summary.json").read_text())["dry_run"] == 6
    assert main(["report", str(before), str(after)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"{after} is a dry run" in err and "--mix-dry-runs" in err
    assert main(["report", str(before), str(after), "--mix-dry-runs"]) == 0
    said = capsys.readouterr().out
    assert "The runs differ in backend: before sim vs after real; dry run: before no vs after yes" in said


def test_report_says_what_differs_between_runs_and_when_nothing_does(runs, capsys):
    before, after = runs
    _set_run(before, seed=0)
    _set_run(after, seed=7, realism="lab")
    assert main(["report", str(before), str(after)]) == 0
    out = capsys.readouterr().out
    assert "realism: before nominal vs after lab" in out and "seed: before 0 vs after 7" in out
    assert "backend" not in out.split("The runs differ in", 1)[1].split("\n")[0]
    _set_run(after, seed=0)
    assert main(["report", str(before), str(after)]) == 0
    assert "The runs share backend, dry run or not, realism, seed and code." in capsys.readouterr().out


def test_mujoco_warnings_are_counted_over_twin_episodes_only():
    from trials.results.report import summarize, warnings_line

    base = {"method": "m", "object": "hammer", "seed": 0, "probes": 0, "lift_success": True, "task_success": True,
            "outcome": "task_success"}
    lab = [{**base, "episode": k, "backend": "real", "mujoco_warnings": None} for k in range(2)]
    assert warnings_line(summarize(lab)) is None  # a lab run said "none in 2 twin episodes"
    twin = [{**base, "episode": 2, "backend": "sim", "mujoco_warnings": {}}]
    assert warnings_line(summarize(lab + twin)) == "MuJoCo warnings: none in 1 twin episodes"
