"""Runs a ``JobQueue``'s "ray" jobs on a Ray cluster, behind the same interface as ``LocalRunner``.

Architecture: each job becomes one *detached, named* Ray actor (``core.jobs.ray_actor``, name
``smp-job-<job id>-<attempt>`` in the namespace ``smp-studio``) that reserves the job's
resources (``JobSpec.cpus_needed`` CPUs, ``JobSpec.gpus`` GPUs) on some node and there runs
the same worker as the local runner. The worker writes the run folder as always
(``core.jobs.run_dir``), either straight into a folder the cluster and this machine share (same
absolute path everywhere, the default) or into ``remote_runs_root`` on the node, from which
the runner copies new and changed files back into the local run folder every ``sync_every``
seconds and once more when the job ends. Either way the studio reads only the local run
folder, as for a local job.

This process never calls Ray: a helper process is the Ray driver (``core.jobs.ray_driver``),
so a head that hangs the connect, or a GCS that goes away (Ray then ends its driver's
process), costs the helper, never the studio. ``poll()`` never blocks: it starts the helper
when there is Ray work, checks on the connect, and sends each active job at most one status
request at a time, whose answer a later ``poll()`` picks up. An address that does not answer
fails within ``connect_timeout`` + a few seconds with ``RayUnavailableError``, said once;
the runner tries again every ``retry_connect`` seconds, and a helper that dies is one such
error and a reconnect. The queue is never touched by a failed connect.

The actor's name is saved in the queue (``Job.runner_id``). Detached actors outlive the
driver, so when the studio quits the jobs go on; a later ``RayRunner`` over the same queue file
connects again, finds each running job's actor by name and carries on (state, progress, logs,
copy-back). An actor is killed only after its job ended and its files were copied back, so a
job that ends while no studio is connected waits, with its exit code, for the next one.
"""
from __future__ import annotations

import contextlib
import shutil
import time
from dataclasses import asdict
from pathlib import Path

from core.errors import SMPError
from core.files import atomic_write_bytes, sweep_stale_temps
from core.jobs.local_runner import (CANCEL_GRACE_SECONDS, Progress, failure_message, job_log_text, job_progress,
                                    prepare_run_dir)
from core.jobs.queue import ACTIVE, Job, JobGone, JobQueue, JobStateError
from core.jobs.ray_connect import RayUnavailableError, split_address
from core.jobs.ray_driver import RayDriver
from core.jobs.run_dir import RunDir

NAMESPACE = "smp-studio"
ACTOR_PREFIX = "smp-job-"
CONNECT_TIMEOUT_S = 10.0
RETRY_CONNECT_S = 30.0
SYNC_EVERY_S = 2.0
PLACED_WAIT_S = 1.0  # a cancelled job whose actor does not answer this fast was never placed
RESOURCES_EVERY_S = 10.0
DRIVER_LOG = ".ray-driver.log"


