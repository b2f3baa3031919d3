"""Runs a ``JobQueue``'s "ray" jobs on a Ray cluster, behind the same interface as ``LocalRunner``.

Architecture: each job becomes one *detached, named* Ray actor (``JobProcess``, name
``smp-job-<job id>-<attempt>`` in the namespace ``smp-studio``) that reserves the job's
resources (``JobSpec.cpus_needed`` CPUs, ``JobSpec.gpus`` GPUs) on some node and there runs
the same worker as the local runner, ``python -m core.jobs.worker RUN_DIR``, in its own
process group. The worker writes the run folder as always (``core.jobs.run_dir``), either
straight into a folder the cluster and this machine share (same absolute path everywhere, the
default) or into ``remote_runs_root`` on the node, from which the runner copies new and
changed files back into the local run folder every ``sync_every`` seconds and once more when
the job ends. Either way the studio reads only the local run folder, as for a local job.

The actor's name is saved in the queue (``Job.runner_id``). Detached actors outlive the
driver, so when the studio quits the jobs go on; a later ``RayRunner`` over the same queue file
connects again, finds each running job's actor by name and carries on (state, progress, logs,
copy-back). An actor is killed only after its job ended and its files were copied back, so a
job that ends while no studio is connected waits, with its exit code, for the next one.

``poll()`` never blocks on the cluster: each active job has at most one status call in flight,
checked with ``ray.wait(timeout=0)``. Pause/resume are SIGSTOP/SIGCONT sent by the actor;
cancel is SIGTERM (the worker stops cleanly at its next iteration and saves), then SIGKILL after
a grace period, timed by the actor itself so it happens even with no studio connected. The
worker gets SIGTERM too if its actor dies (Linux parent-death signal), so no orphan keeps
training on resources Ray has handed to someone else.

``connect()`` fails within about ``connect_timeout`` seconds with ``RayUnavailableError``
(naming the address and what to do) and leaves the queue as it was. ``Runners`` puts a
``LocalRunner`` and a ``RayRunner`` behind one object for the queue panel and the CLI.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import asdict
from pathlib import Path

from core.errors import ConfigError, SMPError
from core.files import atomic_write_bytes
from core.jobs.local_runner import (CANCEL_GRACE_SECONDS, WORKER_LOG, LocalRunner, Progress, failure_message,
                                    job_log_text, job_progress)
from core.jobs.queue import ACTIVE, Job, JobQueue
from core.jobs.run_dir import RunDir
from core.jobs.worker import JOB_FILE

RAY_VERSION = "2.60.0"  # keep in step with pyproject.toml's "ray" extra
NAMESPACE = "smp-studio"
ACTOR_PREFIX = "smp-job-"
CONNECT_TIMEOUT_S = 10.0
RETRY_CONNECT_S = 30.0
SYNC_EVERY_S = 2.0
CALL_TIMEOUT_S = 30.0
MAX_PULL_BYTES = 64 * 2**20
LOOPBACK = ("127.0.0.1", "localhost", "::1")

# Runs in the worker's interpreter before the worker: ask Linux to SIGTERM this process when its
# parent (the actor) dies, and give up if the parent is already gone. Then the usual worker.
_LAUNCH = """\
import os, signal, sys
try:
    import ctypes
    ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
except Exception:
    pass
if os.getppid() != int(sys.argv[1]):
    sys.exit(5)
