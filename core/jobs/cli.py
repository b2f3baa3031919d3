"""Headless queue commands (``main.py queue add|sweep|list|run``): the studio's queue without a window.

The queue file is the same one the studio uses (``<runs>/queue.json``), so jobs added here
show up in the studio and the other way round; ``run`` drives them to completion with local
worker processes and, with ``--ray ADDRESS``, a Ray cluster for jobs marked ``runner = ray``.
``run`` ends when every job is finished, failed or cancelled, and also, with an error naming the
reason, when nothing runs and the jobs left cannot start in it (the queue is stopped, jobs for a Ray
cluster it was not given, paused jobs): waiting for them would never end.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path

from core.errors import ConfigError
from core.jobs.queue import ACTIVE, JobQueue, JobSpec
from core.paths import PROJECT_ROOT, for_the_worker, path_as_meant

FINAL = ("finished", "failed", "cancelled")
POLL_SECONDS = (0.05, 3600.0)
"""The range ``queue run --poll-seconds`` accepts: faster, the loop takes CPU the jobs need; slower, a
finished job would wait over an hour before the next one starts."""
# Job fields naming a file. The worker runs in the project folder, not where `queue add` ran, so a path is
# stored as the user meant it: absolute, or relative to the project when inside it (as experiments.py keeps
# its FILE_RELATIVE paths, so a job also runs on a Ray node whose checkout lives elsewhere).
PATH_FIELDS = ("prior", "recipe")


def open_queue(runs: str | Path, max_concurrent: int | None = None) -> JobQueue:
    from core.files import make_folder

    root = make_folder(runs)  # a --runs that names a file: one line, not a traceback
    q = JobQueue(root / "queue.json")
    if max_concurrent is not None:
        q.set_max_concurrent(max_concurrent)
    return q


# Option -> JobSpec field, for the options that leave the experiment's (or the job's default) value when omitted.
_OPTION_FIELDS = {"task": "task", "recipe": "recipe", "prior": "prior", "style": "style", "w_prior": "w_prior",
                  "w_task": "w_task", "envs": "num_envs", "iterations": "iterations", "seed": "seed"}


def spec_from_args(a, styles: list[str] | None = None) -> JobSpec:
    """The job the options describe, checked as its worker will check it (ConfigError if not), under
    each of a sweep's ``styles``. Its file paths are stored as meant from the folder the command runs in."""
    from core.jobs.worker import check_job

    given = {f: getattr(a, opt) for opt, f in _OPTION_FIELDS.items() if getattr(a, opt) is not None}
    for f in PATH_FIELDS:
        if given.get(f):
            given[f] = path_as_meant(given[f])
    given.update(runner="ray" if a.on_ray else "local", cpus=a.cpus, gpus=a.gpus)
    if a.experiment:
        from core.jobs.experiments import spec_from_experiment

        spec = spec_from_experiment(a.experiment, **given)
        # The file's own paths, made absolute for the check: its recipe is absolute or relative to the
        # project already (experiments.FILE_RELATIVE); its prior is taken as `train --config` takes it.
        own = {}
        if spec.recipe and "recipe" not in given and not Path(spec.recipe).is_absolute():
            own["recipe"] = str(PROJECT_ROOT / spec.recipe)
        if spec.prior and "prior" not in given:
            own["prior"] = path_as_meant(spec.prior)
        spec = replace(spec, **own)
    elif "task" not in given:
        raise ConfigError("queue add/sweep: give --task, or --experiment with a config that names one")
    else:
        spec = JobSpec(**given)
    check_job(spec, styles)  # with absolute paths: this process's folder need not be the worker's
    return replace(spec, **{f: for_the_worker(getattr(spec, f)) for f in PATH_FIELDS if getattr(spec, f)})


def add_cmd(a) -> int:
    q = open_queue(a.runs)
    job = q.add(spec_from_args(a))
    print(f"queued {job.name} ({job.spec.runner}) in {q.path}")
    return 0


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def sweep_cmd(a) -> int:
    styles = list(dict.fromkeys(s for s in a.styles if s))  # a style or seed given twice makes one job
    seeds = list(dict.fromkeys(a.seeds))
    q = open_queue(a.runs)
    spec = spec_from_args(a, styles)
    jobs = q.add_sweep(spec, styles, seeds)
    what = _count(len(seeds) or 1, "seed")
    if styles:
        what = f"{_count(len(styles), 'style')} x {what}"
    elif spec.style:
        what = f"style {spec.style!r}, {what}"
    print(f"queued {_count(len(jobs), 'job')} ({what}) in {q.path}")
    return 0


def list_cmd(a) -> int:
    q = open_queue(a.runs)
    if not q.jobs:
        print(f"{q.path}: no jobs")
    for j in q.jobs:
        print(f"{j.id:>10}  {j.status:<9} {j.spec.runner:<5} {j.name}  {j.message or ''}".rstrip())
    return 0


