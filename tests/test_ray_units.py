"""The Ray runner's parts that need no cluster (and no Ray): runner choice in the queue, routing,
the node-side ``JobProcess`` with a real worker process, and the queue panel's Runner column."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core.errors import ConfigError
from core.jobs.local_runner import LocalRunner
from core.jobs.queue import JobQueue, JobSpec
from core.jobs.ray_actor import JobProcess
from core.jobs.ray_connect import split_address
from core.jobs.ray_runner import RayRunner
from core.jobs.runners import Runners, make_runner
from core.jobs.run_dir import RunDir
from core.paths import PROJECT_ROOT

SMOKE = "core.jobs.smoke:train"


def smoke(iterations=5, dt=0.05, **kw) -> JobSpec:
    return JobSpec(entry=SMOKE, iterations=iterations, extra={"seconds_per_iteration": dt}, **kw)


def test_runner_choice_is_validated_saved_and_loaded(tmp_path):
    with pytest.raises(ConfigError, match="runner"):
        JobSpec(runner="slurm")
    with pytest.raises(ConfigError, match="gpus"):
        JobSpec(gpus=-1)
    assert JobSpec(torch_threads=3).cpus_needed == 3 and JobSpec(cpus=0.5).cpus_needed == 0.5
    q = JobQueue(tmp_path / "q.json")
    job = q.add(JobSpec(runner="ray", gpus=0.5))
    q.mark_running(job.id, str(tmp_path / "run"), None, runner_id="smp-job-x-1")
    j2 = JobQueue(tmp_path / "q.json").get(job.id)
    assert (j2.runner, j2.spec.gpus, j2.runner_id, j2.pid) == ("ray", 0.5, "smp-job-x-1", None)
    # a queue file written before runners existed still loads: every job is local
    doc = json.loads((tmp_path / "q.json").read_text())
    for d in doc["jobs"]:
        d.pop("runner_id")
        for k in ("runner", "cpus", "gpus"):
            d["spec"].pop(k)
    (tmp_path / "old.json").write_text(json.dumps(doc))
    assert JobQueue(tmp_path / "old.json").jobs[0].runner == "local"


def test_each_runner_counts_and_starts_only_its_own_jobs(tmp_path):
    q = JobQueue(None, max_concurrent=1)
    r1 = q.add(JobSpec(runner="ray"))
    l1, l2 = q.add(JobSpec()), q.add(JobSpec())
    r2 = q.add(JobSpec(runner="ray"))
    assert q.next_to_start("local") == [l1] and q.next_to_start("ray", 0) == [r1, r2]
    q.mark_running(r1.id, "x", None)
    assert q.next_to_start("local") == [l1], "a Ray job does not take a local slot"
    assert q.next_to_start("ray", 1) == [] and q.next_to_start() == [], "no runner given: the old rule"
    assert l2.status == "queued"


def test_local_runner_leaves_ray_jobs_alone_and_routing(tmp_path):
    q = JobQueue(tmp_path / "q.json", max_concurrent=2)
    local = LocalRunner(q, tmp_path / "runs")
    remote = q.add(smoke(runner="ray"))
    mine = q.add(smoke(3))
    local.poll()
    assert remote.status == "queued" and mine.status == "running"
    runners = Runners(q, local)
    assert runners.runners == ("local",)
    q.mark_running(remote.id, "elsewhere", None, runner_id="smp-job-y-1")
    with pytest.raises(ConfigError, match="--ray"):
        runners.cancel(remote.id)
    assert remote.status == "running"
    local.cancel(remote.id)  # a local runner has no pid for it: nothing happens
    local.shutdown(stop_workers=True)
    assert remote.status == "running" and mine.status in ("finished", "cancelled")
    assert isinstance(make_runner(q, tmp_path / "runs"), LocalRunner)
    both = make_runner(q, tmp_path / "runs", "127.0.0.1:1")
    assert both.runners == ("local", "ray") and isinstance(both.by_kind["ray"], RayRunner)


def test_addresses():
    assert split_address("10.0.0.5:6379") == ("10.0.0.5", 6379)
    assert split_address("ray://head:10001") == ("head", 10001)
    assert split_address("[::1]:6379") == ("::1", 6379) and split_address("auto") == ("auto", None)
    with pytest.raises(ConfigError, match="port"):
        RayRunner(JobQueue(None), "runs", "head:sixty")


def wait(cond, timeout=30.0):
    end = time.time() + timeout
    while time.time() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError("timed out")


def test_job_process_runs_the_worker_and_reports_changed_files(tmp_path):
    spec = json.loads(json.dumps(smoke(400, dt=0.02).__dict__))
    p = JobProcess(spec, str(tmp_path / "node" / "run"), grace=5)
    assert p.status()["rc"] is None and "files" not in p.status(str(tmp_path / "node" / "run"), {})
    wait(lambda: RunDir(p.run_dir).metrics())
    first = p.status("elsewhere", {})
    assert {"job.json", "metrics.jsonl", "events.jsonl", "worker.log"} <= set(first["files"])
    known = {rel: [size, mt] for rel, (size, mt, _) in first["files"].items()}
    assert p.signal("SIGSTOP") and p.status()["paused"]
    time.sleep(0.2)
    again = p.status("elsewhere", known)
    assert "job.json" not in again["files"]  # unchanged files are not sent again
    assert p.signal("SIGCONT")
    with pytest.raises(ValueError):
        p.signal("SIGKILL")
    assert p.cancel()
    wait(lambda: p.status()["rc"] is not None)
    st = p.status()
    assert st["rc"] == 0 and st["cancel_requested"] and RunDir(p.run_dir).events()[-1]["stopped"] is True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal is Linux only")
def test_the_worker_stops_when_its_actor_process_dies(tmp_path):
    """The actor process is killed without a word: its worker gets SIGTERM and stops cleanly."""
    run = tmp_path / "run"
    code = ("import json, sys, time\n"
            "from core.jobs.ray_actor import JobProcess\n"
            f"p = JobProcess(json.loads(sys.argv[1]), {str(run)!r})\n"
            "print(p.proc.pid, flush=True)\n"
            "time.sleep(600)\n")
    spec = json.dumps(smoke(4000, dt=0.02).__dict__)
    host = subprocess.Popen([sys.executable, "-c", code, spec], cwd=PROJECT_ROOT, stdout=subprocess.PIPE, text=True)
    try:
        worker = int(host.stdout.readline())
        wait(lambda: RunDir(run).metrics())
    finally:
        host.send_signal(signal.SIGKILL)
        host.wait()
    wait(lambda: RunDir(run).status() == "finished", timeout=15)
    assert RunDir(run).events()[-1]["stopped"] is True
    wait(lambda: not Path(f"/proc/{worker}").exists() or
         Path(f"/proc/{worker}/stat").read_text().rsplit(")", 1)[-1].split()[0] == "Z", timeout=10)


def test_queue_panel_shows_each_jobs_runner(qtbot, tmp_path):
    from app.panels.job_dialog import JobDialog
    from app.panels.queue import COLUMNS, RUNNER_COLUMN, QueuePanel

    q = JobQueue(tmp_path / "q.json")
    q.set_running_allowed(False)
    q.add(smoke(3))
    q.add(smoke(3, runner="ray"))
    runners = Runners(q, LocalRunner(q, tmp_path / "runs"))
    p = QueuePanel(q, runners, poll_ms=50)
    qtbot.addWidget(p)
    assert COLUMNS[RUNNER_COLUMN] == "Runner"
    assert [p.model.data(p.model.index(r, RUNNER_COLUMN)) for r in (0, 1)] == ["local", "ray"]
    p.tick()
    assert p.ray_bar.isVisibleTo(p) and p.ray_state.text() == "1 Ray job(s) wait for a cluster address"
    errors, taken = [], []
    p.error.connect(errors.append)
    p.ray_address_changed.connect(taken.append)
    p.ray_address.setText("head:sixty")
    p.ray_connect.click()
    assert "port must be a number" in errors[0] and taken == [] and runners.ray is None  # nothing changed
    p.shutdown()
    bare = QueuePanel(q, LocalRunner(q, tmp_path / "runs"), poll_ms=50)
    qtbot.addWidget(bare)
    assert not bare.ray_bar.isVisibleTo(bare)  # a bare local runner has no cluster to choose
    bare.shutdown()
    dlg = JobDialog(runners=("local", "ray"))
    qtbot.addWidget(dlg)
    assert not dlg.gpus.isEnabled()
    dlg.runner.setCurrentText("ray")
    dlg.gpus.setValue(1)
    spec = dlg.base_spec()
    assert (spec.runner, spec.gpus, spec.cpus) == ("ray", 1.0, 0.0) and dlg.gpus.isEnabled()
    plain = JobDialog()
    qtbot.addWidget(plain)
    assert plain.runner.count() == 1  # no Ray cluster: local only


def test_the_helper_channel_carries_json_and_bytes_and_refuses_the_rest():
    """The Ray helper's wire: JSON with a run folder's files as raw bytes beside it; no pickles."""
    import socket

    from core.jobs.ray_driver import Channel, decode, encode

    blob = bytes(range(256)) * 4000  # ~1 MB: more than one recv
    msg = (7, True, {"rc": None, "node": "n1", "started": 1.5e9, "files": {"metrics.jsonl": (12, 3, blob),
                                                                         "é/x.bin": [0, 1, b""]},
                     "removed": ["a"], "nan": float("inf")})
    a, b = socket.socketpair()
    ca, cb = Channel(a), Channel(b)
    import threading

    sender = threading.Thread(target=ca.send, args=(msg, 10.0))  # a socket buffer holds less than 1 MB
    sender.start()
    got, deadline = [], time.monotonic() + 10
    while not got and time.monotonic() < deadline:
        got = cb.receive(0.5)
    sender.join()
    assert got == [[7, True, {"rc": None, "node": "n1", "started": 1.5e9,
                              "files": {"metrics.jsonl": [12, 3, blob], "é/x.bin": [0, 1, b""]},
                              "removed": ["a"], "nan": float("inf")}]]
    assert decode(encode({"$bytes_like": "text"})) == {"$bytes_like": "text"}
    for bad in ({1: "int key"}, {"$bytes": 0}, Path("x"), {"v": object()}):
        with pytest.raises(TypeError):
            encode(bad)
    ca.close()
    with pytest.raises(EOFError):
        cb.receive(1.0)
    cb.close()
    assert "pickle" not in (PROJECT_ROOT / "core/jobs/ray_driver.py").read_text().replace("pickles", "")