from core.jobs.worker import main
sys.exit(main(sys.argv[2:]))
"""


class RayUnavailableError(SMPError, ConnectionError):
    """The Ray cluster cannot be used: Ray is not installed, or the address does not answer."""

    def __init__(self, address: str, problem: str, hint: str = ""):
        self.address = address
        self.problem = problem
        hint = hint or ("Start the cluster (e.g. `ray start --head --port=6379` on the head node) or pass the "
                        "right --ray ADDRESS (host:port of the head's GCS, or ray://host:10001)")
        super().__init__(f"Ray cluster at {address}: {problem}. {hint}. The queue is unchanged: its Ray jobs keep "
                         f"their state and are picked up again once the cluster answers.")


def split_address(address: str) -> tuple[str, int | None]:
    """(host, port) of "host:port", "ray://host:port" or "[::1]:port"; port None when absent ("auto")."""
    a = address.strip()
    if "://" in a:
        a = a.split("://", 1)[1]
    a = a.split("/", 1)[0]
    if a.startswith("["):
        host, _, rest = a[1:].partition("]")
        port = rest.lstrip(":")
    elif a.count(":") == 1:
        host, port = a.split(":")
    else:
        host, port = a, ""
    try:
        return host, int(port) if port else None
    except ValueError:
        raise ConfigError(f"Ray address {address!r}: the port must be a number (host:port)") from None


H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"  # + empty SETTINGS


def probe(address: str, timeout: float) -> None:
    """Raise ``RayUnavailableError`` unless a gRPC (HTTP/2) server answers at the address.

    Ray's own connect retries for minutes against a port that accepts but stays silent, so
    this cheap check (the server's first SETTINGS frame) comes first. Skipped with RAY_USE_TLS.
    """
    host, port = split_address(address)
    if port is None:
        return
    try:
        with socket.create_connection((host, port), timeout=timeout) as sock:
            if os.environ.get("RAY_USE_TLS", "0").lower() in ("0", "", "false"):
                sock.sendall(H2_PREFACE)
                head = b""
                while len(head) < 9:
                    chunk = sock.recv(9 - len(head))
                    if not chunk:
                        break
                    head += chunk
                if len(head) < 9 or head[3] != 0x04:
                    raise RayUnavailableError(address, f"{host}:{port} answers, but not as a Ray head (no gRPC "
                                                       f"there; is it the dashboard or another service's port?)")
    except RayUnavailableError:
        raise
    except ConnectionRefusedError:
        raise RayUnavailableError(address, f"nothing listens on {host}:{port} (connection refused)") from None
    except socket.gaierror as exc:
        raise RayUnavailableError(address, f"unknown host {host!r} ({exc})") from None
    except (TimeoutError, socket.timeout):
        raise RayUnavailableError(address, f"no answer from {host}:{port} within {timeout:g} s") from None
    except OSError as exc:
        raise RayUnavailableError(address, f"cannot reach {host}:{port} ({exc})") from None


@contextlib.contextmanager
def keep_loopback(host: str):
    """While connecting to a cluster on this machine's loopback, keep Ray's node address 127.0.0.1.

    Ray replaces a loopback node address by the machine's outward address; a cluster started
    with the same patch (see tests/test_ray.py) lives on 127.0.0.1 only, and so must its drivers.
    """
    if host not in LOOPBACK:
        yield
        return
    from ray._private import services

    saved = services.resolve_ip_for_localhost, services.get_node_ip_address
    services.resolve_ip_for_localhost = lambda h: h
    services.get_node_ip_address = lambda address=None: "127.0.0.1"
    try:
        yield
    finally:
        services.resolve_ip_for_localhost, services.get_node_ip_address = saved


@contextlib.contextmanager
def _env(**values: str):
    """Set environment variables the user has not set, for the duration."""
    added = [k for k in values if k not in os.environ]
    for k in added:
        os.environ[k] = values[k]
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


class JobProcess:
    """Lives in a Ray actor on a cluster node: runs one job's worker process there and reports on it.

    Plain Python (``ray.remote`` wraps it lazily), so it is testable without a cluster.
    """

    def __init__(self, spec: dict, run_dir: str, grace: float = CANCEL_GRACE_SECONDS):
        from core.paths import PROJECT_ROOT

        self.run_dir = Path(run_dir)
        self.grace = float(grace)
        RunDir(self.run_dir).create()
        (self.run_dir / JOB_FILE).write_text(json.dumps(spec, indent=2), encoding="utf-8")
        threads = str(spec.get("torch_threads", 1))
        env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS=threads, MKL_NUM_THREADS=threads)
        env["PYTHONPATH"] = os.pathsep.join([str(PROJECT_ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        self._log = open(self.run_dir / WORKER_LOG, "ab")
        self.proc = subprocess.Popen([sys.executable, "-c", _LAUNCH, str(os.getpid()), str(self.run_dir)],
                                     cwd=PROJECT_ROOT, stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT, env=env, start_new_session=True)
        self.node = socket.gethostname()
        self.started = time.time()
        self.cancel_requested = False
        self.paused = False

    def _send(self, sig: int) -> bool:
        if self.proc.poll() is not None:
            return False
        try:
            os.killpg(self.proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            return False
        return True

    def signal(self, name: str) -> bool:
        """Send SIGSTOP / SIGCONT (pause, resume) to the worker's process group."""
        if name not in ("SIGSTOP", "SIGCONT"):
            raise ValueError(f"only SIGSTOP and SIGCONT are sent this way, not {name}")
        ok = self._send(getattr(signal, name))
        if ok:
            self.paused = name == "SIGSTOP"
        return ok

    def cancel(self) -> bool:
        """Ask the worker to stop (SIGTERM: it saves and returns); SIGKILL after the grace period."""
        self.cancel_requested = True
        self._send(signal.SIGCONT)
        ok = self._send(signal.SIGTERM)

        def escalate():
            try:
                self.proc.wait(self.grace)
            except subprocess.TimeoutExpired:
                self._send(signal.SIGKILL)

        threading.Thread(target=escalate, daemon=True).start()
        return ok

    def status(self, local_dir: str = "", known: dict | None = None) -> dict:
        """The worker's state; with ``known`` ({relative path: [size, mtime_ns]}) and a run folder
        other than ``local_dir``, also the files that changed since (``files``) and those gone (``removed``)."""
        rc = self.proc.poll()
        if rc is not None and not self._log.closed:
            self._log.close()
        out = {"rc": rc, "pid": self.proc.pid, "node": self.node, "run_dir": str(self.run_dir),
               "cancel_requested": self.cancel_requested, "paused": self.paused, "started": self.started}
        if known is not None and str(self.run_dir) != local_dir:
            out.update(self._changes(known))
        return out

    def _changes(self, known: dict) -> dict:
        files, present, budget = {}, set(), MAX_PULL_BYTES
        for p in sorted(self.run_dir.rglob("*")):
            if not p.is_file():
                continue
            rel = p.relative_to(self.run_dir).as_posix()
            present.add(rel)
            try:
                st = p.stat()
                key = [st.st_size, st.st_mtime_ns]
                if list(known.get(rel, ())) == key or (files and st.st_size > budget):
                    continue  # unchanged, or over this call's budget (the next call brings it)
                data = p.read_bytes()
            except OSError:
                continue  # removed meanwhile (a temporary file of an atomic write)
            files[rel] = (key[0], key[1], data)
            budget -= len(data)
        return {"files": files, "removed": sorted(set(known) - present)}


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
        self.address = str(address)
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
        self._ray = None
        self._owns_connection = False
        self._retry_at = 0.0
        self._actor_cls = None
        self._reset_jobs()

    def _reset_jobs(self) -> None:
        self._handles: dict[str, object] = {}
        self._inflight: dict[str, tuple[object, float, bool]] = {}
        self._answered: set[str] = set()
        self._manifest: dict[str, dict[str, list[int]]] = {}
        self._last_sync: dict[str, float] = {}
        self._cancelling: set[str] = set()
        self._waiting_note: dict[str, str] = {}

    # --- connection ---------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._ray is not None

    def connect(self) -> None:
        """Connect to the cluster (once); ``RayUnavailableError`` within about ``connect_timeout`` s."""
        if self._ray is not None:
            return
        try:
            self._connect()
        except RayUnavailableError as exc:
            self.last_error = exc
            self._retry_at = time.time() + self.retry_connect
            raise
        self.last_error = None

    def _connect(self) -> None:
        try:
            import ray
        except ImportError:
            raise RayUnavailableError(self.address, "Ray is not installed in this Python",
                                      f"Install it with `pip install -e '.[ray]'` (ray=={RAY_VERSION})") from None
        if ray.is_initialized():  # this process is already a driver (e.g. a script that called ray.init)
            self._ray, self._owns_connection = ray, False
            return
        probe(self.address, min(3.0, self.connect_timeout))
        host, _ = split_address(self.address)
        wait_s = str(max(1, int(self.connect_timeout)))
        try:
            with keep_loopback(host), _env(RAY_gcs_server_port_wait_time_s=wait_s, RAY_USAGE_STATS_ENABLED="0"):
                ray.init(address=self.address, namespace=self.namespace, log_to_driver=False,
                         logging_level="warning")
        except Exception as exc:
            with contextlib.suppress(Exception):
                ray.shutdown()
            first = (str(exc).strip().splitlines() or [""])[0][:300]
            raise RayUnavailableError(self.address, f"Ray could not connect ({type(exc).__name__}: {first})") from None
        self._ray, self._owns_connection = ray, True

    def _actor(self):
        if self._actor_cls is None:
            self._actor_cls = self._ray.remote(JobProcess)
        return self._actor_cls

    # --- the loop -----------------------------------------------------------------------
    def _mine(self) -> list[Job]:
        return [j for j in self.queue.with_status(*ACTIVE) if j.runner == self.RUNNER]

    def poll(self) -> None:
        """Watch running Ray jobs and start queued ones. Raises ``RayUnavailableError`` when the
        cluster cannot be reached (retried every ``retry_connect`` s, the same error raised once)."""
        if not self._mine() and not self.queue.next_to_start(self.RUNNER, self.max_concurrent):
            return
        if self._ray is None:
            if self.last_error is not None and time.time() < self._retry_at:
                return
            before = str(self.last_error) if self.last_error is not None else None
            try:
                self.connect()
            except RayUnavailableError as exc:
                if str(exc) == before:
                    return  # the same trouble as last time: said once, not every retry
                raise
        for job in self._mine():
            self._check(job)
        for job in self.queue.next_to_start(self.RUNNER, self.max_concurrent):
            self.start(job)

    def _handle(self, job: Job):
        h = self._handles.get(job.id)
        if h is None and job.runner_id:
            try:
                h = self._ray.get_actor(job.runner_id, namespace=self.namespace)
            except ValueError:
                return None
            self._handles[job.id] = h
        return h

    def _ask(self, job: Job, h) -> tuple[object, float, bool]:
        due = time.time() - self._last_sync.get(job.id, 0.0) >= self.sync_every
        known = self._manifest.setdefault(job.id, {}) if due else None
        ref = h.status.remote(job.run_dir, known)
        self._inflight[job.id] = (ref, time.time(), due)
        if due:
            self._last_sync[job.id] = time.time()
        return self._inflight[job.id]

    def _check(self, job: Job) -> None:
        ray = self._ray
        h = self._handle(job)
        if h is None:
            self._finish(job, None, gone=f"its Ray actor {job.runner_id!r} is gone from the cluster at "
                                         f"{self.address} (the cluster was restarted, or the node died)")
            return
        ref, sent, with_files = self._inflight.get(job.id) or self._ask(job, h)
        ready, _ = ray.wait([ref], timeout=0)
        if not ready:
            if job.id not in self._answered and time.time() - sent > 1.0:
                self.queue.set_message(job.id, self._waiting_message(job))
            return
        del self._inflight[job.id]
        try:
            info = ray.get(ref)
        except Exception as exc:  # RayActorError & co: the actor died or could not be created
            self._finish(job, None, gone=f"its Ray actor died: {_first_line(exc)}")
            return
        if with_files:
            self._apply(job, info)
        if job.id not in self._answered:
            self._answered.add(job.id)
            self.queue.set_message(job.id, f"on {info['node']} (pid {info['pid']})")
        if info["rc"] is None:
            return
        if info["run_dir"] != job.run_dir and not with_files:  # one last copy of everything it wrote
            try:
                self._apply(job, ray.get(h.status.remote(job.run_dir, self._manifest.setdefault(job.id, {})),
                                         timeout=CALL_TIMEOUT_S))
            except Exception as exc:
                self._finish(job, info["rc"], gone=f"its files could not be copied back: {_first_line(exc)}")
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
        note = self._waiting_note.get(job.id)
        if note is None:
            want = {"CPU": job.spec.cpus_needed, "GPU": float(job.spec.gpus)}
            try:
                have = self._ray.cluster_resources()
            except Exception:
                have = {}
            short = [f"it has {have.get(k, 0):g} {k}, the job asks {v:g}" for k, v in want.items()
                     if v > 0 and have.get(k, 0) < v]
            ask = ", ".join(f"{v:g} {k}" for k, v in want.items() if v > 0)
            note = (f"waiting: the cluster at {self.address} is too small ({'; '.join(short)}); add a node or "
                    f"cancel the job") if short else f"waiting for free resources ({ask}) on {self.address}"
            self._waiting_note[job.id] = note
        return note

    def _finish(self, job: Job, rc: int | None, cancelled: bool = False, gone: str = "") -> None:
        rd = RunDir(job.run_dir)
        status = rd.status()
        cancelled = cancelled or job.id in self._cancelling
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
        h = self._handles.get(job.id)
        if h is not None:
            with contextlib.suppress(Exception):
                self._ray.kill(h)
        self._forget(job.id)

    def _forget(self, job_id: str) -> None:
        for d in (self._handles, self._inflight, self._manifest, self._last_sync, self._waiting_note):
            d.pop(job_id, None)
        self._answered.discard(job_id)
        self._cancelling.discard(job_id)

    # --- control ------------------------------------------------------------------------
    def start(self, job: Job) -> None:
        self.connect()
        stamp = time.strftime("%Y%m%d-%H%M%S")
        folder = f"{stamp}-{job.name}-{job.id}"
        rd = RunDir(self.runs_root / folder)
        rd.create()
        spec = asdict(job.spec)
        (rd.path / JOB_FILE).write_text(json.dumps(spec, indent=2), encoding="utf-8")
        remote = rd.path if self.remote_runs_root is None else self.remote_runs_root / folder
        name = f"{ACTOR_PREFIX}{job.id}-{job.attempts + 1}"
        # Saved before the actor exists: a crash in between leaves a job whose actor is "gone", never a lost actor.
        self.queue.mark_running(job.id, str(rd.path), None, runner_id=name, message=f"submitted to {self.address}")
        opts = {"name": name, "namespace": self.namespace, "lifetime": "detached", "max_restarts": 0,
                "num_cpus": job.spec.cpus_needed, "num_gpus": float(job.spec.gpus)}
        if self.runtime_env:
            opts["runtime_env"] = self.runtime_env
        try:
            self._handles[job.id] = self._actor().options(**opts).remote(spec, str(remote), self.cancel_grace)
        except Exception as exc:
            self.queue.mark_done(job.id, "failed", f"cannot submit to the Ray cluster at {self.address}: "
                                 f"{type(exc).__name__}: {_first_line(exc)}")
            self._forget(job.id)

    def _call(self, job: Job, method: str, *args):
        self.connect()
        h = self._handle(job)
        if h is None:
            return None
        return self._ray.get(getattr(h, method).remote(*args), timeout=CALL_TIMEOUT_S)

    def pause(self, job_id: str) -> None:
        job = self.queue.get(job_id)
        if job.status == "running" and job.id in self._answered and self._call(job, "signal", "SIGSTOP"):
            self.queue.mark_paused(job_id, True)

    def resume(self, job_id: str) -> None:
        job = self.queue.get(job_id)
        if job.status == "paused" and self._call(job, "signal", "SIGCONT"):
            self.queue.mark_paused(job_id, False)

    def cancel(self, job_id: str) -> None:
        """Queued: cancelled at once. Not yet placed on a node: its actor is removed. Running or
        paused: the worker is asked to stop (SIGTERM), killed after the grace period."""
        job = self.queue.get(job_id)
        if job.status == "queued":
            self.queue.mark_done(job_id, "cancelled", "cancelled before it started")
            return
        if job.status not in ACTIVE:
            return
        self.connect()
        self._cancelling.add(job.id)
        h = self._handle(job)
        if h is None:
            self._finish(job, None)
            return
        if job.id not in self._answered:
            ref = self._inflight.get(job.id, (None,))[0] or h.status.remote(job.run_dir, None)
            ready, _ = self._ray.wait([ref], timeout=1.0)
            if not ready:  # still waiting for resources: nothing runs yet
                self._finish(job, None)
                return
        h.cancel.remote()

    def shutdown(self, stop_workers: bool = False, timeout: float = 15.0) -> None:
        """Disconnect (the jobs go on; the next runner picks them up), or stop the jobs first."""
        if stop_workers and self._ray is not None:
            for job in self._mine():
                with contextlib.suppress(Exception):
                    self.cancel(job.id)
            end = time.time() + timeout
            while self._mine() and time.time() < end:
                try:
                    self.poll()
                except SMPError:
                    break
                time.sleep(0.1)
            for job in self._mine():
                self._finish(job, None, cancelled=True)
        self._reset_jobs()
        if self._ray is not None and self._owns_connection:
            with contextlib.suppress(Exception):
                self._ray.shutdown()
        self._ray = None
        self._actor_cls = None

    # --- watching -----------------------------------------------------------------------
    def progress(self, job: Job) -> Progress:
        return job_progress(job)

    def log_text(self, job: Job, lines: int = 200) -> str:
        return job_log_text(job, lines)


def _first_line(exc: BaseException) -> str:
    lines = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
    return lines[0][:300] if lines else type(exc).__name__


class Runners:
    """Several runners behind one runner's interface: ``poll`` polls them all, every other call goes
    to the runner the job names (``JobSpec.runner``)."""

    def __init__(self, queue: JobQueue, *runners):
        self.queue = queue
        self.by_kind = {r.RUNNER: r for r in runners}

    @property
    def runners(self) -> tuple[str, ...]:
        return tuple(self.by_kind)

    def connect(self) -> None:
        """Connect every runner that has a cluster (``RayUnavailableError`` now, not at the first poll)."""
        for r in self.by_kind.values():
            if hasattr(r, "connect"):
                r.connect()

    def _of(self, job_id: str):
        job = self.queue.get(job_id)
        r = self.by_kind.get(job.runner)
        if r is None:
            raise ConfigError(f"job {job.name} runs on {job.runner!r}, and no {job.runner} runner is set up "
                              f"(for Ray: start with --ray ADDRESS)")
        return r

    def poll(self) -> None:
        first: SMPError | None = None
        for r in self.by_kind.values():
            try:
                r.poll()
            except SMPError as exc:  # one runner's trouble (an unreachable cluster) never stops the others
                first = first or exc
        if first is not None:
            raise first

    def start(self, job: Job) -> None:
        self._of(job.id).start(job)

    def pause(self, job_id: str) -> None:
        self._of(job_id).pause(job_id)

    def resume(self, job_id: str) -> None:
        self._of(job_id).resume(job_id)

    def cancel(self, job_id: str) -> None:
        job = self.queue.get(job_id)
        if job.status == "queued":
            self.queue.mark_done(job_id, "cancelled", "cancelled before it started")
        else:
            self._of(job_id).cancel(job_id)

    def shutdown(self, stop_workers: bool = False, timeout: float = 15.0) -> None:
        for r in self.by_kind.values():
            if isinstance(r, RayRunner):
                r.shutdown(stop_workers=stop_workers, timeout=timeout)
            else:
                r.shutdown(stop_workers=stop_workers)

    def progress(self, job: Job) -> Progress:
        return job_progress(job)

    def log_text(self, job: Job, lines: int = 200) -> str:
        return job_log_text(job, lines)


def make_runner(queue: JobQueue, runs_root: str | Path, ray_address: str | None = None, **ray_options):
    """The runner for a queue: a ``LocalRunner``, or with ``ray_address`` local + Ray behind ``Runners``."""
    local = LocalRunner(queue, runs_root)
    if not ray_address:
        return local
    return Runners(queue, local, RayRunner(queue, runs_root, ray_address, **ray_options))
