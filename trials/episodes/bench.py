"""The paper's simulation benchmark: objects x methods x episodes in the twin, on an engine:
``local`` (worker processes on this machine, the default) or ``ray`` (Ray tasks, one CPU each,
on this machine or a cluster). The parent alone writes the log, so records never interleave and
none is logged twice. A job is one (object, episode) for every method still to run there,
sharing the episode's capture.

An episode that raises becomes a record with outcome ``error`` and its reason; the bench goes
on, the summary counts errors apart, and ``--resume`` runs them again. A job whose worker dies
is retried on Ray; on the local engine its episodes that did not report become error records."""

from __future__ import annotations

import multiprocessing
import queue
import tempfile
import traceback
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

from dagrd.policies import ABLATION, MAIN_METHODS, POLICIES
from sim_twin.objects import OBJECT_NAMES

from trials.results.log import EpisodeLog, episode_key
from trials.results.record import EpisodeRecord
from trials.episodes.spec import TrialSpec, validate
from trials.episodes.trial import Progress
from trials.episodes.twin_world import run_twin_episode as run_episode
from drivers.errors import InputError

ENGINES = ("local", "ray")


def parse_list(value: str, known, option: str, groups: dict[str, tuple[str, ...]] | None = None) -> list[str]:
    """A comma-separated list of known names and of ``groups``, each a list of them ("all" is
    every known name unless a group says otherwise), in order, each name once."""
    groups = {"all": tuple(known), **(groups or {})}
    items = [v.strip() for v in value.split(",") if v.strip()]
    bad = [v for v in items if v not in known and v not in groups]
    if bad or not items:
        raise InputError(f"{option}: unknown {', '.join(bad) or 'empty list'}; choose from "
                         f"{', '.join(groups)}, {', '.join(known)}")
    return list(dict.fromkeys(n for v in items for n in groups.get(v, (v,))))


def error_record(spec: TrialSpec, episode: int, reason: str, trace: str | None = None) -> dict:
    """An episode that could not be run to its end by the software (not a failed grasp)."""
    return EpisodeRecord.failed(spec.method, spec.object, episode, spec.seed, reason, trace).to_dict()


def _episode(spec: TrialSpec, episode: int, mem_dir: Path, captures: dict) -> dict:
    try:
        return run_episode(spec, episode, mem_dir, captures=captures)
    except Exception as e:  # the bench goes on; the record says why (Ctrl-C is not caught)
        return error_record(spec, episode, f"{type(e).__name__}: {e}",
                            "".join(traceback.format_exception(e)[-6:]))


def _job(args, emit) -> int:
    """One episode of one object for several methods, sharing its capture; each record goes to
    ``emit`` as soon as its episode ends, so a killed job loses only the episode it was running."""
    from threadpoolctl import threadpool_limits

    specs, episode, mem_dir = args
    captures: dict = {}
    with threadpool_limits(1):  # the workers fill the cores; BLAS threads beside them halve the speed
        for spec in specs:
            emit(_episode(spec, episode, mem_dir, captures))
    return len(specs)


_records = None  # a local worker's queue to the parent


def _init_worker(records) -> None:
    global _records
    _records = records


def _local_job(args) -> int:
    return _job(args, _records.put)


def _ray_job(specs, episode) -> tuple[list[dict], dict[str, bytes]]:
    """A job on a Ray worker, wherever it runs: its records, and the files it wrote (memory,
    belief trace) as bytes for the parent to write beside the log."""
    recs: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="dagrd-job-") as tmp:
        root = Path(tmp)
        _job((specs, episode, root / "memory"), recs.append)
        files = {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}
    return recs, files


def _run_local(jobs, workers: int, finished) -> None:
    if workers <= 1:
        for j in jobs:
            _job(j, finished)
        return
    records = multiprocessing.get_context().Queue()
    expected = {i: {(s.object, s.method, j[1]) for s in j[0]} for i, j in enumerate(jobs)}
    got: set = set()
    with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(records,)) as pool:
        futures = {pool.submit(_local_job, j): i for i, j in enumerate(jobs)}
        pending = dict(futures)
        while pending:
            try:
                rec = records.get(timeout=0.5)
            except queue.Empty:
                rec = None
            if rec is not None:
                got.add(episode_key(rec))
                finished(rec)
                continue
            for f, i in list(pending.items()):  # a job that ended without sending all its records
                if not f.done():
                    continue
                missing = expected[i] - got
                if missing and f.exception() is None:
                    continue  # its last records are still in the queue's pipe
                del pending[f]
                reason = f"worker process died: {type(f.exception()).__name__}: {f.exception()}"
                for spec in jobs[i][0]:
                    key = (spec.object, spec.method, jobs[i][1])
                    if key in missing:
                        got.add(key)
                        finished(error_record(spec, jobs[i][1], reason))


