"""The episode record's schema, written once: one constructor per kind of record without an
outcome to score, the same keys in every record, and old logs still read."""

import json

import pytest

from trials.results.log import EpisodeLog, is_interrupted, read_records
from trials.results.record import ERROR, FIELDS, INTERRUPTED, REQUIRED, EpisodeRecord


def test_an_aborted_record_has_every_key_and_no_score():
    rec = EpisodeRecord.aborted("da-grd-pi", "hammer", 3, 0, "arm: protective stop", safety="protective_stop",
                                backend="real").to_dict()
    assert list(rec) == list(FIELDS)
    assert rec["outcome"] == "aborted" and rec["abort_reason"] == "arm: protective stop"
    assert rec["safety"] == "protective_stop" and rec["backend"] == "real"
    assert not rec["lift_success"] and not rec["task_success"] and rec["probes"] is None and rec["steps"] == []


def test_an_interrupted_record_is_kept_but_runs_again(tmp_path):
    log = EpisodeLog(tmp_path, {"kind": "trial"}, resume=False)
    log.append(EpisodeRecord.aborted("ag", "cube", 0, 0, INTERRUPTED).to_dict())
    assert is_interrupted(read_records(tmp_path / "episodes.jsonl")[0]) and not log.done()


def test_a_software_error_is_its_own_outcome():
    rec = EpisodeRecord.failed("ag", "cube", 1, 0, "RuntimeError: boom", "Traceback ...").to_dict()
    assert rec["outcome"] == ERROR and rec["error"] == "RuntimeError: boom" and rec["traceback"] == "Traceback ..."


def test_an_unknown_field_is_a_bug_not_a_new_key():
    rec = EpisodeRecord("ag", "cube", 0, 0)
    with pytest.raises(AttributeError, match="no field 'probe_count'"):
        rec.update(probe_count=3)


def test_a_log_written_before_the_schema_still_reads(tmp_path):
    """Runs logged before every key was written (no backend, no nulls) are read for reports and resumed."""
    old = {k: v for k, v in EpisodeRecord("ag", "cube", 0, 0, outcome="failure").to_dict().items() if k in REQUIRED}
    (tmp_path / "episodes.jsonl").write_text(json.dumps(old) + "\n")
    assert read_records(tmp_path / "episodes.jsonl") == [old]
    broken = {k: v for k, v in old.items() if k != "probes"}
    (tmp_path / "episodes.jsonl").write_text(json.dumps(broken) + "\n")
    with pytest.raises(ValueError, match=":1: the episode record has no 'probes'"):
        read_records(tmp_path / "episodes.jsonl")
