"""The training queue: jobs and sweeps, their states, persisted as one JSON file.

Architecture: ``JobQueue`` is a Qt-free evented model. It holds ``Job`` records (a frozen
``JobSpec`` plus mutable status fields), changes them only through its methods, saves itself
atomically (``core.files``) after every change, and tells listeners (plain callables taking the
job id, or None for "many changed") so a Qt panel can redraw. A change whose save fails (a
full disk) is undone in memory before the ``SaveError`` reaches the caller, so the queue in
memory is always the queue in the file. It never starts a process: a
runner (``core.jobs.local_runner``) reads ``next_to_start()``, launches workers, and reports
back through ``mark_*``. So the same queue file serves the studio, a script, or a later
session: a job that was running when the app quit is found again on load.

Each job names its runner (``JobSpec.runner``: "local" worker processes, or "ray" for a Ray
cluster, ``core.jobs.ray_runner``); every runner starts and watches only its own jobs, and a
job's ``runner_id`` (the Ray actor's name) is saved so a later session finds the job again.

Several processes share one queue file (the studio, ``queue run``, ``queue add`` from a shell).
Every edit is made under a lock file beside it (``queue.json.lock``), against the file as it is
then: what another process saved meanwhile is read back first, so no process saves over another's
change, and ``refresh()`` picks such changes up for a view. Only one process at a time starts and
finishes the jobs (``runs_here``: it holds ``queue.json.runner``, released when it exits); the
others show and edit the queue, and a cancel they ask for is carried out by that process.

Status lifecycle::

    queued -> running <-> paused -> finished | failed | cancelled
       ^__________________ retry ______________|________|
"""
from __future__ import annotations

import functools
import json
import math
import os
import time
import uuid
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable

from core.errors import ConfigError, DataError, SMPError
from core.files import SaveError, atomic_write_text, sweep_stale_temps
from core.jobs.queue_sharing import FileTurn, RunnerClaim
from core.values import is_int

FORMAT = "smp-queue"
VERSION = 2  # 2: a job's cancel_requested
LOCK_WAIT_S = 10.0  # how long an edit waits for another process's turn at the file before it gives up
STATUSES = ("queued", "running", "paused", "finished", "failed", "cancelled")
ACTIVE = ("running", "paused")
DONE = ("finished", "failed", "cancelled")
DEFAULT_ENTRY = "core.rl.trainer:train"
RUNNERS = ("local", "ray")
# Trainer config keys a job sets from its own fields (core/jobs/worker.py trainer_config), by field.
OWN_TRAINER_KEYS = {"out": "the run folder", "name": "title", "task": "task", "prior": "prior",
                    "recipe": "recipe", "style": "style", "prior_weight": "w_prior", "task_weight": "w_task",
                    "num_envs": "num_envs", "iterations": "iterations", "seed": "seed",
                    "torch_threads": "torch_threads"}


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _shown(v, limit: int = 80) -> str:
    """A value read from the queue file, as JSON writes it (null, "abc"), cut short."""
    text = json.dumps(v, default=str)
    return text if len(text) <= limit else text[:limit] + "..."


def _is_time(v) -> bool:
    return _is_number(v) and math.isfinite(v)


Rule = tuple[Callable[[object], bool], str]
# JobSpec field -> (test, what it must be). Every spec made is checked, one read back from a queue file
# included; the submit-time rules (a seed >= 0, ...) are ``check_submittable``'s.
SPEC_RULES: dict[str, Rule] = {
    **{k: (lambda v: isinstance(v, str), "a string") for k in ("task", "recipe", "prior", "style", "title")},
    **{k: (lambda v: _is_number(v) and v >= 0, "a number >= 0") for k in ("w_prior", "w_task", "cpus", "gpus")},
    **{k: (lambda v: is_int(v) and v >= 1, "a positive integer") for k in ("num_envs", "iterations",
                                                                              "torch_threads")},
    "seed": (is_int, "an integer"),
    "extra": (lambda v: isinstance(v, dict), "a table of trainer config keys"),
    "entry": (lambda v: isinstance(v, str) and ":" in v, "'module:function'"),
    "runner": (lambda v: isinstance(v, str) and v in RUNNERS, f"one of {RUNNERS}"),
}
# Job field (besides its spec) -> (test, what it must be), for a job read from a queue file.
JOB_RULES: dict[str, Rule] = {
    "id": (lambda v: isinstance(v, str) and v != "", "a non-empty string"),
    "status": (lambda v: isinstance(v, str) and v in STATUSES, f"one of {STATUSES}"),
    "run_dir": (lambda v: isinstance(v, str), "a string (the job's run folder, or empty)"),
    # never 0 or negative: os.kill(0, ...) and os.kill(-n, ...) signal whole process groups
    "pid": (lambda v: v is None or (is_int(v) and 0 < v < 2**31), "a process id (an integer from 1 to 2**31 - 1) "
            "or null"),
    "attempts": (lambda v: is_int(v) and v >= 0, "an integer >= 0"),
    "message": (lambda v: isinstance(v, str), "a string"),
    "created": (_is_time, "a time in seconds (a number)"),
    "started": (lambda v: v is None or _is_time(v), "a time in seconds (a number) or null"),
    "ended": (lambda v: v is None or _is_time(v), "a time in seconds (a number) or null"),
    "sweep": (lambda v: isinstance(v, str), "a string"),
    "runner_id": (lambda v: isinstance(v, str), "a string"),
    "cancel_requested": (lambda v: isinstance(v, bool), "true or false"),
}
JOB_REQUIRED = ("id", "spec", "status")
QUEUE_KEYS = ("format", "version", "max_concurrent", "running_allowed", "jobs")


