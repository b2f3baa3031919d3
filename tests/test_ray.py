"""Ray jobs in the training queue, against a real Ray cluster started here on 127.0.0.1.

The cluster (module fixture): ``ray start --head --block`` with 2 CPUs, a 150 MB object store,
no dashboard, in its own temp dir, every server on loopback (Ray's "loopback means the outward
address" rule is patched off in the head, as ``core.jobs.ray_driver.keep_loopback`` does for
the driver). Its finalizer stops it (SIGTERM to the ``ray start`` we started, then SIGKILL to
its process group). The runners under test never call Ray in this process (their driver is a
helper process); the ``inspect`` fixture connects this process too, to look at and kill actors
from outside. The tests skip where Ray is not installed, and fail under CI.
"""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

from conftest import in_ci
from core.jobs.local_runner import LocalRunner
from core.jobs.queue import JobQueue, JobSpec
from core.jobs.run_dir import RunDir

try:
    import ray  # noqa: F401
except ImportError:
    if in_ci():
        pytest.fail("Ray is not installed (CI installs the extra: pip install -e '.[test,ray]'); "
                    "CI is set, so this is a failure, not a skip", pytrace=False)
    pytest.skip("needs Ray: pip install -e '.[ray]'", allow_module_level=True)

from core.jobs.ray_connect import keep_loopback  # noqa: E402
from core.jobs.ray_runner import ACTOR_PREFIX, NAMESPACE, RayRunner, RayUnavailableError  # noqa: E402
from core.jobs.runners import Runners  # noqa: E402

SMOKE = "core.jobs.smoke:train"
TINY_PPO = {"rollout_steps": 8, "checkpoint_every": 1, "threads": 1,
            "ppo": {"actor_hidden": [32], "critic_hidden": [32]}}
HEAD = """\
import sys
import ray._private.services as services
services.resolve_ip_for_localhost = lambda host: host
services.get_node_ip_address = lambda address=None: "127.0.0.1"
from ray.scripts.scripts import main
sys.argv[0] = "ray"
sys.exit(main())
"""


def smoke(iterations=5, dt=0.05, **kw) -> JobSpec:
    return JobSpec(entry=SMOKE, iterations=iterations, extra={"seconds_per_iteration": dt, **kw.pop("extra", {})}, **kw)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(runner, cond, timeout=60.0, what=""):
    end = time.time() + timeout
    while time.time() < end:
        runner.poll()
        if cond():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out{' waiting for ' + what if what else ''}; jobs: "
                         f"{[(j.name, j.runner, j.status, j.message) for j in runner.queue.jobs]}")


@pytest.fixture(scope="module")
def cluster():
    """The address ("127.0.0.1:PORT") of a 2-CPU Ray head we start and stop."""
    temp = Path(tempfile.mkdtemp(prefix="smpray-", dir="/tmp"))  # short: Ray's socket paths must fit 107 chars
    port = free_port()
    env = dict(os.environ, RAY_AUTH_MODE="disabled", RAY_USAGE_STATS_ENABLED="0")
    env.pop("RAY_ADDRESS", None)
    log = open(temp / "head.log", "wb")
    proc = subprocess.Popen([sys.executable, "-c", HEAD, "start", "--head", "--block", "--node-ip-address=127.0.0.1",
                             f"--port={port}", "--num-cpus=2", "--num-gpus=0", "--object-store-memory=150000000",
                             "--include-dashboard=false", f"--temp-dir={temp}", "--disable-usage-stats"],
                            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)

    def stop():
        if proc.poll() is None:
            proc.terminate()  # `ray start --block` stops the cluster's processes on SIGTERM
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # whatever of our group is left
        except (ProcessLookupError, PermissionError):
            pass
        proc.wait()
        log.close()
        shutil.rmtree(temp, ignore_errors=True)

    try:
        end = time.time() + 90
        while b"Ray runtime started" not in (temp / "head.log").read_bytes():
            if proc.poll() is not None or time.time() > end:
                raise RuntimeError("the Ray head did not start:\n" + (temp / "head.log").read_text(errors="replace"))
            time.sleep(0.2)
        yield f"127.0.0.1:{port}"
    finally:
        import ray

        if ray.is_initialized():
            ray.shutdown()
        stop()


