"""Soak: many tiny queue jobs (the smoke workload) in real worker processes, with faults.

Of the jobs, some finish, some are cancelled (queued, running, and paused), some are killed
with SIGKILL mid-run, some raise, and some of the failed ones are retried. At the end: every
job is in a final state that matches what was done to it, no worker process (or member of
its process group) survives, none is left a zombie, and no temp file is left in any run
folder or beside the queue file. Marked slow, but CI runs it; it takes well under a minute.
"""
from __future__ import annotations

import os
import signal
import time
from collections import Counter
from pathlib import Path

import pytest

from core.jobs.local_runner import LocalRunner
from core.jobs.queue import DONE, JobQueue, JobSpec
from core.jobs.run_dir import RunDir

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]
SMOKE = "core.jobs.smoke:train"
JOBS = 15
BUDGET_SECONDS = 60.0


def _spec(iterations: int, **extra) -> JobSpec:
    return JobSpec(entry=SMOKE, iterations=iterations, extra={"seconds_per_iteration": 0.02, **extra})


def _proc_stat(pid: int) -> tuple[str, int, int] | None:
    """(state, ppid, pgrp) of a live pid, or None."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()
    except OSError:
        return None
    return fields[0], int(fields[1]), int(fields[2])


def _survivors(pids: set[int]) -> list[tuple[int, str]]:
    """Processes that are (or belong to the process group of) a worker pid and still exist, zombies included."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        st = _proc_stat(int(entry))
        if st is None:
            continue
        state, ppid, pgrp = st
        pid = int(entry)
        if pid in pids or pgrp in pids:
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                cmd = b""
            if state == "Z" or b"core.jobs.worker" in cmd or pgrp in pids:
                out.append((pid, state))
    return out


def test_soak_many_jobs_with_cancels_and_kills(tmp_path):
    t_start = time.time()
    q = JobQueue(tmp_path / "queue.json", max_concurrent=3)
    runner = LocalRunner(q, tmp_path / "runs")
    plan: dict[str, str] = {}  # job id -> what we do to it
    kinds = ["finish", "finish", "kill", "cancel_running", "finish", "raise", "cancel_queued", "finish",
             "kill", "pause_cancel", "finish", "raise"]
    for i in range(JOBS):
        kind = kinds[i % len(kinds)]
        if kind == "raise":
            job = q.add(_spec(6, fail_at=2))
        elif kind in ("kill", "cancel_running", "pause_cancel"):
            job = q.add(_spec(400))  # long enough to be hit while it runs
        else:
            job = q.add(_spec(3 + i % 3))
        plan[job.id] = kind
    for jid, kind in plan.items():
        if kind == "cancel_queued":
            runner.cancel(jid)

    pids: set[int] = set()
    acted: set[str] = set()
    retried: set[str] = set()
    faults = Counter()
    end = t_start + BUDGET_SECONDS
    try:
        while time.time() < end:
            runner.poll()
            for job in q.jobs:
                if job.pid:
                    pids.add(job.pid)
                kind = plan[job.id]
                if job.status != "running" or job.id in acted or not job.run_dir or not RunDir(job.run_dir).metrics():
                    continue
                if kind == "kill":
                    os.kill(job.pid, signal.SIGKILL)
                    faults["sigkill"] += 1
                elif kind == "cancel_running":
                    runner.cancel(job.id)
                    faults["cancel_running"] += 1
                elif kind == "pause_cancel":
                    runner.pause(job.id)
                    runner.cancel(job.id)
                    faults["pause_then_cancel"] += 1
                else:
                    continue
                acted.add(job.id)
            # Retry two of the failed jobs (one raised, one killed): a fresh worker and run folder each.
            for job in q.with_status("failed"):
                if job.id not in retried and plan[job.id] in ("raise", "kill") and \
                        plan[job.id] not in {plan[r] for r in retried}:
                    retried.add(job.id)
                    q.retry(job.id)
                    if plan[job.id] == "kill":
                        acted.discard(job.id)  # and kill it again
            if all(j.status in DONE for j in q.jobs):
                break
            time.sleep(0.05)
    finally:
        runner.shutdown(stop_workers=True)

    elapsed = time.time() - t_start
    statuses = {j.id: j.status for j in q.jobs}
    assert all(s in DONE for s in statuses.values()), f"not all jobs ended in {elapsed:.0f} s: {statuses}"
    expected = {"finish": "finished", "kill": "failed", "raise": "failed",
                "cancel_running": "cancelled", "cancel_queued": "cancelled", "pause_cancel": "cancelled"}
    for job in q.jobs:
        assert job.status == expected[plan[job.id]], (plan[job.id], job.status, job.message)
        if plan[job.id] == "kill":
            assert "SIGKILL" in job.message
        if plan[job.id] == "raise":
            assert "asked to fail" in job.message
        assert job.attempts == (2 if job.id in retried else 0 if plan[job.id] == "cancel_queued" else 1)
    # The queue file agrees with the objects.
    q2 = JobQueue(tmp_path / "queue.json")
    assert [(j.id, j.status) for j in q2.jobs] == [(j.id, j.status) for j in q.jobs]

    # No orphan: every worker pid (and its process group) is gone, and reaped.
    deadline = time.time() + 5
    while time.time() < deadline and _survivors(pids):
        time.sleep(0.05)
    assert not _survivors(pids), f"workers left behind: {_survivors(pids)}"
    assert len(pids) >= JOBS - 2  # every started job (all but the queued-cancelled ones) had its own worker

    # No temp file anywhere under the queue folder (atomic writes clean up after themselves).
    leaked = [str(p) for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
    assert not leaked, leaked
    n_runs = len(list((tmp_path / "runs").iterdir()))
    counts = Counter(statuses.values())
    print(f"\n[soak] {JOBS} jobs, {n_runs} worker runs ({len(retried)} retries), faults {dict(faults)}, "
          f"final {dict(counts)}, {elapsed:.1f} s, 0 survivors, 0 temp files")
    assert elapsed < BUDGET_SECONDS
