"""The training queue (Qt-free): specs, sweeps, persistence, and real worker processes.

Worker tests run the smoke entry (``core.jobs.smoke``: real process, real run folder, no PPO)
so they take seconds; one test checks that a missing trainer fails with a clear message.
"""
from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from core.errors import ConfigError, DataError
from core.jobs.local_runner import LocalRunner, read_last_row
from core.jobs.queue import JobQueue, JobSpec
from core.jobs.run_dir import RunDir

SMOKE = "core.jobs.smoke:train"


def smoke(iterations=5, dt=0.05, **kw) -> JobSpec:
    return JobSpec(entry=SMOKE, iterations=iterations, extra={"seconds_per_iteration": dt, **kw.pop("extra", {})}, **kw)


def wait_for(runner: LocalRunner, cond, timeout=30.0):
    end = time.time() + timeout
    while time.time() < end:
        runner.poll()
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out; jobs: {[(j.name, j.status, j.message) for j in runner.queue.jobs]}")


@pytest.fixture
def runner(tmp_path):
    q = JobQueue(tmp_path / "queue.json", max_concurrent=2)
    r = LocalRunner(q, tmp_path / "runs")
    yield r
    r.shutdown(stop_workers=True)


def test_spec_validation():
    with pytest.raises(ConfigError, match="num_envs"):
        JobSpec(num_envs=0)
    with pytest.raises(ConfigError, match="w_prior"):
        JobSpec(w_prior=-1)
    with pytest.raises(ConfigError, match="unknown job field"):
        JobSpec.from_dict({"tsak": "x"})
    with pytest.raises(ConfigError, match="job extra must be a table"):
        JobSpec(extra=["seed"])


def test_jobs_submitted_now_may_not_override_their_own_fields(tmp_path):
    """extra is applied last: a seed there made every job of a sweep one seed. Refused when a job is
    queued; a queue file holding such a job from before still loads."""
    from core.jobs.worker import trainer_config

    q = JobQueue(tmp_path / "q.json")
    with pytest.raises(ConfigError, match=r"job extra sets \['iterations', 'seed'\].*iterations, seed"):
        q.add(JobSpec(extra={"seed": 7, "iterations": 3, "ppo": {}}))
    with pytest.raises(ConfigError, match="job extra sets \\['seed'\\]"):
        q.add_sweep(JobSpec(extra={"seed": 7}), [], [0, 1])
    with pytest.raises(ConfigError, match="job seed must be an integer >= 0"):
        q.add(JobSpec(seed=-1))
    assert q.jobs == []
    old = q.add(JobSpec(seed=3)).to_dict()
    old["spec"]["extra"] = {"seed": 9}
    doc = json.loads((tmp_path / "q.json").read_text())
    doc["jobs"] = [old]
    (tmp_path / "q.json").write_text(json.dumps(doc))
    assert JobQueue(tmp_path / "q.json").jobs[0].spec.extra == {"seed": 9}
    # AMP through extra: the reward extra names, weighted by the job's w_prior.
    amp = trainer_config(JobSpec(w_prior=0.5, extra={"reward": "amp", "motion_dataset": "d.toml"}), tmp_path / "r")
    assert amp["reward"] == "amp" and amp["prior_weight"] == 0.5
    # a reward extra names is kept at weight 0, as `train --config` keeps it (GSI needs the SMP prior)
    zero = trainer_config(JobSpec(w_prior=0.0, extra={"reward": "amp"}), tmp_path / "r")
    assert (zero["reward"], zero["prior_weight"]) == ("amp", 0.0)
    assert trainer_config(JobSpec(prior="p.safetensors", w_prior=0.0), tmp_path / "r")["reward"] == "none"
    smp = trainer_config(JobSpec(prior="p.safetensors"), tmp_path / "r")
    assert smp["reward"] == "smp" and smp["prior_weight"] == 0.5
    assert trainer_config(JobSpec(), tmp_path / "r")["reward"] == "none"