@dataclass(frozen=True)
class JobSpec:
    """What to train; the worker turns it into the trainer's config."""

    task: str = "locomotion"
    """Task name (core.tasks registry)."""
    recipe: str = ""
    """Recipe JSON (the prior and its composition); empty: task reward only unless ``prior`` is set."""
    prior: str = ""
    """A prior checkpoint, used when no recipe is given."""
    style: str = ""
    """Style for a prior without recipe (sweeps set this)."""
    w_prior: float = 0.5
    """Weight of the SMP reward in r = w_prior * r_smp + w_task * r_task."""
    w_task: float = 0.5
    """Weight of the task reward."""
    num_envs: int = 64
    """Parallel simulated envs."""
    iterations: int = 100
    """PPO iterations."""
    seed: int = 0
    """Random seed."""
    torch_threads: int = 1
    """Torch intra-op threads of the worker (set explicitly, never inherited)."""
    extra: dict = field(default_factory=dict)
    """More trainer config keys, passed through as given."""
    entry: str = DEFAULT_ENTRY
    """``module:function`` the worker calls as ``function(config, callback)``."""
    runner: str = "local"
    """Where the job runs: "local" (a worker process here) or "ray" (a Ray cluster)."""
    cpus: float = 0.0
    """CPUs the Ray runner reserves for the job; 0: ``torch_threads``. The local runner ignores it."""
    gpus: float = 0.0
    """GPUs the Ray runner reserves for the job (may be fractional). The local runner ignores it."""
    title: str = ""
    """What the job is, at the head of its label instead of the task (an experiment's name)."""

    def __post_init__(self) -> None:
        for k in self.__dataclass_fields__:
            ok, expected = SPEC_RULES[k]
            v = getattr(self, k)
            if not ok(v):
                raise ConfigError(f"job {k} must be {expected}, got {v!r}")

    def check_submittable(self) -> None:
        """Rules for a job being queued now. Not applied when a queue file is read, so jobs a file
        already holds (finished ones included) load as they were accepted."""
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"job seed must be an integer >= 0, got {self.seed!r}")
        owned = sorted(set(self.extra) & set(OWN_TRAINER_KEYS))
        if owned:  # applied last, they would quietly override the job (a sweep's seeds, its styles)
            raise ConfigError(f"job extra sets {owned}, which the job's own fields set "
                              f"({', '.join(OWN_TRAINER_KEYS[k] for k in owned)}); set those instead")

    @property
    def cpus_needed(self) -> float:
        """The CPUs to reserve: ``cpus``, or ``torch_threads`` when ``cpus`` is 0."""
        return float(self.cpus) if self.cpus > 0 else float(self.torch_threads)

    def label(self) -> str:
        bits = [self.title or self.task]
        if self.style:
            bits.append(self.style)
        elif self.recipe:
            bits.append(Path(self.recipe).stem)
        bits.append(f"s{self.seed}")
        return "-".join(bits)

    @classmethod
    def from_dict(cls, d: dict) -> "JobSpec":
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown job field(s) {sorted(unknown)}; known: {sorted(known)}")
        return cls(**d)