@pytest.fixture
def inspect(cluster):
    """This process as a second Ray driver, to list and kill the runners' actors from outside."""
    import ray

    if not ray.is_initialized():
        with keep_loopback("127.0.0.1"):
            ray.init(address=cluster, namespace=NAMESPACE, log_to_driver=False, logging_level="warning")
    return ray


def test_unreachable_address_fails_fast_and_the_queue_goes_on(tmp_path):
    address = f"127.0.0.1:{free_port()}"  # nothing listens there
    q = JobQueue(tmp_path / "queue.json")
    remote = q.add(smoke(3, runner="ray"))
    local = q.add(smoke(3))
    before = (tmp_path / "queue.json").read_text()
    ray_runner = RayRunner(q, tmp_path / "runs", address)
    t0 = time.time()
    with pytest.raises(RayUnavailableError) as err:
        wait_for(ray_runner, lambda: False, timeout=15, what="the connect to fail")  # poll() never blocks
    print(f"\n[ray] closed port: refused after {time.time() - t0:.2f} s")
    assert time.time() - t0 < 15
    msg = str(err.value)
    assert address in msg and "connection refused" in msg and "ray start" in msg and "queue is unchanged" in msg
    assert remote.status == "queued" and (tmp_path / "queue.json").read_text() == before
    runners = Runners(q, LocalRunner(q, tmp_path / "runs"), ray_runner)
    wait_for(runners, lambda: local.status == "finished", timeout=30, what="the local job")  # the rest goes on
    assert remote.status == "queued" and JobQueue(tmp_path / "queue.json").get(remote.id).status == "queued"
    runners.shutdown()


def test_a_port_that_is_not_ray_fails_fast(tmp_path):
    with socket.socket() as srv:  # accepts connections, never speaks
        srv.bind(("127.0.0.1", 0))
        srv.listen(4)
        address = f"127.0.0.1:{srv.getsockname()[1]}"
        r = RayRunner(JobQueue(None), tmp_path / "runs", address)
        t0 = time.time()
        with pytest.raises(RayUnavailableError, match=address.replace(".", r"\.")):
            r.connect()
        assert time.time() - t0 < 15


def _silent_http2_server():
    """A port that speaks just enough HTTP/2 (one SETTINGS frame) to pass the probe, then never
    answers: Ray's connect against it does not return by itself."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(16)
    held = []

    def serve():
        while True:
            try:
                c, _ = srv.accept()
            except OSError:
                return
            held.append(c)
            c.sendall(b"\x00\x00\x00\x04\x00\x00\x00\x00\x00")

    threading.Thread(target=serve, daemon=True).start()
    return srv, held


def test_a_head_that_never_answers_is_given_up_in_bounded_time_without_blocking(tmp_path):
    srv, held = _silent_http2_server()
    address = f"127.0.0.1:{srv.getsockname()[1]}"
    q = JobQueue(tmp_path / "queue.json")
    job = q.add(smoke(3, runner="ray"))
    before = (tmp_path / "queue.json").read_text()
    r = RayRunner(q, tmp_path / "runs", address, connect_timeout=4, retry_connect=60)
    try:
        t0, longest, polls = time.time(), 0.0, 0
        with pytest.raises(RayUnavailableError) as err:
            while time.time() - t0 < 30:
                t = time.time()
                try:
                    r.poll()
                finally:
                    longest = max(longest, time.time() - t)
                polls += 1
                time.sleep(0.02)
        took = time.time() - t0
        print(f"\n[ray] silent head: gave up after {took:.1f} s (connect_timeout 4 s), {polls} polls, "
              f"longest poll {1000 * longest:.0f} ms")
        assert 4 <= took < 4 + 3 + 2 and longest < 0.5, (took, longest)
        assert "no connection within" in str(err.value) and address in str(err.value)
        assert job.status == "queued" and (tmp_path / "queue.json").read_text() == before
        r.poll()  # the same trouble is said once, and nothing is retried before retry_connect
        assert r._driver is None and "retrying in" in r.state()
    finally:
        r.shutdown()
        srv.close()
        for c in held:
            c.close()


OWNER = """\
import sys, time
from core.jobs.ray_driver import RayDriver
d = RayDriver(sys.argv[1], "smp-studio", 60.0, sys.argv[2])
print(d.proc.pid, flush=True)
time.sleep(600)
"""


def test_the_driver_process_dies_with_its_owner(tmp_path):
    """kill -9 of the studio while its driver is stuck in Ray's connect leaves no helper behind."""
    from core.paths import PROJECT_ROOT

    srv, held = _silent_http2_server()
    env = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT))
    owner = subprocess.Popen([sys.executable, "-c", OWNER, f"127.0.0.1:{srv.getsockname()[1]}", str(tmp_path / "d.log")],
                             cwd=PROJECT_ROOT, env=env, stdout=subprocess.PIPE, text=True)
    try:
        helper = int(owner.stdout.readline())
        time.sleep(1.5)  # well inside ray.init by now
        assert _alive(helper)
        owner.send_signal(signal.SIGKILL)
        owner.wait()
        end = time.time() + 10
        while _alive(helper) and time.time() < end:
            time.sleep(0.05)
        assert not _alive(helper), "the Ray driver process outlived its owner"
    finally:
        owner.kill()
        owner.wait()
        srv.close()
        for c in held:
            c.close()