def test_sweep_persistence_and_order(tmp_path):
    path = tmp_path / "q.json"
    q = JobQueue(path)
    seen = []
    q.subscribe(seen.append)
    jobs = q.add_sweep(JobSpec(task="locomotion", prior="p.safetensors"), ["happy", "sad"], [0, 1, 2])
    assert len(jobs) == 6 and {(j.spec.style, j.spec.seed) for j in jobs} == {(s, d) for s in ("happy", "sad")
                                                                                for d in (0, 1, 2)}
    assert len({j.sweep for j in jobs}) == 1 and seen
    q.move(jobs[-1].id, -10)
    q.set_max_concurrent(3)
    q2 = JobQueue(path)
    assert [j.id for j in q2.jobs] == [j.id for j in q.jobs] and q2.jobs[0].id == jobs[-1].id
    assert q2.max_concurrent == 3 and q2.jobs[0].spec == jobs[-1].spec
    assert [j.id for j in q2.next_to_start()] == [j.id for j in q2.jobs[:3]]
    q2.set_running_allowed(False)
    assert q2.next_to_start() == []
    assert not list(tmp_path.glob(".q.json.*")), "atomic write left a temp file"


def test_corrupt_queue_file_is_a_clear_error(tmp_path):
    p = tmp_path / "q.json"
    p.write_text("{not json")
    with pytest.raises(DataError, match="queue file"):
        JobQueue(p)


def test_smoke_job_runs_in_a_worker_process_and_finishes(runner):
    job = runner.queue.add(smoke(iterations=6))
    runner.poll()
    assert job.status == "running" and job.pid and job.pid != os.getpid()
    wait_for(runner, lambda: job.status in ("finished", "failed"))
    assert job.status == "finished", job.message
    rd = RunDir(job.run_dir)
    assert [e["event"] for e in rd.events()] == ["started", "finished"]
    assert len(rd.metrics()) == 6 and read_last_row(rd.metrics_file)["iteration"] == 6
    p = runner.progress(job)
    assert p.iteration == 6 and p.fraction == 1.0
    assert "iteration 6" in runner.log_text(job)
    assert json.loads((rd.path / "job.json").read_text())["entry"] == SMOKE


def _nice_of(pid: int) -> int:
    return os.getpriority(os.PRIO_PROCESS, pid)


def _autogroup_nice_of(pid: int) -> int | None:
    """The nice value of the process's autogroup (Linux: a worker's own session); None without autogroup."""
    try:
        if Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() != "1":
            return None
        return int(Path(f"/proc/{pid}/autogroup").read_text().split("nice")[-1])
    except (OSError, ValueError):
        return None


def test_workers_run_at_a_lower_priority_than_the_studio(tmp_path):
    """So the GUI and its render thread win the cores: a runner made with nice=N (the studio's:
    WORKER_NICE, 10) lowers its workers by N, and nice=0 (the default) keeps them level with the
    caller. Where Linux schedules sessions as autogroups, the worker's own session is lowered too
    (else its nice value changes nothing against the studio's session)."""
    lower = 10
    own = _nice_of(0)
    if own >= 19:
        pytest.skip("this test process already runs at the lowest priority")
    q = JobQueue(tmp_path / "queue.json", max_concurrent=2)
    lowered, level = LocalRunner(q, tmp_path / "runs", nice=lower), LocalRunner(q, tmp_path / "runs")
    try:
        assert level.nice == 0
        expected = min(19, own + lower)
        job = q.add(smoke(iterations=400, dt=0.02))
        lowered.poll()
        # The worker lowers itself first thing; at that priority on a busy machine the rest of its
        # start (torch's import) may take long, so this waits for the priority, not for training.
        wait_for(lowered, lambda: _nice_of(job.pid) != own and _autogroup_nice_of(job.pid) in (None, expected),
                 timeout=60)
        assert _nice_of(job.pid) == expected > own
        same = q.add(smoke(iterations=400, dt=0.02))
        level.start(same)
        wait_for(level, lambda: same.run_dir and RunDir(same.run_dir).metrics(), timeout=60)
        assert _nice_of(same.pid) == own
        assert _autogroup_nice_of(same.pid) in (None, 0)
    finally:
        lowered.shutdown(stop_workers=True)
        level.shutdown(stop_workers=True)
    with pytest.raises(ValueError, match="nice"):
        LocalRunner(q, tmp_path / "runs", nice=-1)


