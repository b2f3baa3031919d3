"""One queue file, several processes: edits never save over each other, one process runs the jobs.

The studio, ``queue run`` and ``queue add`` from a shell open the same ``queue.json``. Two
``JobQueue`` objects on one file behave as two processes do (each holds its own open lock files,
and ``flock`` tells them apart); the tests with subprocesses check the same across real processes.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core.jobs.local_runner import LocalRunner
from core.errors import SMPError
from core.jobs.queue import JobGone, JobQueue, JobSpec, JobStateError

ROOT = Path(__file__).resolve().parent.parent
SMOKE = "core.jobs.smoke:train"


def smoke(iterations=5, dt=0.05, **kw) -> JobSpec:
    return JobSpec(entry=SMOKE, iterations=iterations, extra={"seconds_per_iteration": dt}, **kw)


def test_two_processes_edit_one_queue_without_losing_a_change(tmp_path):
    path = tmp_path / "queue.json"
    a, b = JobQueue(path), JobQueue(path)  # both opened before either changed anything
    heard = []
    a.subscribe(heard.append)
    ja = a.add(smoke(title="from_a"))
    jb = b.add(smoke(title="from_b"))  # b reads back a's job before it saves: a's is kept
    assert [j.title for j in (j.spec for j in JobQueue(path).jobs)] == ["from_a", "from_b"]
    assert [j.id for j in b.jobs] == [ja.id, jb.id]
    heard.clear()
    assert a.refresh() and [j.id for j in a.jobs] == [ja.id, jb.id] and heard == [None]
    assert not a.refresh()  # nothing new
    # An edit of a job object goes to that job as the file has it now, the other process's fields kept.
    b.move(jb.id, -1)
    a.set_message(ja.id, "hello")
    assert [j.id for j in JobQueue(path).jobs] == [jb.id, ja.id]
    assert JobQueue(path).get(ja.id).message == "hello"
    assert a.jobs[1] is ja  # the objects a's views hold are the ones it updated in place
    # A job removed by one process cannot be changed by the other: it says so, nothing is saved.
    b.refresh()
    b.remove(ja.id)
    with pytest.raises(JobGone, match="no job .*removed"):  # an SMPError: the panel says it in one line
        a.set_message(ja.id, "still there?")
    assert [j.id for j in JobQueue(path).jobs] == [jb.id]


def test_only_one_process_runs_the_jobs_and_the_next_takes_over(tmp_path):
    path = tmp_path / "queue.json"
    a, b = JobQueue(path), JobQueue(path)
    a.add(smoke())
    b.refresh()
    assert a.runs_here() and a.runs_elsewhere() == ""
    assert not b.runs_here() and b.next_to_start() == []
    assert f"process {os.getpid()}" in b.runs_elsewhere()
    a.release_runs()
    assert b.runs_here() and len(b.next_to_start()) == 1 and not a.runs_here()


def test_a_cancel_from_the_process_that_does_not_run_the_jobs_is_carried_out_by_the_one_that_does(tmp_path):
    path, runs = tmp_path / "queue.json", tmp_path / "runs"
    owner_q, other_q = JobQueue(path), JobQueue(path)
    owner, other = LocalRunner(owner_q, runs), LocalRunner(other_q, runs)
    try:
        job = owner_q.add(smoke(iterations=400, dt=0.05))
        end = time.time() + 30
        while owner_q.get(job.id).status != "running" and time.time() < end:
            owner.poll()
            time.sleep(0.05)
        other.poll()  # watches only: the owner runs the jobs
        assert other_q.get(job.id).status == "running" and not other_q.runs_here()
        other.cancel(job.id)
        assert JobQueue(path).get(job.id).cancel_requested
        while owner_q.get(job.id).status == "running" and time.time() < end:
            owner.poll()
            time.sleep(0.05)
        assert owner_q.get(job.id).status == "cancelled", owner_q.get(job.id)
        other.poll()
        assert other_q.get(job.id).status == "cancelled"
        owner_q.retry(job.id)
        assert not owner_q.get(job.id).cancel_requested  # a retried job runs to its end
    finally:
        owner.shutdown(stop_workers=True)
        other.shutdown(stop_workers=True)


def test_a_cancel_from_a_view_a_poll_behind_still_reaches_the_started_job(tmp_path):
    """The other process still shows the job queued when the owner has started it: its cancel asks the
    owner (no "cancelled before it started" over a running worker, which nothing would then stop)."""
    path, runs = tmp_path / "queue.json", tmp_path / "runs"
    owner_q, other_q = JobQueue(path), JobQueue(path)
    owner, other = LocalRunner(owner_q, runs), LocalRunner(other_q, runs)
    try:
        job = owner_q.add(smoke(iterations=400, dt=0.05))
        other_q.refresh()
        owner.poll()  # started
        assert owner_q.get(job.id).status == "running" and other_q.get(job.id).status == "queued"  # a poll behind
        other.cancel(job.id)
        assert JobQueue(path).get(job.id).status == "running" and JobQueue(path).get(job.id).cancel_requested
        end = time.time() + 30
        while owner_q.get(job.id).status == "running" and time.time() < end:
            owner.poll()
            time.sleep(0.05)
        assert owner_q.get(job.id).status == "cancelled" and owner._procs == {}  # its worker stopped and reaped
    finally:
        owner.shutdown(stop_workers=True)
        other.shutdown(stop_workers=True)


def test_a_job_cancelled_elsewhere_after_the_owner_looked_is_not_started(tmp_path):
    path, runs = tmp_path / "queue.json", tmp_path / "runs"
    owner_q, other_q = JobQueue(path), JobQueue(path)
    owner = LocalRunner(owner_q, runs)
    try:
        job = owner_q.add(smoke(iterations=400, dt=0.05))
        assert owner_q.runs_here() and owner_q.next_to_start() == [job]  # the owner is about to start it
        other_q.refresh()
        assert other_q.cancel_if_queued(job.id)  # ... when the other process cancels it
        with pytest.raises(JobStateError, match="not started"):
            owner.start(job)
        assert owner._procs == {} and owner_q.get(job.id).status == "cancelled"
        assert not list(runs.iterdir())  # the attempt's run folder went with it
        owner.poll()  # and a poll starts nothing
        assert owner_q.get(job.id).status == "cancelled" and owner._procs == {}
    finally:
        owner.shutdown(stop_workers=True)


def _holder(path: Path) -> subprocess.Popen:
    """Another process that runs the queue (it claims it and waits), as `queue run` or the studio would."""
    code = ("import sys, time; from core.jobs.queue import JobQueue; q = JobQueue(sys.argv[1]); "
            "assert q.runs_here(); print('ready', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    return proc


def _main(*args) -> subprocess.CompletedProcess:
    """``python main.py ARGS``: a shell's command, its own process."""
    return subprocess.run([sys.executable, str(ROOT / "main.py"), *args], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)