class RayRunner:
    """Start, pause, resume and cancel the queue's "ray" jobs on a Ray cluster."""

    RUNNER = "ray"

    def __init__(self, queue: JobQueue, runs_root: str | Path, address: str, *,
                 remote_runs_root: str | Path | None = None, max_concurrent: int = 0,
                 runtime_env: dict | None = None, namespace: str = NAMESPACE,
                 connect_timeout: float = CONNECT_TIMEOUT_S, retry_connect: float = RETRY_CONNECT_S,
                 sync_every: float = SYNC_EVERY_S, cancel_grace: float = CANCEL_GRACE_SECONDS):
        """``remote_runs_root``: where the nodes write run folders when the cluster does not share
        ``runs_root`` (files are copied back); None: ``runs_root`` is shared, at the same path on
        every node. ``max_concurrent``: Ray jobs running at once (0: as many as the cluster fits)."""
        self.queue = queue
        self.runs_root = Path(runs_root)
        self.address = str(address).strip()
        split_address(self.address)  # a malformed address is a ConfigError now, not at the first poll
        self.remote_runs_root = Path(remote_runs_root) if remote_runs_root is not None else None
        self.max_concurrent = int(max_concurrent)
        self.runtime_env = dict(runtime_env or {})
        self.namespace = namespace
        self.connect_timeout = float(connect_timeout)
        self.retry_connect = float(retry_connect)
        self.sync_every = float(sync_every)
        self.cancel_grace = float(cancel_grace)
        self.last_error: RayUnavailableError | None = None
        self._driver: RayDriver | None = None
        self._wanted = False  # once asked to connect, stay connected (reconnect) even with no Ray job
        self._retry_at = 0.0
        self._said: str | None = None
        self._reset_jobs()

    def _reset_jobs(self) -> None:
        self._asking: dict[str, float] = {}  # job id -> when its status request went out
        self._answered: set[str] = set()
        self._manifest: dict[str, dict[str, list[int]]] = {}
        self._last_sync: dict[str, float] = {}
        self._cancelling: set[str] = set()
        self._waiting_note: dict[str, str] = {}
        self._resources: dict = {}
        self._resources_at = 0.0

    # --- connection ---------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._driver is not None and self._driver.connected

    def state(self) -> str:
        """One line for a status display: connecting, connected, unreachable, or idle."""
        if self.connected:
            cpus, gpus = self._resources.get("CPU", 0), self._resources.get("GPU", 0)
            return f"connected to {self.address} ({cpus:g} CPU, {gpus:g} GPU)"
        if self._driver is not None:
            return f"connecting to {self.address}… ({self._driver.elapsed:.0f} s)"
        if self.last_error is not None:
            wait = max(0.0, self._retry_at - time.time())
            return f"{self.last_error.problem}; retrying in {wait:.0f} s"
        return f"{self.address}: connects when a Ray job is queued"

    def begin_connect(self) -> None:
        """Start connecting now (in the background; ``poll`` carries it on), even with no Ray job;
        a failure is said again even if it is the same as last time (someone asked)."""
        self._said = None
        if self._driver is None:
            self._launch()

    def connect(self) -> None:
        """Connect to the cluster (once), blocking; ``RayUnavailableError`` within about
        ``connect_timeout`` + 3 s."""
        if self._driver is None:
            self._launch()
        try:
            self._driver.wait_ready()
        except RayUnavailableError as exc:
            self._lost(exc)
            raise
        self._connected()

    def _launch(self) -> None:
        self._retry_at = 0.0
        self._wanted = True
        try:
            self._driver = RayDriver(self.address, self.namespace, self.connect_timeout,
                                     self.runs_root / DRIVER_LOG)
        except RayUnavailableError as exc:
            self._lost(exc)
            raise

    def _connected(self) -> None:
        if self.last_error is not None or self._said is not None:
            self.last_error, self._said = None, None
        self._resources = dict(self._driver.info.get("resources", {}))
        self._resources_at = time.time()

    def _lost(self, exc: RayUnavailableError) -> None:
        """The helper is gone (or never connected): forget what it held; try again later."""
        if self._driver is not None:
            self._driver.close(wait=0)
        self._driver = None
        self.last_error = exc
        self._retry_at = time.time() + self.retry_connect
        self._reset_jobs()

    def _ready(self, work: bool) -> bool:
        """Carry the connection on without blocking. Raises a new ``RayUnavailableError`` once."""
        if self._driver is None:
            if not (work or self._wanted) or (self.last_error is not None and time.time() < self._retry_at):
                return False
            try:
                self._launch()
            except RayUnavailableError as exc:
                return self._say(exc)
        was = self._driver.connected
        try:
            if not self._driver.ready():
                return False
        except RayUnavailableError as exc:
            self._lost(exc)
            return self._say(exc)
        if not was:
            self._connected()
        return True

    def _say(self, exc: RayUnavailableError) -> bool:
        if str(exc) == self._said:
            return False  # the same trouble as last time: said once, not every retry
        self._said = str(exc)
        raise exc

    def _send(self, op: str, *args, callback=None) -> bool:
        if self._driver is None:
            return False
        try:
            self._driver.send(op, *args, callback=callback)
            return True
        except RayUnavailableError as exc:
            self._lost(exc)
            return self._say(exc)

    def _require(self, what: str) -> None:
        if not self.connected:
            why = "still connecting" if self._driver is not None else (
                self.last_error.problem if self.last_error is not None else "not connected yet")
            raise RayUnavailableError(self.address, f"cannot {what} now ({why})",
                                      hint="Nothing was sent; try again once the cluster answers")

    # --- the loop -----------------------------------------------------------------------
    def _mine(self) -> list[Job]:
        return [j for j in self.queue.with_status(*ACTIVE) if j.runner == self.RUNNER]

    def poll(self) -> None:
        """Watch running Ray jobs and start queued ones; never waits for the cluster. Raises
        ``RayUnavailableError`` when the cluster cannot be reached (said once, retried every
        ``retry_connect`` s). Only in the process that runs the queue (``JobQueue.runs_here``)."""
        self.queue.refresh()
        if not self.queue.runs_here():
            return
        work = bool(self._mine() or self.queue.next_to_start(self.RUNNER, self.max_concurrent))
        if not self._ready(work):
            return
        for job in self._mine():  # cancels asked for by a process that does not run the queue
            if job.cancel_requested and job.id not in self._cancelling:
                self.cancel(job.id)
        try:
            self._driver.pump()
        except RayUnavailableError as exc:
            self._lost(exc)
            self._say(exc)
            return
        for job in self._mine():
            self._check(job)
            if self._driver is None:
                return
        for job in self.queue.next_to_start(self.RUNNER, self.max_concurrent):
            try:
                self.start(job)
            except (JobStateError, JobGone):  # cancelled or removed in another process since the refresh
                continue

    def _check(self, job: Job) -> None:
        sent = self._asking.get(job.id)
        if sent is None:
            self._ask(job)
        elif job.id not in self._answered and time.time() - sent > 1.0 and job.id not in self._cancelling:
            self.queue.set_message(job.id, self._waiting_message(job))

    def _ask(self, job: Job, final: bool = False) -> None:
        due = final or time.time() - self._last_sync.get(job.id, 0.0) >= self.sync_every
        known = self._manifest.setdefault(job.id, {}) if due else None
        if due:
            self._last_sync[job.id] = time.time()
        self._asking[job.id] = time.time()
        name = job.runner_id
        self._send("status", name, job.run_dir, known,
                   callback=lambda ok, info: self._on_status(job.id, name, ok, info, due))

    def _current(self, job_id: str, name: str) -> Job | None:
        """The job an answer is about, if it is still active under the same actor."""
        try:
            job = self.queue.get(job_id)
        except KeyError:
            return None
        return job if job.status in ACTIVE and job.runner_id == name else None

    def _on_status(self, job_id: str, name: str, ok: bool, info, with_files: bool) -> None:
        self._asking.pop(job_id, None)
        job = self._current(job_id, name)
        if job is None:
            return
        if not ok:
            gone = (f"its Ray actor {name!r} is gone from the cluster at {self.address} (the cluster was "
                    f"restarted, or the node died)") if info.get("kind") == "gone" else \
                f"its Ray actor died: {info.get('message')}"
            self._finish(job, None, gone=gone)
            return
        if with_files:
            self._apply(job, info)
        if job.id not in self._answered:
            self._answered.add(job.id)
            self.queue.set_message(job.id, f"on {info['node']} (pid {info['pid']})")
        if info["rc"] is None:
            return
        if info["run_dir"] != job.run_dir and not with_files:
            self._ask(job, final=True)  # one last copy of everything it wrote
            return
        self._finish(job, info["rc"], cancelled=bool(info["cancel_requested"]))

    def _apply(self, job: Job, info: dict) -> None:
        if "files" not in info:
            return
        root = Path(job.run_dir).resolve()
        manifest = self._manifest.setdefault(job.id, {})
        for rel, (size, mtime, data) in info["files"].items():
            dest = (root / rel).resolve()
            if root not in dest.parents:
                continue  # never write outside the run folder
            dest.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(dest, data)
            manifest[rel] = [size, mtime]
        for rel in info["removed"]:
            manifest.pop(rel, None)
            dest = (root / rel).resolve()
            if root in dest.parents:
                with contextlib.suppress(FileNotFoundError):
                    dest.unlink()

    def _waiting_message(self, job: Job) -> str:
        if time.time() - self._resources_at > RESOURCES_EVERY_S:  # the cluster may have grown
            self._resources_at = time.time()
            self._send("resources", callback=lambda ok, v: ok and self._resources.update(v))
            self._waiting_note.clear()
        note = self._waiting_note.get(job.id)
        if note is None:
            want = {"CPU": job.spec.cpus_needed, "GPU": float(job.spec.gpus)}
            have = self._resources
            short = [f"it has {have.get(k, 0):g} {k}, the job asks {v:g}" for k, v in want.items()
                     if v > 0 and have.get(k, 0) < v]
            ask = ", ".join(f"{v:g} {k}" for k, v in want.items() if v > 0)
            note = (f"waiting: the cluster at {self.address} is too small ({'; '.join(short)}); add a node or "
                    f"cancel the job") if short else f"waiting for free resources ({ask}) on {self.address}"
            self._waiting_note[job.id] = note
        return note

    def _finish(self, job: Job, rc: int | None, cancelled: bool = False, gone: str = "") -> None:
        """Record how the job ended (a failed save raises, and the next poll tries again), then
        remove its actor and sweep the temp files a killed copy-back may have left."""
        rd = RunDir(job.run_dir)
        status = rd.status()
        cancelled = cancelled or job.id in self._cancelling or job.cancel_requested
        last = (rd.events() or [{}])[-1]
        if cancelled:
            self.queue.mark_done(job.id, "cancelled", "cancelled by the user")
        elif status == "finished" and rc in (0, None) and not last.get("stopped"):
            self.queue.mark_done(job.id, "finished")
        elif status == "finished" and rc in (0, None):
            self.queue.mark_done(job.id, "failed", "the worker was stopped before the end without a cancel "
                                 "(its Ray actor or node went away?); retry to run it again")
        else:
            self.queue.mark_done(job.id, "failed", failure_message(rd, rc, gone=gone or "the worker is gone"))
        if self._driver is not None and job.runner_id:
            with contextlib.suppress(SMPError):
                self._driver.send("kill", job.runner_id)
        if job.run_dir:
            for folder in (rd.path, rd.checkpoints_dir):
                sweep_stale_temps(folder)
        self._forget(job.id)

    def _forget(self, job_id: str) -> None:
        for d in (self._asking, self._manifest, self._last_sync, self._waiting_note):
            d.pop(job_id, None)
        self._answered.discard(job_id)
        self._cancelling.discard(job_id)

    # --- control ------------------------------------------------------------------------
    def start(self, job: Job) -> None:
        """Submit the job. ``SaveError`` (nothing submitted, the job stays queued) when its run
        folder cannot be made or the queue cannot save that it runs."""
        self._require("submit a job")
        rd = prepare_run_dir(self.runs_root, job)
        remote = rd.path if self.remote_runs_root is None else self.remote_runs_root / rd.path.name
        name = f"{ACTOR_PREFIX}{job.id}-{job.attempts + 1}"
        # Saved before the actor exists: a crash in between leaves a job whose actor is "gone", never a lost actor.
        try:
            self.queue.mark_running(job.id, str(rd.path), None, runner_id=name, message=f"submitted to {self.address}")
        except (JobStateError, JobGone):  # cancelled or removed elsewhere meanwhile: nothing was submitted
            shutil.rmtree(rd.path, ignore_errors=True)
            raise
        opts = {"name": name, "namespace": self.namespace, "lifetime": "detached", "max_restarts": 0,
                "num_cpus": job.spec.cpus_needed, "num_gpus": float(job.spec.gpus)}
        if self.runtime_env:
            opts["runtime_env"] = self.runtime_env

        def submitted(ok: bool, value) -> None:
            if not ok and self._current(job.id, name) is not None:
                self.queue.mark_done(job.id, "failed", f"cannot submit to the Ray cluster at {self.address}: "
                                     f"{value.get('message')}")
                self._forget(job.id)

        self._send("submit", name, opts, asdict(job.spec), str(remote), self.cancel_grace, callback=submitted)

    def pause(self, job_id: str) -> None:
        """Ask the node to stop the worker (SIGSTOP); the job shows "paused" once it has."""
        job = self.queue.get(job_id)
        if job.status == "running" and job.id in self._answered:
            self._signal(job, "SIGSTOP", "running", True)

    def resume(self, job_id: str) -> None:
        job = self.queue.get(job_id)
        if job.status == "paused":
            self._signal(job, "SIGCONT", "paused", False)

    def _signal(self, job: Job, sig: str, status: str, paused: bool) -> None:
        self._require("pause or resume a job")
        name = job.runner_id

        def done(ok: bool, sent) -> None:
            j = self._current(job.id, name)
            if ok and sent and j is not None and j.status == status:
                self.queue.mark_paused(job.id, paused)

        self._send("signal", name, sig, callback=done)

    def cancel(self, job_id: str) -> None:
        """Queued: cancelled at once. Not yet placed on a node: its actor is removed. Running or
        paused: the worker is asked to stop (SIGTERM), killed after the grace period. Either way
        the job shows "cancelled" once the cluster has answered (a later ``poll``)."""
        if self.queue.cancel_if_queued(job_id):  # queued as the file has it now
            return
        job = self.queue.get(job_id)
        if job.status not in ACTIVE:
            return
        if not self.queue.runs_here():  # the process that runs the queue stops it
            self.queue.request_cancel(job_id)
            return
        self._require("cancel a job")
        self._cancelling.add(job.id)
        self.queue.set_message(job.id, "cancelling…")
        name = job.runner_id
        placed = PLACED_WAIT_S if job.id not in self._answered else 0.0

        def done(ok: bool, how) -> None:
            j = self._current(job.id, name)
            if j is not None and (not ok or how == "killed"):  # nothing runs (any more): done now
                self._finish(j, None, cancelled=True)

        self._send("stop", name, placed, callback=done)

    def shutdown(self, stop_workers: bool = False, timeout: float = 15.0, block: bool = True) -> None:
        """Disconnect (the jobs go on; the next runner picks them up), or stop the jobs first.
        ``block`` False: the driver process is waited for in the background."""
        if stop_workers and self.connected:
            for job in self._mine():
                with contextlib.suppress(SMPError):
                    self.cancel(job.id)
            end = time.time() + timeout
            while self._mine() and self.connected and time.time() < end:
                try:
                    self.poll()
                except SMPError:
                    break
                time.sleep(0.1)
            for job in self._mine():
                self._finish(job, None, cancelled=True)
        self._reset_jobs()
        if self._driver is not None:
            self._driver.close(block=block)
        self._driver = None
        self._wanted = False

    # --- watching -----------------------------------------------------------------------
    def progress(self, job: Job) -> Progress:
        return job_progress(job)

    def log_text(self, job: Job, lines: int = 200) -> str:
        return job_log_text(job, lines)
