"""The episode log never lies: a damaged line is named or set aside and said so, a cut-off last
line alone reruns quietly, an episode logged twice is refused, a record missing a key is a
one-line error naming file and line."""

import json
from pathlib import Path

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from trials.cli import main
from trials.results.log import QUARANTINE, EpisodeLog, RunDirError, read_log, read_records


def _rec(k, method="ag", obj="cube"):
    return {"method": method, "object": obj, "episode": k, "seed": 0, "outcome": "task_success",
            "lift_success": True, "task_success": True, "probes": 0}


def _write(tmp_path, lines: list[bytes]) -> Path:
    out = tmp_path / "run"
    out.mkdir(parents=True, exist_ok=True)
    (out / "episodes.jsonl").write_bytes(b"".join(lines))
    (out / "run.json").write_text(json.dumps({"kind": "bench"}))
    return out


def _line(rec) -> bytes:
    return (json.dumps(rec) + "\n").encode()


@pytest.mark.parametrize("garbage", [b"{\"method\": \"ag\", \"obj", b"\x00\xff\xfe\x89PNG\x1a", b"not json at all"])
def test_a_damaged_middle_line_stops_the_report_naming_file_and_line(tmp_path, garbage, capsys):
    out = _write(tmp_path, [_line(_rec(0)), garbage + b"\n", _line(_rec(2))])
    with pytest.raises(RunDirError, match=r"episodes.jsonl:2: damaged line, not an episode record; --resume"):
        read_log(out)
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert "episodes.jsonl:2: damaged line" in err and "Traceback" not in err and err.count("\n") == 1


def test_resume_moves_a_damaged_line_to_quarantine_says_so_and_keeps_every_good_record(tmp_path):
    out = _write(tmp_path, [_line(_rec(0)), b"\x00\xffgarbage\n", _line(_rec(2))])
    said = []
    log = EpisodeLog(out, {"kind": "bench"}, resume=True, echo=said.append)
    assert [r["episode"] for r in log.records] == [0, 2] and log.done() == {("cube", "ag", 0), ("cube", "ag", 2)}
    assert len(said) == 1 and "episodes.jsonl:2: damaged line moved to" in said[0] and QUARANTINE in said[0]
    kept = json.loads((out / QUARANTINE).read_text())
    assert kept["line"] == 2 and "garbage" in kept["text"]
    assert [r["episode"] for r in read_log(out)] == [0, 2]  # the log reads clean now


def test_only_a_cut_off_last_line_is_dropped_quietly(tmp_path):
    out = _write(tmp_path, [_line(_rec(0)), _line(_rec(1))[:20]])  # killed while writing episode 1
    assert [r["episode"] for r in read_log(out)] == [0]
    said = []
    log = EpisodeLog(out, {"kind": "bench"}, resume=True, echo=said.append)
    assert said == [] and log.done() == {("cube", "ag", 0)} and not (out / QUARANTINE).exists()
    log.append(_rec(1))
    assert [r["episode"] for r in read_log(out)] == [0, 1]
    # A complete but damaged last line (its newline written) is no cut-off: it is named.
    (out / "episodes.jsonl").write_bytes(_line(_rec(0)) + b"{broken\n")
    with pytest.raises(RunDirError, match="episodes.jsonl:2: damaged line"):
        read_log(out)


def test_an_episode_logged_twice_is_refused_not_counted_twice(tmp_path, capsys):
    out = _write(tmp_path, [_line(_rec(0)), _line(_rec(1)), _line(_rec(0))])
    with pytest.raises(RunDirError, match=r"episodes.jsonl:3: episode 0 of ag on cube is logged twice \(first at line 1\)"):
        read_log(out)
    with pytest.raises(RunDirError, match="logged twice"):
        EpisodeLog(out, {"kind": "bench"}, resume=True)
    assert main(["report", str(out)]) == 2 and "logged twice" in capsys.readouterr().err
    # An interrupted episode and its rerun are not a duplicate.
    interrupted = {**_rec(1), "outcome": "aborted", "abort_reason": "interrupted", "task_success": False}
    out2 = _write(tmp_path / "b", [_line(_rec(0)), _line(interrupted), _line(_rec(1))])
    assert [r["episode"] for r in read_log(out2)] == [0, 1]
    log = EpisodeLog(out2, {"kind": "bench"}, resume=True)
    with pytest.raises(RunDirError, match="episode 1 of ag on cube is logged already"):
        log.append(_rec(1))


def test_a_record_missing_a_key_is_a_one_line_error_naming_file_and_line(tmp_path, capsys):
    bad = _rec(1)
    del bad["lift_success"]
    out = _write(tmp_path, [_line(_rec(0)), _line(bad)])
    with pytest.raises(RunDirError, match=r"episodes.jsonl:2: the episode record has no 'lift_success'"):
        read_log(out)
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert "episodes.jsonl:2: the episode record has no 'lift_success'" in err and "Traceback" not in err


@settings(max_examples=60, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=12), st.binary(min_size=1, max_size=40))
@example(damaged=[True], junk=b"\t")  # a line of only whitespace was once skipped as blank, unaccounted for
def test_every_line_is_accounted_for(tmp_path_factory, damaged, junk):
    """Whatever lines are damaged, the reader returns the good records in order or names the
    first damaged line; with quarantine every good record stays and every bad one is kept aside."""
    junk = junk.replace(b"\n", b"?")
    if json_ok(junk):
        junk = b"\x00" + junk
    lines = [junk + b"\n" if bad else _line(_rec(k)) for k, bad in enumerate(damaged)]
    out = _write(tmp_path_factory.mktemp("log"), lines)
    path = out / "episodes.jsonl"
    first_bad = next((k + 1 for k, bad in enumerate(damaged) if bad), None)
    if first_bad is None:
        assert [r["episode"] for r in read_records(path)] == list(range(len(damaged)))
        return
    with pytest.raises(RunDirError, match=f"episodes.jsonl:{first_bad}: damaged line"):
        read_records(path)
    good = read_records(path, quarantine=True, echo=lambda m: None)
    assert [r["episode"] for r in good] == [k for k, bad in enumerate(damaged) if not bad]
    kept = [json.loads(x)["line"] for x in (out / QUARANTINE).read_text().splitlines()]
    assert kept == [k + 1 for k, bad in enumerate(damaged) if bad]


def json_ok(raw: bytes) -> bool:
    try:
        return isinstance(json.loads(raw.decode("utf-8")), dict)
    except (UnicodeDecodeError, ValueError):
        return False