def check_run_options(a) -> None:
    """Refuse (ConfigError) ``queue run`` options the loop cannot use, before the queue is touched."""
    lo, hi = POLL_SECONDS
    p = a.poll_seconds
    if not (isinstance(p, (int, float)) and math.isfinite(p) and lo <= p <= hi):
        raise ConfigError(f"queue run --poll-seconds must be the seconds between looks at the jobs, "
                          f"from {lo:g} to {hi:g}, got {p:g}")
    if a.max_concurrent is not None and a.max_concurrent < 1:
        raise ConfigError(f"queue run --max-concurrent must be how many local jobs run at once (an integer >= 1), "
                          f"got {a.max_concurrent}")


def _plural_be(n: int, what: str) -> str:
    return f"{_count(n, what)} {'is' if n == 1 else 'are'}"


def stalled(q: JobQueue, kinds: tuple[str, ...]) -> str:
    """Why waiting for the jobs left would never end ('' when it would): no job runs, and every job left is
    one this command cannot start or resume. ``kinds``: the runners it has."""
    running = q.with_status("running")
    if any(j.runner in kinds for j in running):
        return ""  # they end, and free slots for the queued ones
    watched_elsewhere = [j for j in running if j.runner not in kinds]  # a Ray job this command never polls
    queued, paused = q.with_status("queued"), q.with_status("paused")
    elsewhere = [j for j in queued if j.runner not in kinds]
    why = []
    if watched_elsewhere:
        why.append(f"{_plural_be(len(watched_elsewhere), 'job')} running on a Ray cluster, which this command "
                   f"does not watch without --ray; run `queue run --ray ADDRESS` to follow "
                   f"{'it' if len(watched_elsewhere) == 1 else 'them'}")
    if queued and not q.running_allowed:
        n = len(queued)
        why.append(f"{_count(n, 'queued job')} wait{'s' if n == 1 else ''} while the queue is stopped "
                   f"(\"running_allowed\": false in {q.path}, the studio's \"Run queue\" switch); tick \"Run queue\" "
                   f"in the studio, or set \"running_allowed\" to true in that file, then run `queue run` again")
    elif elsewhere:
        why.append(f"{_plural_be(len(elsewhere), 'queued job')} for a Ray cluster; run `queue run --ray ADDRESS` "
                   f"to run {'it' if len(elsewhere) == 1 else 'them'}")
    if paused:
        why.append(f"{_plural_be(len(paused), 'job')} paused ({', '.join(j.name for j in paused)}); resume "
                   f"{'it' if len(paused) == 1 else 'them'} in the studio (`queue run` does not resume jobs)")
    explained = len(watched_elsewhere) + len(paused) + (len(queued) if not q.running_allowed else len(elsewhere))
    left = sum(j.status not in FINAL for j in q.jobs)
    return "; ".join(why) if why and explained == left else ""


def run_cmd(a) -> int:
    from core.jobs.runners import make_runner

    check_run_options(a)
    q = open_queue(a.runs)
    if not q.runs_here():  # the studio (or another `queue run`) starts and watches these jobs; nothing is changed
        raise ConfigError(f"queue run: {q.runs_elsewhere()} runs the jobs of {q.path}; jobs added with `queue add` "
                          f"start there. Quit it to run them here")
    if a.max_concurrent is not None:
        q.set_max_concurrent(a.max_concurrent)
    # absolute: the workers run in the project folder, and a run folder given relative to this one would
    # be another folder there
    runner = make_runner(q, q.path.parent.absolute(), ray_address=a.ray)
    kinds = tuple(getattr(runner, "runners", None) or (runner.RUNNER,))
    if a.ray:
        runner.connect()  # fails within a bounded time with a clear message
    if not q.running_allowed and q.with_status("queued") and q.with_status(*ACTIVE):
        print(f"note: the queue is stopped (\"running_allowed\": false in {q.path}): watching the jobs that run; "
              f"the queued ones will not start", file=sys.stderr, flush=True)
    why = ""
    try:
        while True:
            runner.poll()
            if all(j.status in FINAL for j in q.jobs):
                break
            why = stalled(q, kinds)
            if why:
                break
            time.sleep(a.poll_seconds)
    except KeyboardInterrupt:
        print("stopped watching; running jobs go on and are picked up by the next `queue run` or the studio")
        return 130
    finally:
        runner.shutdown()
    counts = {s: sum(j.status == s for j in q.jobs) for s in FINAL}
    print(", ".join(f"{n} {s}" for s, n in counts.items()))
    if why:
        raise ConfigError(f"queue run: nothing runs, and the jobs left cannot start here: {why}")
    return 0 if counts["failed"] == 0 else 1
