"""The node side of a Ray job: a Ray actor that runs one job's worker process and reports on it.

Architecture: ``JobProcess`` is plain Python; the Ray driver (``core.jobs.ray_driver``) wraps it
with ``ray.remote`` into a detached, named actor that reserves the job's CPUs and GPUs on some
node. There it starts the same worker as a local job, ``python -m core.jobs.worker RUN_DIR``, in
its own process group, and answers status calls: exit code, pid, node, and (for a run folder
not shared with the studio) the files that changed since the caller last looked. Pause and
resume are SIGSTOP/SIGCONT; cancel is SIGTERM, then SIGKILL after a grace period timed here, so
it happens even with no studio connected. The worker gets SIGTERM too if this actor dies (Linux
parent-death signal), so no orphan keeps training on resources Ray gave to someone else.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from core.jobs.local_runner import CANCEL_GRACE_SECONDS, WORKER_LOG
from core.jobs.run_dir import RunDir
from core.jobs.worker import JOB_FILE

MAX_PULL_BYTES = 64 * 2**20  # per status call; the next call brings the rest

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