@dataclass
class Job:
    id: str
    spec: JobSpec
    status: str = "queued"
    run_dir: str = ""
    pid: int | None = None
    attempts: int = 0
    message: str = ""
    created: float = field(default_factory=time.time)
    started: float | None = None
    ended: float | None = None
    sweep: str = ""
    runner_id: str = ""
    """The runner's handle on the job, kept across sessions (Ray: the detached actor's name)."""
    cancel_requested: bool = False
    """Cancelled from a process that does not run the queue: the one that does stops it at its next poll."""

    @property
    def name(self) -> str:
        return self.spec.label()

    @property
    def runner(self) -> str:
        return self.spec.runner

    def to_dict(self) -> dict:
        d = asdict(self)
        d["spec"] = asdict(self.spec)
        return d


Listener = Callable[[str | None], None]


class JobGone(SMPError, KeyError):
    """A job that is not (or no longer) in the queue: removed here, or by another process meanwhile."""

    def __str__(self) -> str:  # KeyError's would quote the message
        return str(self.args[0]) if self.args else ""


class JobStateError(SMPError, RuntimeError):
    """A job that another process moved on meanwhile (cancelled, started) when this one acted on it."""


def _synced(method):
    """An edit made against the queue file as it is now: under its lock, after reading back what another
    process saved meanwhile (the listeners hear of that too)."""
    @functools.wraps(method)
    def edit(self, *args, **kwargs):
        with self._held():
            merged = self._sync()
            try:
                return method(self, *args, **kwargs)
            finally:
                if merged:
                    self._notify(None)
    return edit


