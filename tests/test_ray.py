"""Ray jobs in the training queue, against a real Ray cluster started here on 127.0.0.1.

The cluster (module fixture): ``ray start --head --block`` with 2 CPUs, a 150 MB object store,
no dashboard, in its own temp dir, every server on loopback (Ray's "loopback means the outward
address" rule is patched off in the head, as ``core.jobs.ray_runner.keep_loopback`` does for
the driver). Its finalizer stops it (SIGTERM to the ``ray start`` we started, then SIGKILL to
its process group). The tests skip where Ray is not installed, and fail under CI.
"""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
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

from core.jobs.ray_runner import ACTOR_PREFIX, NAMESPACE, RayRunner, RayUnavailableError, Runners  # noqa: E402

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


def test_unreachable_address_fails_fast_and_the_queue_goes_on(tmp_path):
    address = f"127.0.0.1:{free_port()}"  # nothing listens there
    q = JobQueue(tmp_path / "queue.json")
    remote = q.add(smoke(3, runner="ray"))
    local = q.add(smoke(3))
    before = (tmp_path / "queue.json").read_text()
    ray_runner = RayRunner(q, tmp_path / "runs", address)
    t0 = time.time()
    with pytest.raises(RayUnavailableError) as err:
        ray_runner.poll()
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


def _named_actors() -> list[str]:
    import ray

    return [a["name"] for a in ray.util.list_named_actors(all_namespaces=True)
            if a["namespace"] == NAMESPACE and a["name"].startswith(ACTOR_PREFIX)]


def test_ray_jobs_cancel_finish_and_survive_a_restart(cluster, tmp_path):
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
    assert not _named_actors(), "finished jobs' actors must be removed"
    saved = JobQueue(path)
    assert [saved.get(j.id).status for j in (victim, real, local)] == ["cancelled", "finished", "finished"]
    runners2.shutdown()


def test_shared_folder_failures_and_a_job_too_big_for_the_cluster(cluster, tmp_path):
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
    assert big.status == "cancelled"
    assert not _named_actors()
    r.shutdown()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()[0] != "Z"
    except (ProcessLookupError, FileNotFoundError):
        return False


def test_a_dead_actor_fails_its_job_and_leaves_no_worker_behind(cluster, tmp_path):
    import ray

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