def test_missing_trainer_fails_with_its_reason(runner):
    job = runner.queue.add(JobSpec(entry="core.rl.no_such_trainer:train", iterations=1))
    wait_for(runner, lambda: job.status in ("finished", "failed"))
    assert job.status == "failed"
    assert "not available" in job.message and "no_such_trainer" in job.message


def test_trainer_exception_is_reported(runner):
    job = runner.queue.add(smoke(iterations=10, extra={"fail_at": 2}))
    wait_for(runner, lambda: job.status in ("finished", "failed"))
    assert job.status == "failed" and "asked to fail at iteration 2" in job.message


def test_killed_worker_fails_while_others_go_on(runner):
    victim = runner.queue.add(smoke(iterations=400, dt=0.05))
    other = runner.queue.add(smoke(iterations=20, dt=0.05))
    runner.poll()
    wait_for(runner, lambda: victim.run_dir and RunDir(victim.run_dir).metrics())
    os.kill(victim.pid, signal.SIGKILL)
    wait_for(runner, lambda: victim.status == "failed")
    assert "SIGKILL" in victim.message
    assert other.status in ("running", "finished")
    wait_for(runner, lambda: other.status == "finished")


def test_pause_resume_cancel_retry(runner):
    job = runner.queue.add(smoke(iterations=400, dt=0.02))
    wait_for(runner, lambda: job.run_dir and RunDir(job.run_dir).metrics())
    runner.pause(job.id)
    assert job.status == "paused"
    time.sleep(0.3)
    n = len(RunDir(job.run_dir).metrics())
    time.sleep(0.4)
    assert len(RunDir(job.run_dir).metrics()) == n, "a paused worker kept training"
    runner.resume(job.id)
    assert job.status == "running"
    wait_for(runner, lambda: len(RunDir(job.run_dir).metrics()) > n)
    runner.cancel(job.id)
    wait_for(runner, lambda: job.status == "cancelled")
    assert RunDir(job.run_dir).events()[-1].get("stopped") is True  # stopped cleanly via the callback
    first_dir = job.run_dir
    runner.queue.retry(job.id)
    assert job.status == "queued"
    runner.poll()
    assert job.status == "running" and job.run_dir != first_dir and job.attempts == 2


def test_running_job_is_adopted_after_a_restart(tmp_path):
    q = JobQueue(tmp_path / "q.json")
    r = LocalRunner(q, tmp_path / "runs")
    job = q.add(smoke(iterations=30, dt=0.05))
    r.poll()
    r.shutdown()  # the studio quits; the worker keeps going
    q2 = JobQueue(tmp_path / "q.json")
    r2 = LocalRunner(q2, tmp_path / "runs")
    j2 = q2.get(job.id)
    assert j2.status == "running" and j2.pid == job.pid
    r2.poll()
    assert j2.status == "running"
    wait_for(r2, lambda: j2.status != "running")
    assert j2.status == "finished", j2.message
    os.waitpid(job.pid, 0)  # reap it here: this process was its parent


TINY_PPO = {"rollout_steps": 8, "checkpoint_every": 1, "threads": 1,
            "ppo": {"actor_hidden": [32], "critic_hidden": [32]}}


@pytest.mark.slow
def test_tiny_real_training_job_finishes(runner):
    pytest.importorskip("core.rl.trainer")
    job = runner.queue.add(JobSpec(task="target_speed", num_envs=2, iterations=2, extra=TINY_PPO))
    wait_for(runner, lambda: job.status in ("finished", "failed"), timeout=180)
    assert job.status == "finished", job.message + "\n" + runner.log_text(job)
    rd = RunDir(job.run_dir)
    assert [r["iteration"] for r in rd.metrics()] == [1, 2]
    assert rd.latest_checkpoint() is not None
    assert rd.read_spec()["config"]["out"] == job.run_dir