class JobQueue:
    """Ordered jobs with a concurrency limit; saved to ``path`` after every change (if a path is given)."""

    def __init__(self, path: str | Path | None = None, max_concurrent: int = 1):
        self.path = Path(path) if path is not None else None
        self.jobs: list[Job] = []
        self.max_concurrent = max(1, int(max_concurrent))
        self.running_allowed = True  # the queue's global start/stop switch
        self._listeners: list[Listener] = []
        self._seen = None  # the file's (inode, mtime, size) when this process last read or wrote it
        self._pending: list[str | None] = []  # listener calls waiting for the lock to be released
        self._turn = FileTurn(self.lock_path if self.path is not None else None, on_end=self._flush_notes)
        self._claim = RunnerClaim(self.claim_path if self.path is not None else None)
        if self.path is not None:
            sweep_stale_temps(self.path.parent)  # a save killed mid-write (kill -9) left its temp here
            if self.path.exists():
                self._load()

    # --- events -------------------------------------------------------------------------
    def subscribe(self, fn: Listener) -> None:
        self._listeners.append(fn)

    def unsubscribe(self, fn: Listener) -> None:
        if fn in self._listeners:
            self._listeners.remove(fn)

    def _notify(self, job_id: str | None) -> None:
        """Tell the listeners, once this process's turn at the file is over (a slow view never holds
        the lock other processes wait on)."""
        if self._turn.depth:
            if job_id not in self._pending:
                self._pending.append(job_id)
            return
        for fn in list(self._listeners):
            fn(job_id)

    def _flush_notes(self) -> None:
        pending, self._pending = self._pending, []
        for job_id in ([None] if None in pending else pending):
            self._notify(job_id)

    # --- sharing the file with other processes ---------------------------------------------
    @property
    def lock_path(self) -> Path:
        return self.path.with_name(self.path.name + ".lock")

    @property
    def claim_path(self) -> Path:
        return self.path.with_name(self.path.name + ".runner")

    def _held(self):
        """This process's turn at the queue file (reentrant; ``queue_sharing.FileTurn``). Waits at most
        LOCK_WAIT_S for another process's edit (they take milliseconds): a process stopped mid-edit is a
        ``SaveError``, not a hang."""
        return self._turn.held(LOCK_WAIT_S, self.path)

    def _signature(self):
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return None
        return (st.st_ino, st.st_mtime_ns, st.st_size)

    def _sync(self) -> bool:
        """Read back the file if another process saved it since this one last did; True if it had."""
        if self.path is None:
            return False
        sig = self._signature()
        if sig is None or sig == self._seen:
            return False
        jobs, self.max_concurrent, self.running_allowed = self._read()
        mine = {j.id: j for j in self.jobs}
        merged = []
        for j in jobs:  # in place: runners and views hold these objects
            kept = mine.get(j.id)
            if kept is not None:
                kept.__dict__.update(vars(j))
                j = kept
            merged.append(j)
        self.jobs[:] = merged
        self._seen = sig
        return True

    def refresh(self) -> bool:
        """Pick up what another process saved (a job added from a shell, a status the running process
        set); the listeners hear of it. True if there was anything."""
        if self.path is None or self._signature() == self._seen:
            return False
        with self._held():
            merged = self._sync()
        if merged:
            self._notify(None)
        return merged

    def runs_here(self) -> bool:
        """Whether this process starts and finishes the queue's jobs. One process per queue file does:
        the first runner to ask holds the claim (``queue_sharing.RunnerClaim``) until it shuts down
        (``release_runs``) or exits, and the next to ask then takes over (adopting the running workers
        by their process ids)."""
        return self._claim.take()

    def runs_elsewhere(self) -> str:
        """Which process runs the queue's jobs when this one does not (for a message), else ""."""
        return self._claim.holder()

    def release_runs(self) -> None:
        """Stop running the queue's jobs here (a runner shutting down): another process may take over."""
        self._claim.release()

    @contextmanager
    def _change(self, job_id: str | None, what: str):
        """Make a change in memory, save it, then tell the listeners. If the save fails, the
        change is undone first, so memory and file never disagree; the ``SaveError`` says what."""
        before = (list(self.jobs), [dict(vars(j)) for j in self.jobs], self.max_concurrent, self.running_allowed)
        try:
            yield
            self.save()
        except BaseException as exc:
            jobs, fields, self.max_concurrent, self.running_allowed = before
            self.jobs[:] = jobs
            for job, d in zip(jobs, fields):  # in place: runners and views hold these objects
                job.__dict__.clear()
                job.__dict__.update(d)
            if isinstance(exc, SaveError):
                raise SaveError(f"the queue could not {what}: {exc}. The change was undone, so the queue "
                                f"is as its file says; free some space and do it again") from exc
            raise
        self._notify(job_id)

    # --- queries ------------------------------------------------------------------------
    def get(self, job_id: str) -> Job:
        for j in self.jobs:
            if j.id == job_id:
                return j
        raise JobGone(f"no job {job_id!r} in the queue (removed, here or in another process)")

    def with_status(self, *statuses: str) -> list[Job]:
        return [j for j in self.jobs if j.status in statuses]

    def next_to_start(self, runner: str | None = None, limit: int | None = None) -> list[Job]:
        """Queued jobs that may start now, in queue order, within the concurrency limit.

        With ``runner``, only that runner's jobs, counted against ``limit`` (default: the
        queue's ``max_concurrent``) running jobs of that runner; ``limit`` 0 means no limit.
        """
        if not self.running_allowed or not self.runs_here():
            return []
        running = self.with_status("running")
        queued = self.with_status("queued")
        if runner is not None:
            running = [j for j in running if j.runner == runner]
            queued = [j for j in queued if j.runner == runner]
        cap = self.max_concurrent if limit is None else int(limit)
        if cap <= 0:
            return queued
        return queued[:max(0, cap - len(running))]

    # --- edits --------------------------------------------------------------------------
    @_synced
    def add(self, spec: JobSpec, sweep: str = "") -> Job:
        spec.check_submittable()
        job = Job(id=uuid.uuid4().hex[:10], spec=spec, sweep=sweep)
        with self._change(job.id, f"add job {job.name}"):
            self.jobs.append(job)
        return job

    @_synced
    def add_sweep(self, base: JobSpec, styles: Iterable[str], seeds: Iterable[int]) -> list[Job]:
        """One job per (style, seed), repeats dropped, in the order given; an empty style list sweeps seeds only."""
        styles = list(dict.fromkeys(s for s in styles if s)) or [base.style]  # a repeat would queue a job twice
        seeds = list(dict.fromkeys(int(sd) for sd in seeds)) or [base.seed]
        tag = uuid.uuid4().hex[:6]
        jobs = [Job(id=uuid.uuid4().hex[:10], spec=replace(base, style=st, seed=int(sd)), sweep=tag)
                for st in styles for sd in seeds]
        for job in jobs:
            job.spec.check_submittable()
        with self._change(None, f"add a sweep of {len(jobs)} jobs"):
            self.jobs.extend(jobs)
        return jobs

    @_synced
    def remove(self, job_id: str) -> None:
        job = self.get(job_id)
        if job.status in ACTIVE:
            raise ConfigError(f"job {job.name} is {job.status}; cancel it before removing it")
        with self._change(None, f"remove job {job.name}"):
            self.jobs.remove(job)

    @_synced
    def move(self, job_id: str, delta: int) -> None:
        job = self.get(job_id)
        with self._change(None, f"move job {job.name}"):
            i = self.jobs.index(job)
            k = min(max(0, i + delta), len(self.jobs) - 1)
            self.jobs.insert(k, self.jobs.pop(i))

    @_synced
    def set_max_concurrent(self, n: int) -> None:
        with self._change(None, "change how many jobs run at once"):
            self.max_concurrent = max(1, int(n))

    @_synced
    def set_running_allowed(self, on: bool) -> None:
        with self._change(None, "start" if on else "stop"):
            self.running_allowed = bool(on)

    @_synced
    def retry(self, job_id: str) -> None:
        job = self.get(job_id)
        if job.status not in DONE:
            raise ConfigError(f"job {job.name} is {job.status}; only finished, failed or cancelled jobs are retried")
        self._update(job, "queue it again", status="queued", pid=None, message="", started=None, ended=None,
                     run_dir="", runner_id="", cancel_requested=False)

    @_synced
    def cancel_if_queued(self, job_id: str) -> bool:
        """Cancel the job if it is (still) queued, as the file has it now; False if it has started (or
        ended) meanwhile, for the caller to stop it as a running job."""
        job = self.get(job_id)
        if job.status != "queued":
            return False
        self.mark_done(job_id, "cancelled", "cancelled before it started")
        return True

    @_synced
    def request_cancel(self, job_id: str) -> None:
        """Ask the process that runs the queue to cancel an active job (from one that does not)."""
        job = self.get(job_id)
        if job.status in ACTIVE and not job.cancel_requested:
            self._update(job, "ask for it to be cancelled", cancel_requested=True, message="cancelling…")

    # --- runner reports -----------------------------------------------------------------
    @_synced
    def mark_running(self, job_id: str, run_dir: str, pid: int | None, runner_id: str = "",
                     message: str = "") -> None:
        """``pid``: the local worker's process id (None for a job on another machine). ``JobStateError`` when
        the job is no longer queued (another process cancelled it meanwhile): the caller stops its worker."""
        job = self.get(job_id)
        if job.status != "queued" or job.cancel_requested:
            raise JobStateError(f"job {job.name} is {job.status} now (changed in another process meanwhile); "
                                f"not started")
        self._update(job, "mark it running", status="running", run_dir=str(run_dir),
                     pid=None if pid is None else int(pid), attempts=job.attempts + 1, started=time.time(),
                     ended=None, message=message, runner_id=str(runner_id))

    @_synced
    def set_message(self, job_id: str, message: str) -> None:
        """A runner's note on an active job (e.g. "waiting for cluster resources"); saved only when it changes."""
        job = self.get(job_id)
        if job.message != message:
            self._update(job, "note its message", message=message)

    @_synced
    def mark_paused(self, job_id: str, paused: bool) -> None:
        self._update(self.get(job_id), "mark it paused" if paused else "mark it resumed",
                     status="paused" if paused else "running")

    @_synced
    def mark_done(self, job_id: str, status: str, message: str = "") -> None:
        if status not in DONE:
            raise ValueError(f"done status must be one of {DONE}, got {status!r}")
        self._update(self.get(job_id), f"mark it {status}", status=status, message=message, pid=None,
                     ended=time.time())

    def _update(self, job: Job, what: str, **fields) -> None:
        if not any(j is job for j in self.jobs):  # removed by another process since the caller looked it up
            raise JobGone(f"job {job.name} is no longer in the queue (removed in another process meanwhile)")
        with self._change(job.id, f"{what} (job {job.name})"):
            for k, v in fields.items():
                setattr(job, k, v)

    # --- persistence --------------------------------------------------------------------
    def save(self) -> None:
        if self.path is None:
            return
        doc = {"format": FORMAT, "version": VERSION, "max_concurrent": self.max_concurrent,
               "running_allowed": self.running_allowed, "jobs": [j.to_dict() for j in self.jobs]}
        with self._held():
            atomic_write_text(self.path, json.dumps(doc, indent=1))
            self._seen = self._signature()

    def _load(self) -> None:
        """Read the queue file, every field checked. A damaged file is refused with a ``DataError`` naming
        the field (``jobs[2].pid``) and what it must be, and is never saved over: its jobs stay for the
        user to fix, where quietly dropping or "repairing" one would lose them at the next save."""
        sig = self._signature()  # before the read: a save after it shows as a change at the next sync
        self.jobs, self.max_concurrent, self.running_allowed = self._read()
        self._seen = sig

    def _read(self) -> tuple[list[Job], int, bool]:
        """The file's (jobs, max_concurrent, running_allowed), every field checked (``_load``)."""
        try:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError) as exc:  # ValueError: bad JSON or bad UTF-8
            why = "nested too deeply" if isinstance(exc, RecursionError) else exc
            raise DataError(self.path, f"cannot read the queue file ({why}); move it away to start empty") from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise DataError(self.path, f"not a queue file (format must be {FORMAT!r})")
        unknown = sorted(set(doc) - set(QUEUE_KEYS))
        if unknown:
            raise self._damaged(None, f"unknown key(s) {unknown}; a queue file holds {list(QUEUE_KEYS)}")
        version = doc.get("version", VERSION)
        if not (is_int(version) and 1 <= version <= VERSION):
            raise self._damaged("version", f"must be an integer from 1 to {VERSION} (the queue formats this SMP "
                                f"Studio reads), got {_shown(version)}")
        max_concurrent = doc.get("max_concurrent", 1)
        if not (is_int(max_concurrent) and max_concurrent >= 1):
            raise self._damaged("max_concurrent", f"must be how many jobs run at once (an integer >= 1), "
                                f"got {_shown(max_concurrent)}")
        running_allowed = doc.get("running_allowed", True)
        if not isinstance(running_allowed, bool):
            raise self._damaged("running_allowed", f"must be true or false (the queue's start/stop switch), "
                                f"got {_shown(running_allowed)}")
        entries = doc.get("jobs")
        if not isinstance(entries, list):
            raise self._damaged("jobs", f"must be a list of jobs, got {_shown(entries)}")
        jobs: list[Job] = []
        first_of: dict[str, int] = {}
        for i, d in enumerate(entries):
            job = self._job_from(i, d)
            if job.id in first_of:  # every change finds its job by id: a twin would be changed in its place
                raise self._damaged(f"jobs[{i}].id", f"{job.id!r} is also the id of jobs[{first_of[job.id]}]; "
                                    f"every job needs its own id")
            first_of[job.id] = i
            jobs.append(job)
        return jobs, max_concurrent, running_allowed

    def _job_from(self, i: int, d) -> Job:
        """Entry ``i`` of the file's jobs, checked field by field."""
        at = f"jobs[{i}]"
        if not isinstance(d, dict):
            raise self._damaged(at, f"must be a job (an object with {list(JOB_REQUIRED)}), got {_shown(d)}")
        of = f" (job {d['id']})" if isinstance(d.get("id"), str) and d["id"] else ""
        missing = [k for k in JOB_REQUIRED if k not in d]
        if missing:
            raise self._damaged(at, f"lacks {missing}{of}")
        unknown = sorted(set(d) - set(JOB_RULES) - {"spec"})
        if unknown:
            raise self._damaged(at, f"unknown field(s) {unknown}{of}; a job has {['spec', *JOB_RULES]}")
        for k, v in d.items():
            if k in JOB_RULES and not JOB_RULES[k][0](v):
                raise self._damaged(f"{at}.{k}", f"must be {JOB_RULES[k][1]}, got {_shown(v)}{of}")
        raw = d["spec"]
        if not isinstance(raw, dict):
            raise self._damaged(f"{at}.spec", f"must be an object of job settings, got {_shown(raw)}{of}")
        unknown = sorted(set(raw) - set(SPEC_RULES))
        if unknown:
            raise self._damaged(f"{at}.spec", f"unknown field(s) {unknown}{of}; known: {sorted(SPEC_RULES)}")
        for k, v in raw.items():
            if not SPEC_RULES[k][0](v):
                raise self._damaged(f"{at}.spec.{k}", f"must be {SPEC_RULES[k][1]}, got {_shown(v)}{of}")
        try:
            spec = JobSpec(**raw)
        except ConfigError as exc:  # not expected after the checks above; still named, never a traceback
            raise self._damaged(f"{at}.spec", f"{exc}{of}") from None
        return Job(spec=spec, **{k: v for k, v in d.items() if k != "spec"})

    def _damaged(self, where: str | None, problem: str) -> DataError:
        """The error refusing a damaged queue file, at ``where`` (``jobs[2].pid``), saying the file is kept."""
        return DataError(self.path, f"{problem}; the file is left as it is: correct it, or move it away to start "
                         f"an empty queue", where=where)
