"""The paper's simulation benchmark: objects x methods x episodes in the twin, on worker
processes; the parent alone writes the log, so records never interleave. A job is one
(object, episode) for every method still to run there, sharing the episode's capture; its
records reach the parent one by one as their episodes end."""

from __future__ import annotations

import multiprocessing
import queue
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

from dagrd.policies import ABLATION, MAIN_METHODS, POLICIES
from sim_twin.objects import OBJECT_NAMES

from .episode_log import EpisodeLog
from .protocol import Progress, TrialSpec, run_episode, validate


def parse_list(value: str, known, option: str, groups: dict[str, tuple[str, ...]] | None = None) -> list[str]:
    """A comma-separated list of known names; ``groups`` name lists of them ("all" is every
    known name unless a group says otherwise)."""
    groups = {"all": tuple(known), **(groups or {})}
    if value in groups:
        return list(groups[value])
    items = [v.strip() for v in value.split(",") if v.strip()]
    bad = [v for v in items if v not in known]
    if bad or not items:
        raise ValueError(f"{option}: unknown {', '.join(bad) or 'empty list'}; choose from "
                         f"{', '.join(groups)}, {', '.join(known)}")
    return items


_records = None  # a worker's queue to the parent


def _init_worker(records) -> None:
    """One BLAS thread per worker: the workers already fill the cores, and OpenBLAS's own
    threads spinning beside them made every episode about twice as slow on two cores."""
    global _records
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    _records = records


def _job(args, emit=None) -> int:
    """One episode of one object for several methods, sharing its capture. Each record goes
    to the parent (``emit``, or the worker's queue) as soon as its episode ends, so a killed
    job loses only the episode it was running."""
    specs, episode, mem_dir = args
    emit = emit or _records.put
    captures: dict = {}
    for spec in specs:
        emit(run_episode(spec, episode, mem_dir, captures=captures))
    return len(specs)


def run_bench(objects: list[str], methods: list[str], episodes: int, seed: int, workers: int, out: Path, *,
              resume: bool = False, base: TrialSpec | None = None, progress: bool = True, echo=None,
              meshes: dict[str, str] | None = None, echo_line=None) -> list[dict]:
    """``meshes``: object name -> mesh file, for objects built from meshes (the lab set);
    ``echo(rec)`` sees each record as it is logged, ``echo_line`` the lines to print (--resume's)."""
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
        (echo_line or print)(log.resume_line([(s.object, s.method, k) for j in jobs for s in j[0] for k in (j[1],)]))
    bar = Progress(len(specs) * episodes, len(specs) * episodes - left) if progress else None

    def finished(rec: dict) -> None:
        log.append(rec)
        bar and bar.update(rec)
        echo and echo(rec)

    if workers <= 1:
        for j in jobs:
            _job(j, emit=finished)
    else:
        records = multiprocessing.get_context().Queue()
        with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(records,)) as pool:
            futures = [pool.submit(_job, j) for j in jobs]
            for _ in range(left):
                while True:
                    try:
                        finished(records.get(timeout=1.0))
                        break
                    except queue.Empty:
                        for f in futures:  # a failed job says why instead of leaving us waiting
                            if f.done() and f.exception() is not None:
                                raise f.exception()
    if bar:
        bar.close()
    return log.records


KNOWN_OBJECTS, KNOWN_METHODS = OBJECT_NAMES, tuple(POLICIES)
METHOD_GROUPS = {"all": MAIN_METHODS, "ablation": ABLATION}
