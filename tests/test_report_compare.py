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