def test_queue_run_refuses_a_queue_another_process_runs_and_queue_add_still_adds(tmp_path):
    runs = tmp_path / "runs"
    path = runs / "queue.json"
    JobQueue(path).add(smoke())
    holder = _holder(path)
    try:
        mine = JobQueue(path)
        assert not mine.runs_here() and f"process {holder.pid}" in mine.runs_elsewhere()
        before = path.read_bytes()
        r = _main("queue", "--runs", str(runs), "run", "--poll-seconds", "0.05", "--max-concurrent", "7")
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert f"process {holder.pid}" in r.stderr and str(path) in r.stderr and "queue add" in r.stderr
        assert path.read_bytes() == before  # refused: nothing changed, not even the limit
        # a shell's `queue add` beside it, and one from here: both saved
        add = _main("queue", "--runs", str(runs), "add", "--task", "target_speed", "--w-prior", "0", "--seed", "7")
        assert add.returncode == 0, add.stderr
        mine.add(smoke(seed=8))
        assert [j.spec.seed for j in JobQueue(path).jobs] == [0, 7, 8]
        assert JobQueue(path).get(mine.jobs[0].id).status == "queued"  # nothing started it here
    finally:
        holder.kill()
        holder.wait()
    assert JobQueue(path).runs_here()  # the holder is gone: its claim went with it


def test_an_edit_waits_for_another_process_and_gives_up_with_a_message(tmp_path, monkeypatch):
    import fcntl

    from core.files import SaveError
    from core.jobs import queue as Q

    path = tmp_path / "queue.json"
    q = JobQueue(path)
    q.add(smoke())
    monkeypatch.setattr(Q, "LOCK_WAIT_S", 0.3)
    with open(q.lock_path, "a+b") as held:  # another process stopped in the middle of an edit
        fcntl.flock(held, fcntl.LOCK_EX)
        t = time.monotonic()
        with pytest.raises(SaveError, match="held the queue's lock"):
            q.add(smoke())
        assert time.monotonic() - t < 5
    assert len(JobQueue(path).jobs) == 1
    q.add(smoke())  # and once it lets go, edits go through
    assert len(JobQueue(path).jobs) == 2


