"""The paper's simulation benchmark: objects x methods x episodes in the twin, on worker
processes; the parent alone writes the log, so records never interleave. A job is one
(object, episode) for every method still to run there, sharing the episode's capture."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

from dagrd.policies import POLICIES
from sim_twin.objects import OBJECT_NAMES

from .protocol import EpisodeLog, Progress, TrialSpec, run_episode, validate


def parse_list(value: str, known, option: str) -> list[str]:
    if value == "all":
        return list(known)
    items = [v.strip() for v in value.split(",") if v.strip()]
    bad = [v for v in items if v not in known]
    if bad or not items:
        raise ValueError(f"{option}: unknown {', '.join(bad) or 'empty list'}; choose from all, {', '.join(known)}")
    return items


def _init_worker() -> None:
    """One BLAS thread per worker: the workers already fill the cores, and OpenBLAS's own
    threads spinning beside them made every episode about twice as slow on two cores."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def _job(args) -> list[dict]:
    """One episode of one object for several methods, sharing its capture."""
    specs, episode, mem_dir = args
    captures: dict = {}
    return [run_episode(spec, episode, mem_dir, captures=captures) for spec in specs]


def run_bench(objects: list[str], methods: list[str], episodes: int, seed: int, workers: int, out: Path, *,
              resume: bool = False, base: TrialSpec | None = None, progress: bool = True, echo=None) -> list[dict]:
    base = base or TrialSpec(object=objects[0], method=methods[0], episodes=episodes, seed=seed)
    specs = [replace(base, object=o, method=m, episodes=episodes, seed=seed) for o in objects for m in methods]
    for s in specs:
        validate(s)
    run = {"kind": "bench", "objects": objects, "methods": methods, "seed": seed,
           **{k: v for k, v in base.run_key().items() if k not in ("object", "method", "seed")}}
    log = EpisodeLog(out, run, resume)
    mem_dir = out / "memory"
    mem_dir.mkdir(exist_ok=True)
    done = log.done()
    jobs = []
    for k in range(episodes):
        for o in objects:
            todo = [s for s in specs if s.object == o and (s.object, s.method, k) not in done]
            if todo:
                jobs.append((todo, k, mem_dir))
    left = sum(len(j[0]) for j in jobs)
    bar = Progress(len(specs) * episodes, len(specs) * episodes - left) if progress else None

    def finished(records: list[dict]) -> None:
        for rec in records:
            log.append(rec)
            bar and bar.update(rec)
            echo and echo(rec)

    if workers <= 1:
        for j in jobs:
            finished(_job(j))
    else:
        with ProcessPoolExecutor(workers, initializer=_init_worker) as pool:
            for fut in as_completed([pool.submit(_job, j) for j in jobs]):
                finished(fut.result())
    if bar:
        bar.close()
    return log.records


KNOWN_OBJECTS, KNOWN_METHODS = OBJECT_NAMES, tuple(POLICIES)
