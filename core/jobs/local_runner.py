"""Runs a ``JobQueue``'s jobs as worker processes on this machine.

Architecture: the runner owns the worker processes and nothing else. ``poll()`` (called by a
timer in the studio, or a loop in a script) reaps workers that exited, reads their run folders
to decide how they ended, and starts queued jobs up to the queue's concurrency limit. All it
learns goes back into the queue through ``mark_*``. Workers run ``python -m core.jobs.worker``
in a new session (own process group), with torch/OpenMP thread counts set in their
environment, so pause (SIGSTOP), resume (SIGCONT) and cancel (SIGTERM, then SIGKILL after a
grace period) reach the whole worker, and ``nice`` steps below the caller's CPU priority (the
studio asks for ``WORKER_NICE``: on a 2-core machine its viewer otherwise shares the cores evenly
with two trainings; a headless queue has nothing to yield to and keeps 0). A worker keeps training if the studio quits: on the
next start the runner finds it again by pid and watches its run folder. It starts and watches
only jobs whose ``runner`` is "local"; Ray jobs in the same queue belong to
``core.jobs.ray_runner``. ``job_progress``, ``job_log_text`` and ``failure_message`` read a run
folder only, so every runner shares them.
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from core.files import SaveError, atomic_write_text
from core.jobs.queue import ACTIVE, Job, JobGone, JobQueue, JobStateError
from core.jobs.run_dir import RunDir
from core.jobs.run_record import wall_seconds
from core.jobs.worker import JOB_FILE
from core.paths import PROJECT_ROOT

WORKER_LOG = "worker.log"
CANCEL_GRACE_SECONDS = 10.0


@dataclass(frozen=True)
class Progress:
    """A snapshot of one job's progress (latest wins)."""

    iteration: int
    total: int
    fraction: float
    eta_seconds: float | None
    last: dict


def read_last_row(path: Path, max_bytes: int = 65536) -> dict | None:
    """The last complete JSON line of a JSONL file, reading only its tail."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - max_bytes))
            lines = f.read().decode("utf-8", "replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # torn last line, or a partial first line of the tail
        if isinstance(row, dict):
            return row
    return None


def tail_text(path: Path, lines: int = 200, max_bytes: int = 65536) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - max_bytes))
            text = f.read().decode("utf-8", "replace")
    except OSError:
        return ""
    return "\n".join(text.splitlines()[-lines:])


def _pid_is_worker(pid: int, run_dir: str) -> bool:
    """True if ``pid`` is alive and is the worker of ``run_dir`` (not a recycled pid)."""
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, PermissionError):
        return False
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True  # no /proc (macOS): trust the pid
    if stat.rsplit(")", 1)[-1].split()[0] == "Z":
        return False
    return b"core.jobs.worker" in cmd and run_dir.encode() in cmd


def failure_message(rd: RunDir, rc: int | None, gone: str = "") -> str:
    """Why a worker ended badly: its ``failed`` event, else its exit code or signal; plus its last output."""
    failed = [e for e in rd.events() if e.get("event") == "failed"]
    if failed and failed[-1].get("message"):
        why = str(failed[-1]["message"])
    elif rc is None:
        why = gone or "the worker is gone (it ended while the studio was closed, or was killed)"
    elif rc < 0:
        try:
            name = signal.Signals(-rc).name
        except ValueError:
            name = f"signal {-rc}"
        why = f"the worker was killed by {name}"
    else:
        why = f"the worker exited with code {rc}"
    tail = tail_text(rd.path / WORKER_LOG, lines=8).strip()
    return why + (f"\nlast output:\n{tail}" if tail and tail not in why else "")


def prepare_run_dir(runs_root: Path, job: Job) -> RunDir:
    """A new run folder for the job's next attempt, holding its ``job.json`` (any runner).

    ``SaveError`` naming the folder when it cannot be made (a full or read-only disk); a
    half-made folder is removed, and the job stays as it was.
    """
    stamp = time.strftime("%Y%m%d-%H%M%S")
    # the label is free text (an experiment's name, a style): in a folder name only plain characters
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", job.name).strip("._") or "job"
    rd = RunDir(Path(runs_root) / f"{stamp}-{safe}-{job.id}")
    try:
        rd.create()
        atomic_write_text(rd.path / JOB_FILE, json.dumps(asdict(job.spec), indent=2))
    except OSError as exc:
        shutil.rmtree(rd.path, ignore_errors=True)
        why = getattr(exc.__cause__, "strerror", None) or exc.strerror or exc  # a SaveError wraps the OSError
        raise SaveError(f"{rd.path}: cannot make the run folder of job {job.name} ({why}); "
                        f"the job stays {job.status}") from exc
    return rd


def job_progress(job: Job) -> Progress:
    """Progress of a job from the last metrics row of its run folder (any runner)."""
    total = job.spec.iterations
    last = read_last_row(RunDir(job.run_dir).metrics_file) if job.run_dir else None
    it = int(last.get("iteration", 0)) if last else 0
    frac = min(1.0, it / total) if total else 0.0
    eta = None
    if job.status == "running" and last:
        per_iteration = wall_seconds(last)  # a trainer's row says what its iteration took
        if per_iteration > 0:  # (a resumed or branched run starts part way: its own rate, not the inherited rows')
            eta = per_iteration * max(0, total - it)
        elif job.started and it > 0:
            eta = (time.time() - job.started) / it * max(0, total - it)
    if job.status == "finished":
        frac = 1.0
    return Progress(it, total, frac, eta, last or {})


def job_log_text(job: Job, lines: int = 200) -> str:
    """The tail of a job's ``log.txt`` and worker output (any runner)."""
    if not job.run_dir:
        return ""
    parts = [tail_text(Path(job.run_dir) / "log.txt", lines), tail_text(Path(job.run_dir) / WORKER_LOG, lines)]
    return "\n".join(p for p in parts if p)