def test_a_queue_file_of_the_first_format_still_loads(tmp_path):
    import json

    path = tmp_path / "queue.json"
    q = JobQueue(path)
    q.add(smoke())
    doc = json.loads(path.read_text())
    doc["version"] = 1
    for j in doc["jobs"]:
        del j["cancel_requested"]
    path.write_text(json.dumps(doc))
    assert not JobQueue(path).jobs[0].cancel_requested
    with pytest.raises(SMPError, match=r"jobs\[0\]\.cancel_requested.*true or false"):
        doc["jobs"][0]["cancel_requested"] = "yes"
        path.write_text(json.dumps(doc))
        JobQueue(path)


def test_the_studio_queue_shows_a_queue_run_elsewhere_and_takes_over_when_it_ends(qtbot, tmp_path):
    from app.panels.queue import QueuePanel

    path, runs = tmp_path / "queue.json", tmp_path / "runs"
    JobQueue(path)  # the folder
    holder = _holder(path)
    q = JobQueue(path)
    runner = LocalRunner(q, runs)
    panel = QueuePanel(q, runner, poll_ms=50)
    qtbot.addWidget(panel)
    try:
        job = panel.add_job(smoke(iterations=3))  # added here, while the other process runs the queue
        qtbot.waitUntil(lambda: "started by another process" in panel.summary.text(), timeout=5000)
        assert f"process {holder.pid}" in panel.summary.toolTip()
        qtbot.wait(300)
        assert job.status == "queued"  # not started here: that process starts the jobs
        holder.kill()
        holder.wait()
        qtbot.waitUntil(lambda: job.status == "finished", timeout=30000)  # this window took over
        assert "another process" not in panel.summary.text()
    finally:
        holder.kill()
        holder.wait()
        panel.shutdown()
        runner.shutdown(stop_workers=True)


def test_the_claim_names_its_holder_each_time_it_is_taken(tmp_path):
    path = tmp_path / "queue.json"
    a, b = JobQueue(path), JobQueue(path)
    for _ in range(3):  # claimed, given up, claimed again: one note, the current holder's
        assert a.runs_here()
        assert b.runs_elsewhere() == f"process {os.getpid()} ({' '.join(sys.argv)[:300]})"
        assert len(a.claim_path.read_text().splitlines()) == 1
        a.release_runs()


def test_a_poll_that_meets_a_job_changed_elsewhere_starts_the_next_and_tells_its_views(tmp_path, monkeypatch):
    """The owner's list of jobs to start is a refresh old: one of them was removed and one cancelled in
    another process meanwhile. Its poll starts the job that is still queued, and its views hear of both."""
    path, runs = tmp_path / "queue.json", tmp_path / "runs"
    owner_q, other_q = JobQueue(path, max_concurrent=3), JobQueue(path)
    owner = LocalRunner(owner_q, runs)
    try:
        gone, cancelled, kept = (owner_q.add(smoke(iterations=2)) for _ in range(3))
        assert owner_q.runs_here()
        other_q.refresh()
        other_q.remove(gone.id)
        assert other_q.cancel_if_queued(cancelled.id)
        heard = []
        owner_q.subscribe(heard.append)
        monkeypatch.setattr(owner_q, "refresh", lambda: False)  # the changes land after the poll's refresh
        owner.poll()
        monkeypatch.undo()
        assert [j.id for j in owner_q.jobs] == [cancelled.id, kept.id]
        assert owner_q.get(cancelled.id).status == "cancelled" and owner_q.get(kept.id).status == "running"
        assert None in heard  # the merged changes reached the views, the refused starts notwithstanding
        assert len(list(runs.iterdir())) == 1  # only the started job has a run folder
    finally:
        owner.shutdown(stop_workers=True)


def test_the_eta_of_a_job_is_its_own_iterations_time(tmp_path):
    """A branched (or resumed) run's first row here is at iteration 21001: its ETA comes from what its
    iterations take, not from the inherited ones' count."""
    import json

    from core.jobs.local_runner import job_progress
    from core.jobs.queue import Job

    run = tmp_path / "run"
    run.mkdir()
    rows = [{"iteration": i, "samples": i * 2048, "time_rollout": 0.4, "time_reward": 0.1, "time_update": 0.2}
            for i in range(21001, 21011)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    job = Job(id="j", spec=JobSpec(iterations=22000), status="running", run_dir=str(run), started=time.time() - 7)
    got = job_progress(job)
    assert got.iteration == 21010 and got.eta_seconds == pytest.approx(0.7 * 990)