def test_a_killed_driver_process_is_one_error_then_a_reconnect(cluster, tmp_path):
    """Ray ends a driver's process when the GCS stays away; here that is the helper, never us."""
    q = JobQueue(tmp_path / "queue.json")
    r = RayRunner(q, tmp_path / "runs", cluster, retry_connect=0.5)
    job = q.add(smoke(2000, dt=0.05, runner="ray"))
    wait_for(r, lambda: job.message.startswith("on "), what="the job placed on a node")
    helper = r._driver.proc.pid
    os.kill(helper, signal.SIGKILL)
    with pytest.raises(RayUnavailableError) as err:
        wait_for(r, lambda: False, timeout=10, what="the lost driver to be noticed")
    assert "driver process" in str(err.value) and "SIGKILL" in str(err.value), str(err.value)
    assert job.status == "running", "the job itself is fine: its actor runs on"
    n = len(RunDir(job.run_dir).metrics())
    wait_for(r, lambda: r.connected and len(RunDir(job.run_dir).metrics()) > n, timeout=40,
             what="the reconnect and the job's progress")
    assert r._driver.proc.pid != helper
    wait_for(r, lambda: job.id in r._answered, what="the adopted job's first answer")  # pause needs a placed job
    r.pause(job.id)  # a request: "paused" once the node has stopped the worker
    wait_for(r, lambda: job.status == "paused", timeout=10, what="the pause")
    n = len(RunDir(job.run_dir).metrics())
    time.sleep(0.5)
    assert len(RunDir(job.run_dir).metrics()) == n, "a paused worker kept training"
    r.resume(job.id)
    wait_for(r, lambda: job.status == "running" and len(RunDir(job.run_dir).metrics()) > n, timeout=15,
             what="the resume")
    r.cancel(job.id)
    wait_for(r, lambda: job.status == "cancelled", timeout=30, what="the cancel after the reconnect")
    r.shutdown()