class LocalRunner:
    """Start, pause, resume and cancel the queue's jobs as local worker processes."""

    def __init__(self, queue: JobQueue, runs_root: str | Path, python: str = sys.executable,
                 env: dict[str, str] | None = None, nice: int = 0):
        """``nice``: how much lower than this process the workers run (``os.nice``; 0: the same)."""
        nice = int(nice)
        if nice < 0:
            raise ValueError(f"nice must be >= 0 (a worker cannot run above the studio), got {nice}")
        self.nice = nice
        self.queue = queue
        self.runs_root = Path(runs_root).absolute()  # workers run in the project folder, not this one
        self.python = python
        self.extra_env = dict(env or {})
        self._procs: dict[str, subprocess.Popen] = {}
        self._cancel_at: dict[str, float] = {}
        self._logs: dict[str, object] = {}

    # --- the loop -----------------------------------------------------------------------
    RUNNER = "local"

    def poll(self) -> None:
        """Pick up what other processes changed in the queue file; then, if this process runs the queue
        (``JobQueue.runs_here``), reap ended workers, carry out cancels asked for elsewhere and start jobs."""
        self.queue.refresh()
        if not self.queue.runs_here():
            return
        for job in self.queue.with_status(*ACTIVE):
            if job.runner == self.RUNNER:
                if job.cancel_requested and job.id not in self._cancel_at:
                    self.cancel(job.id)
                self._check(job)
        for job in self.queue.next_to_start(self.RUNNER):
            try:
                self.start(job)
            except (JobStateError, JobGone):  # cancelled or removed in another process since the refresh
                continue

    def _check(self, job: Job) -> None:
        proc = self._procs.get(job.id)
        if proc is not None:
            rc = proc.poll()
            if rc is None:
                self._escalate_cancel(job)
                return
            self._finish(job, rc)
            self._reap(job.id)  # only once the queue has saved the end (a full disk: the next poll tries again)
            return
        elif job.pid is not None and _pid_is_worker(job.pid, job.run_dir):
            self._escalate_cancel(job)
            return  # adopted from an earlier session; still running
        else:
            rc = None  # gone, exit code unknown (an earlier session started it)
        self._finish(job, rc)

    def _finish(self, job: Job, rc: int | None) -> None:
        rd = RunDir(job.run_dir)
        status = rd.status()
        if job.id in self._cancel_at or job.cancel_requested:
            self.queue.mark_done(job.id, "cancelled", "cancelled by the user")
        elif status == "finished" and rc in (0, None):
            self.queue.mark_done(job.id, "finished")
        else:
            self.queue.mark_done(job.id, "failed", self._failure_message(job, rd, rc))
        self._cancel_at.pop(job.id, None)  # after the save: a failed save keeps the cancel for the next try

    def _failure_message(self, job: Job, rd: RunDir, rc: int | None) -> str:
        return failure_message(rd, rc)

    def _reap(self, job_id: str) -> None:
        self._procs.pop(job_id, None)
        f = self._logs.pop(job_id, None)
        if f is not None:
            f.close()

    # --- control ------------------------------------------------------------------------
    def start(self, job: Job) -> None:
        """Start the job's worker. ``SaveError`` (the job stays queued, no worker left running)
        when its run folder cannot be made or the queue cannot save that the job runs."""
        rd = prepare_run_dir(self.runs_root, job)
        threads = str(job.spec.torch_threads)
        env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS=threads, MKL_NUM_THREADS=threads,
                   **self.extra_env)
        env["PYTHONPATH"] = os.pathsep.join([str(PROJECT_ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        env.pop("QT_QPA_PLATFORM", None)
        log = open(rd.path / WORKER_LOG, "ab")
        try:
            cmd = [self.python, "-m", "core.jobs.worker"] + (["--nice", str(self.nice)] if self.nice else [])
            proc = subprocess.Popen(cmd + [str(rd.path)], cwd=PROJECT_ROOT,
                                    stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
                                    start_new_session=True)
        except OSError as exc:
            log.close()
            self.queue.mark_running(job.id, str(rd.path), None)
            self.queue.mark_done(job.id, "failed", f"cannot start the worker: {exc}")
            return
        try:
            self.queue.mark_running(job.id, str(rd.path), proc.pid)
        except BaseException:  # the queue still says "queued": a worker left running would be started twice
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            log.close()
            shutil.rmtree(rd.path, ignore_errors=True)
            raise
        self._procs[job.id] = proc
        self._logs[job.id] = log

    def _signal(self, job: Job, sig: int) -> bool:
        if not job.pid or job.runner != self.RUNNER:  # never pid 0 (our own group), never a remote pid
            return False
        try:
            os.killpg(job.pid, sig)
        except (ProcessLookupError, PermissionError):
            try:
                os.kill(job.pid, sig)
            except (ProcessLookupError, PermissionError):
                return False
        return True

    def pause(self, job_id: str) -> None:
        job = self.queue.get(job_id)
        if job.status == "running" and self._signal(job, signal.SIGSTOP):
            self.queue.mark_paused(job_id, True)

    def resume(self, job_id: str) -> None:
        job = self.queue.get(job_id)
        if job.status == "paused" and self._signal(job, signal.SIGCONT):
            self.queue.mark_paused(job_id, False)

    def cancel(self, job_id: str) -> None:
        """Queued: cancelled at once. Running or paused: asked to stop (SIGTERM), killed after a grace period;
        from a process that does not run the queue, the one that does is asked to (``request_cancel``)."""
        if self.queue.cancel_if_queued(job_id):  # queued as the file has it now, not as this view last saw it
            return
        job = self.queue.get(job_id)
        if job.status in ACTIVE and not self.queue.runs_here():
            self.queue.request_cancel(job_id)
        elif job.status in ACTIVE:
            self._signal(job, signal.SIGCONT)
            self._signal(job, signal.SIGTERM)
            self._cancel_at[job_id] = time.time() + CANCEL_GRACE_SECONDS

    def _escalate_cancel(self, job: Job) -> None:
        deadline = self._cancel_at.get(job.id)
        if deadline is not None and time.time() > deadline:
            self._signal(job, signal.SIGKILL)

    def shutdown(self, stop_workers: bool = False, timeout: float = 5.0) -> None:
        """Forget the processes (they keep running and are adopted next time), or stop them first."""
        if stop_workers:
            for job in self.queue.with_status(*ACTIVE):
                if job.runner == self.RUNNER:
                    self.cancel(job.id)
            end = time.time() + timeout
            while self._procs and time.time() < end:
                self.poll()
                time.sleep(0.05)
            for job_id, proc in list(self._procs.items()):
                proc.kill()
                proc.wait()
                self._finish(self.queue.get(job_id), proc.returncode)
                self._reap(job_id)
        for job_id in list(self._procs):
            self._reap(job_id)
        self.queue.release_runs()

    # --- watching -----------------------------------------------------------------------
    def progress(self, job: Job) -> Progress:
        return job_progress(job)

    def log_text(self, job: Job, lines: int = 200) -> str:
        return job_log_text(job, lines)
