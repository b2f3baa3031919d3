"""Headless queue commands (``main.py queue add|sweep|list|run``): the studio's queue without a window.

The queue file is the same one the studio uses (``<runs>/queue.json``), so jobs added here
show up in the studio and the other way round; ``run`` drives them to completion with local
worker processes and, with ``--ray ADDRESS``, a Ray cluster for jobs marked ``runner = ray``.
"""
from __future__ import annotations

import time
from pathlib import Path

from core.errors import ConfigError
from core.jobs.queue import JobQueue, JobSpec

FINAL = ("finished", "failed", "cancelled")


def open_queue(runs: str | Path, max_concurrent: int | None = None) -> JobQueue:
    root = Path(runs)
    root.mkdir(parents=True, exist_ok=True)
    q = JobQueue(root / "queue.json")
    if max_concurrent:
        q.set_max_concurrent(max_concurrent)
    return q


# Option -> JobSpec field, for the options that leave the experiment's (or the job's default) value when omitted.
_OPTION_FIELDS = {"task": "task", "recipe": "recipe", "prior": "prior", "style": "style", "w_prior": "w_prior",
                  "w_task": "w_task", "envs": "num_envs", "iterations": "iterations", "seed": "seed"}


def spec_from_args(a, styles: list[str] | None = None) -> JobSpec:
    """The job the options describe, checked as its worker will check it (ConfigError if not), under
    each of a sweep's ``styles``."""
    from core.jobs.worker import check_job

    given = {f: getattr(a, opt) for opt, f in _OPTION_FIELDS.items() if getattr(a, opt) is not None}
    given.update(runner="ray" if a.on_ray else "local", cpus=a.cpus, gpus=a.gpus)
    if a.experiment:
        from core.jobs.experiments import spec_from_experiment

        spec = spec_from_experiment(a.experiment, **given)
    elif "task" not in given:
        raise ConfigError("queue add/sweep: give --task, or --experiment with a config that names one")
    else:
        spec = JobSpec(**given)
    check_job(spec, styles)
    return spec


def add_cmd(a) -> int:
    q = open_queue(a.runs)
    job = q.add(spec_from_args(a))
    print(f"queued {job.name} ({job.spec.runner}) in {q.path}")
    return 0


def sweep_cmd(a) -> int:
    q = open_queue(a.runs)
    jobs = q.add_sweep(spec_from_args(a, a.styles), a.styles, a.seeds)
    print(f"queued {len(jobs)} jobs ({len(a.styles)} styles x {len(a.seeds)} seeds) in {q.path}")
    return 0


def list_cmd(a) -> int:
    q = open_queue(a.runs)
    if not q.jobs:
        print(f"{q.path}: no jobs")
    for j in q.jobs:
        print(f"{j.id:>10}  {j.status:<9} {j.spec.runner:<5} {j.name}  {j.message or ''}".rstrip())
    return 0


def run_cmd(a) -> int:
    from core.jobs.runners import make_runner

    q = open_queue(a.runs, a.max_concurrent)
    runner = make_runner(q, a.runs, ray_address=a.ray)
    if a.ray:
        runner.connect()  # fails within a bounded time with a clear message
    try:
        while any(j.status not in FINAL for j in q.jobs):
            runner.poll()
            time.sleep(a.poll_seconds)
        runner.poll()
    except KeyboardInterrupt:
        print("stopped watching; running jobs go on and are picked up by the next `queue run` or the studio")
        return 130
    finally:
        runner.shutdown()
    counts = {s: sum(j.status == s for j in q.jobs) for s in FINAL}
    print(", ".join(f"{n} {s}" for s, n in counts.items()))
    return 0 if counts["failed"] == 0 else 1