def test_the_studio_queue_panel_runs_ray_jobs_beside_local_ones(qtbot, cluster, inspect, tmp_path):
    """The panel's Ray row: a head that never answers leaves the GUI responsive and the queue as
    it was; the real cluster runs a Ray job beside a local one; the address is remembered."""
    from PySide6.QtCore import QElapsedTimer, QSettings, QTimer

    from app.panels.queue import RUNNER_COLUMN, QueuePanel
    from app.studio import RAY_ADDRESS_KEY, remember_ray_address, studio_runner

    settings = QSettings(str(tmp_path / "studio.ini"), QSettings.Format.IniFormat)
    q = JobQueue(tmp_path / "queue.json", max_concurrent=2)
    runners = studio_runner(q, tmp_path / "runs", settings, connect_timeout=3)
    panel = QueuePanel(q, runners, poll_ms=50)
    qtbot.addWidget(panel)
    remember_ray_address(panel, settings)
    errors: list[str] = []
    panel.error.connect(errors.append)
    assert panel.ray_bar.isVisibleTo(panel) and runners.ray is None
    remote = panel.add_job(smoke(4, runner="ray"))
    qtbot.waitUntil(lambda: "wait for a cluster address" in panel.ray_state.text(), timeout=5000)

    # 1. a head that never answers: the event loop keeps turning while the helper tries
    srv, held = _silent_http2_server()
    clock, gaps = QElapsedTimer(), [0]
    beat = QTimer()
    beat.timeout.connect(lambda: (gaps.append(clock.restart())))
    clock.start()
    beat.start(20)
    try:
        panel.ray_address.setText(f"127.0.0.1:{srv.getsockname()[1]}")
        t0 = time.time()
        panel.ray_connect.click()
        qtbot.waitUntil(lambda: "connecting" in panel.ray_state.text(), timeout=2000)
        qtbot.waitUntil(lambda: bool(errors), timeout=15000)
        took = time.time() - t0
    finally:
        beat.stop()
        srv.close()
        for c in held:
            c.close()
    print(f"\n[ray] panel: silent head given up after {took:.1f} s (connect_timeout 3 s); "
          f"longest event-loop gap {max(gaps)} ms")
    assert "no connection within" in errors[0] and took < 3 + 3 + 2
    assert max(gaps) < 500, f"the GUI froze for {max(gaps)} ms"
    assert remote.status == "queued" and JobQueue(tmp_path / "queue.json").get(remote.id).status == "queued"

    # 2. the real cluster: the Ray job and a local one run side by side
    panel.ray_address.setText(cluster)
    panel.ray_connect.click()
    assert settings.value(RAY_ADDRESS_KEY) == cluster
    qtbot.waitUntil(lambda: panel.ray_state.text().startswith("connected"), timeout=30000)
    local = panel.add_job(smoke(4))
    qtbot.waitUntil(lambda: remote.status == "finished" and local.status == "finished", timeout=60000)
    rows = {q.jobs[r].id: panel.model.data(panel.model.index(r, RUNNER_COLUMN)) for r in range(len(q.jobs))}
    assert rows == {remote.id: "ray", local.id: "local"}
    assert len(RunDir(remote.run_dir).metrics()) == 4 and "iteration" in runners.log_text(remote)
    assert errors == [errors[0]], errors

    # 3. the next session gets the address from the settings
    panel.shutdown()
    runners.shutdown()
    again = studio_runner(JobQueue(tmp_path / "queue.json"), tmp_path / "runs",
                          QSettings(str(tmp_path / "studio.ini"), QSettings.Format.IniFormat))
    assert again.ray is not None and again.ray.address == cluster and "ray" in again.runners
    again.shutdown()
    _wait_no_actors(inspect, again)


def _named_actors(ray) -> list[str]:
    return [a["name"] for a in ray.util.list_named_actors(all_namespaces=True)
            if a["namespace"] == NAMESPACE and a["name"].startswith(ACTOR_PREFIX)]


