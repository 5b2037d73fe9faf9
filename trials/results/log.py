"""The episode log, DIR/episodes.jsonl: one JSON object per finished episode, appended and
fsynced, read back with every line accounted for.

Only a last line cut off by a kill (no newline after it) is dropped quietly: its episode runs
again. A damaged line anywhere else, a record missing a key and an episode logged twice stop
the reader with the file and line named; ``--resume`` moves damaged lines to
``episodes.quarantine.jsonl`` (and says so) instead.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from drivers.errors import InputError

from trials.results.record import ERROR, INTERRUPTED, REQUIRED

QUARANTINE = "episodes.quarantine.jsonl"


class RunDirError(InputError):
    """The output directory cannot take this run (holds another, or is damaged)."""


def is_interrupted(rec: dict) -> bool:
    return rec.get("outcome") == "aborted" and rec.get("abort_reason") == INTERRUPTED


def is_error(rec: dict) -> bool:
    return rec.get("outcome") == ERROR


def counted(found: list[dict]) -> list[dict]:
    """The records that count, in order: interrupted ones never, an error only while no later
    run of its episode has an outcome (``--resume`` runs errors again)."""
    ran = {episode_key(r) for r in found if not is_interrupted(r) and not is_error(r)}
    return [r for r in found if not is_interrupted(r) and not (is_error(r) and episode_key(r) in ran)]


def without_timings(rec: dict) -> dict:
    """A record less what depends on the machine's speed (wall seconds, planning seconds,
    capture seconds): what two engines, or two runs of the same code, must agree on."""
    r = {k: v for k, v in rec.items() if k != "wall_s"}
    if "capture" in r:
        r["capture"] = {k: v for k, v in r["capture"].items() if k != "seconds"}
    r["steps"] = [{k: v for k, v in s.items() if k != "plan_s"} for s in r.get("steps", [])]
    return r


def episode_key(rec: dict) -> tuple[str, str, int]:
    return rec["object"], rec["method"], rec["episode"]


def _parse(raw: bytes):
    try:
        rec = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    return rec if isinstance(rec, dict) else None


def read_records(path: Path, *, quarantine: bool = False, echo=None) -> list[dict]:
    """Every record of the log, in order, interrupted ones included. ``quarantine``: damaged
    lines go to QUARANTINE beside the log (``echo`` is told) instead of stopping the reader;
    a cut-off last line is then cut from the file too."""
    data = path.read_bytes()
    lines = data.split(b"\n")
    cut = lines[-1] != b""  # the file does not end with a newline: the last write was cut off
    if not cut:
        lines = lines[:-1]
    records, damaged, tail_cut = [], [], False
    for n, raw in enumerate(lines, 1):
        if not raw:  # an empty line; one of only whitespace is damage like any other (dagrd writes neither)
            continue
        rec = _parse(raw)
        if rec is None:
            if cut and n == len(lines):
                tail_cut = True
                continue
            damaged.append((n, raw))
            continue
        missing = [k for k in REQUIRED if k not in rec]
        if missing:
            raise RunDirError(f"{path}:{n}: the episode record has no {missing[0]!r}")
        records.append((n, rec))
    if damaged and not quarantine:
        n, _ = damaged[0]
        more = f" (and {len(damaged) - 1} more)" if len(damaged) > 1 else ""
        raise RunDirError(f"{path}:{n}: damaged line, not an episode record{more}; --resume of this run moves "
                          f"it to {QUARANTINE} and runs its episode again")
    seen: dict[tuple, int] = {}
    for n, rec in records:
        if is_interrupted(rec) or is_error(rec):  # both run again
            continue
        key = episode_key(rec)
        if key in seen:
            raise RunDirError(f"{path}:{n}: episode {key[2]} of {key[1]} on {key[0]} is logged twice "
                              f"(first at line {seen[key]}); remove one of the two lines")
        seen[key] = n
    if quarantine and (damaged or tail_cut):
        if damaged:
            with open(path.with_name(QUARANTINE), "a") as f:
                for n, raw in damaged:
                    f.write(json.dumps({"line": n, "text": raw.decode("utf-8", "backslashreplace")}) + "\n")
        keep = b"".join(raw + b"\n" for n, raw in enumerate(lines, 1)
                        if raw and n not in {d for d, _ in damaged} and not (tail_cut and n == len(lines)))
        tmp = path.with_suffix(".jsonl.tmp")
        tmp.write_bytes(keep)
        os.replace(tmp, path)
        for n, _ in damaged:
            (echo or (lambda m: print(m, file=sys.stderr)))(
                f"{path}:{n}: damaged line moved to {path.with_name(QUARANTINE)}; its episode, if any, runs again")
    return [rec for _, rec in records]


def read_log(out: Path) -> list[dict]:
    """The episodes that count in a run directory (for reports): interrupted ones left out."""
    path = out / "episodes.jsonl"
    if not path.exists():
        raise InputError(f"{out}: no episodes.jsonl here (is it a trial or bench --out directory?)")
    recs = counted(read_records(path))
    if not recs:
        raise InputError(f"{path}: holds no finished episode yet")
    return recs


class EpisodeLog:
    """DIR/episodes.jsonl, appended and fsynced per episode. ``records`` are the episodes that
    count: an interrupted episode stays in the file but is superseded by its rerun."""

    def __init__(self, out: Path, run: dict, resume: bool, on_create=None, echo=None):
        """``on_create(out)`` writes what belongs beside the log once the directory exists."""
        run = json.loads(json.dumps(run))  # compare as stored (tuples become lists)
        self._on_create = on_create
        self.out = out
        self.path = out / "episodes.jsonl"
        run_file = out / "run.json"
        if self.path.exists() or run_file.exists():
            if not resume:
                raise RunDirError(f"{out}: holds a run's logs already; pass --resume to continue it, "
                                  "or choose another --out")
            if run_file.exists():
                old = json.loads(run_file.read_text())
                for k, v in run.items():
                    if k in old and old[k] != v:
                        raise RunDirError(f"{out}: --resume of a different run ({k} was {old[k]!r}, now {v!r})")
        self._run, self._run_file = run, run_file
        found = read_records(self.path, quarantine=True, echo=echo) if self.path.exists() else []
        self.records = counted(found)
        self._done = {episode_key(r) for r in self.records if not is_error(r)}
        self._interrupted = {episode_key(r) for r in found if is_interrupted(r)} - self._done
        self._errors = {episode_key(r) for r in self.records if is_error(r)}
        if resume and self.path.exists():
            self._write_run()

    def _write_run(self) -> None:
        """The run directory and run.json appear with the first record: a run refused while it
        starts (a bad part box, a mesh or a device that fails at the first capture) leaves none."""
        self.out.mkdir(parents=True, exist_ok=True)
        self._run_file.write_text(json.dumps(self._run, indent=2) + "\n")
        if self._on_create is not None:
            self._on_create(self.out)

    def done(self) -> set[tuple[str, str, int]]:
        return set(self._done)

    def resume_line(self, todo: list[tuple[str, str, int]]) -> str:
        """What ``--resume`` skips and what it runs (again)."""
        if not self._done and not self._errors and not self._interrupted:
            return f"--resume: nothing logged in {self.out} yet; {len(todo)} to run"
        line = f"--resume: {len(self._done)} episode(s) logged already, skipped; {len(todo)} to run"
        for what, keys in (("an interruption", self._interrupted), ("an error", self._errors)):
            again = sorted(k for k in todo if k in keys)
            if again:
                shown = ", ".join(f"{o}:{m}:{k}" for o, m, k in again[:8]) + (" ..." if len(again) > 8 else "")
                line += f", {len(again)} of them again after {what} ({shown})"
        return line + ("" if todo else ": nothing left to run")

    def append(self, rec: dict) -> None:
        if not is_interrupted(rec) and episode_key(rec) in self._done:
            raise RunDirError(f"{self.path}: episode {rec['episode']} of {rec['method']} on {rec['object']} "
                              "is logged already")
        if not self._run_file.exists():
            self._write_run()
        with open(self.path, "a") as f:
            f.write(json.dumps(rec) + "\n")
            f.flush()
            os.fsync(f.fileno())
        if is_interrupted(rec):
            return
        key = episode_key(rec)
        if key in self._errors:  # this run of the episode supersedes its error
            self.records = [r for r in self.records if not (is_error(r) and episode_key(r) == key)]
            self._errors.discard(key)
        self.records.append(rec)
        if is_error(rec):
            self._errors.add(key)
        else:
            self._done.add(key)