def _run_ray(jobs, workers: int, address: str | None, out: Path, finished, echo) -> None:
    try:
        import ray
    except ImportError:
        raise InputError("--engine ray: Ray is not installed (pip install 'dagrd[ray]')") from None
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            # Ray runs its workers at nice 15 by default: behind any other busy process they starve
            # (the Ray test beside three busy loops: 216 s, and 33 s at nice 0); the local engine's
            # workers run at the bench's own priority, and so do these.
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     _system_config={"worker_niceness": 0})
    try:
        cpus = int(ray.cluster_resources().get("CPU", 0))
        echo(f"ray: {cpus} CPUs in the cluster{f' at {address}' if address else ' (a local instance)'}")
        task = ray.remote(num_cpus=1, max_retries=3, retry_exceptions=False)(_ray_job)
        refs = {task.remote(specs, episode): (specs, episode) for specs, episode, _ in jobs}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for ref in done:
                specs, episode = refs[ref]
                try:
                    recs, files = ray.get(ref)
                except Exception as e:  # lost more often than it may be retried
                    recs, files = [error_record(s, episode, f"ray task failed: {type(e).__name__}: {e}")
                                   for s in specs], {}
                for rel, data in files.items():
                    p = out / rel
                    p.parent.mkdir(parents=True, exist_ok=True)
                    p.write_bytes(data)
                for rec in recs:
                    finished(rec)
    finally:
        if started:
            ray.shutdown()


def run_bench(objects: list[str], methods: list[str], episodes: int, seed: int, workers: int, out: Path, *,
              resume: bool = False, base: TrialSpec | None = None, progress: bool = True, echo=None,
              meshes: dict[str, str] | None = None, echo_line=None, engine: str = "local",
              address: str | None = None) -> list[dict]:
    """``meshes``: object name -> mesh file, for objects built from meshes (the lab set);
    ``echo(rec)`` sees each record as it is logged, ``echo_line`` the lines to print;
    ``engine``: local or ray (``address``: a Ray cluster's, or auto; none starts a local one)."""
    if engine not in ENGINES:
        raise InputError(f"--engine: {engine!r} is not one of {', '.join(ENGINES)}")
    if address and engine != "ray":
        raise InputError("--address: only --engine ray runs on a cluster")
    say = echo_line or print
    base = base or TrialSpec(object=objects[0], method=methods[0], episodes=episodes, seed=seed)
    meshes = meshes or {}
    specs = [replace(base, object=o, method=m, episodes=episodes, seed=seed, mesh=meshes.get(o))
             for o in objects for m in methods]
    for s in specs:
        validate(s)
    run = {"kind": "bench", "objects": objects, "methods": methods, "seed": seed,
           **{k: v for k, v in base.run_key().items() if k not in ("object", "method", "seed")}}
    log = EpisodeLog(out, run, resume)
    mem_dir = out / "memory"
    done = log.done()
    jobs = []
    for k in range(episodes):
        for o in objects:
            todo = [s for s in specs if s.object == o and (s.object, s.method, k) not in done]
            if todo:
                jobs.append((todo, k, mem_dir))
    left = sum(len(j[0]) for j in jobs)
    if resume:
        say(log.resume_line([(s.object, s.method, j[1]) for j in jobs for s in j[0]]))
    bar = Progress(len(specs) * episodes, len(specs) * episodes - left) if progress else None
    logged: set = set()

    def finished(rec: dict) -> None:
        key = episode_key(rec)
        if key in logged:  # a retried job's second report of an episode (never logged twice)
            return
        logged.add(key)
        log.append(rec)
        if bar:
            bar.update(rec)
        if echo:
            echo(rec)

    try:
        if engine == "ray":
            _run_ray(jobs, workers, address, out, finished, say)
        else:
            _run_local(jobs, workers, finished)
    finally:
        if bar:
            bar.close()
    return log.records


KNOWN_OBJECTS, KNOWN_METHODS = OBJECT_NAMES, tuple(POLICIES)
METHOD_GROUPS = {"all": MAIN_METHODS, "ablation": ABLATION}