def test_ray_jobs_cancel_finish_and_survive_a_restart(cluster, inspect, tmp_path):
    """Copy-back mode: nodes write under node/, the runner copies into runs/ (same disk here)."""
    path, runs, node = tmp_path / "queue.json", tmp_path / "runs", tmp_path / "node"
    q = JobQueue(path)

    def make(queue):
        return Runners(queue, LocalRunner(queue, runs),
                       RayRunner(queue, runs, cluster, remote_runs_root=node, sync_every=0.3, cancel_grace=5))

    runners = make(q)
    victim = q.add(smoke(2000, dt=0.05, runner="ray", cpus=1))
    real = q.add(JobSpec(task="target_speed", num_envs=2, iterations=3, extra=TINY_PPO, runner="ray", cpus=1))
    local = q.add(smoke(4))
    t0 = time.time()
    runners.connect()  # blocking, as the headless queue does; poll() alone connects in the background
    print(f"\n[ray] connected to the local cluster (driver process started, ray.init) in {time.time() - t0:.1f} s")
    runners.poll()
    assert [j.status for j in (victim, real, local)] == ["running"] * 3
    assert victim.runner_id.startswith(ACTOR_PREFIX) and victim.pid is None and local.pid
    wait_for(runners, lambda: RunDir(victim.run_dir).metrics(), what="the victim's first metrics copied back")
    assert str(node) not in victim.run_dir and Path(victim.run_dir).parent == runs
    assert victim.message.startswith("on ") and "pid" in victim.message
    wait_for(runners, lambda: local.status == "finished", what="the local job")

    runners.shutdown()  # the studio quits; the Ray jobs go on
    q2 = JobQueue(path)
    runners2 = make(q2)
    v2, r2 = q2.get(victim.id), q2.get(real.id)
    assert v2.status == "running" and v2.runner_id == victim.runner_id and v2.run_dir == victim.run_dir
    n = len(RunDir(v2.run_dir).metrics())
    wait_for(runners2, lambda: len(RunDir(v2.run_dir).metrics()) > n + 3, what="the adopted job's new metrics")
    assert "iteration" in runners2.log_text(v2)
    runners2.cancel(v2.id)
    wait_for(runners2, lambda: v2.status == "cancelled", timeout=30, what="the cancel")
    assert RunDir(v2.run_dir).events()[-1].get("stopped") is True  # stopped cleanly through the callback

    wait_for(runners2, lambda: r2.status in ("finished", "failed"), timeout=120, what="the real training job")
    assert r2.status == "finished", r2.message + "\n" + runners2.log_text(r2)
    rd = RunDir(r2.run_dir)
    assert [m["iteration"] for m in rd.metrics()] == [1, 2, 3]
    assert rd.latest_checkpoint() is not None and rd.status() == "finished"
    assert runners2.progress(r2).fraction == 1.0
    _wait_no_actors(inspect, runners2)
    saved = JobQueue(path)
    assert [saved.get(j.id).status for j in (victim, real, local)] == ["cancelled", "finished", "finished"]
    runners2.shutdown()


def test_shared_folder_failures_and_a_job_too_big_for_the_cluster(cluster, inspect, tmp_path):
    q = JobQueue(tmp_path / "queue.json")
    r = RayRunner(q, tmp_path / "runs", cluster)
    big = q.add(smoke(3, runner="ray", gpus=1))
    ok = q.add(smoke(4, runner="ray"))
    bad = q.add(smoke(10, runner="ray", extra={"fail_at": 2}))
    wait_for(r, lambda: ok.status == "finished" and bad.status == "failed", what="the small jobs")
    assert "asked to fail at iteration 2" in bad.message
    assert len(RunDir(ok.run_dir).metrics()) == 4  # written straight into the shared run folder
    wait_for(r, lambda: "too small" in big.message, timeout=10, what="the waiting note")
    assert "GPU" in big.message and big.status == "running"
    r.cancel(big.id)
    wait_for(r, lambda: big.status == "cancelled", timeout=10, what="the cancel of the unplaced job")
    _wait_no_actors(inspect, r)
    r.shutdown()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()[0] != "Z"
    except (ProcessLookupError, FileNotFoundError):
        return False


def _wait_no_actors(ray, runner, timeout=10.0):
    """The runner removes a finished job's actor with a request to its driver; it lands soon after."""
    end = time.time() + timeout
    while _named_actors(ray) and time.time() < end:
        runner.poll()
        time.sleep(0.1)
    assert not _named_actors(ray), "finished jobs' actors must be removed"


def test_a_dead_actor_fails_its_job_and_leaves_no_worker_behind(cluster, inspect, tmp_path):
    ray = inspect
    q = JobQueue(tmp_path / "queue.json")
    r = RayRunner(q, tmp_path / "runs", cluster)
    job = q.add(smoke(2000, dt=0.05, runner="ray"))
    wait_for(r, lambda: job.message.startswith("on "), what="the job placed on a node")
    pid = int(job.message.rsplit("pid ", 1)[1].rstrip(")"))  # the node is this machine here
    assert _alive(pid)
    ray.kill(ray.get_actor(job.runner_id, namespace=NAMESPACE))  # the actor (or its node) dies
    wait_for(r, lambda: job.status == "failed", timeout=30, what="the failure")
    assert "actor" in job.message
    end = time.time() + 15
    while _alive(pid) and time.time() < end:  # Ray kills the actor's children; else the parent-death signal stops it
        time.sleep(0.1)
    assert not _alive(pid), "the worker of a dead actor kept running"
    r.shutdown()
