"""Bad input to the training queue: a clear one-line error naming the file, the field and what is expected,
never a traceback or a hang, and nothing already saved lost. Real files, real `main.py` processes; the
jobs that must run are smoke jobs (``core.jobs.smoke``: a real worker process, no PPO), so this takes seconds."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core.errors import ConfigError, DataError
from core.jobs.experiments import spec_from_experiment
from core.jobs.local_runner import LocalRunner
from core.jobs.queue import JobQueue, JobSpec
from core.jobs.run_dir import RunDir

ROOT = Path(__file__).resolve().parent.parent
PRIOR = "resources/demo/priors/walk_jog_run"  # styles jog, run, walk
SMOKE = "core.jobs.smoke:train"


def main(*args, cwd=ROOT, timeout=60):
    """``python main.py ARGS`` in ``cwd``; a hang fails the test at ``timeout``."""
    return subprocess.run([sys.executable, str(ROOT / "main.py"), *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def assert_clean_error(r, *named):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and r.stderr.splitlines()[-1].startswith("error: "), r.stderr
    for text in named:
        assert text in r.stderr, (text, r.stderr)


def smoke(iterations=5, dt=0.05) -> JobSpec:
    return JobSpec(entry=SMOKE, iterations=iterations, extra={"seconds_per_iteration": dt})


def wait_for(cond, runner: LocalRunner | None = None, timeout=30.0):
    end = time.time() + timeout
    while time.time() < end:
        if runner is not None:
            runner.poll()
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError("timed out")


# --- D15: a damaged queue.json ----------------------------------------------------------------------

def _set(path: list, value):
    def change(doc):
        *head, last = path
        for k in head:
            doc = doc[k]
        doc[last] = value
    return change


def _same_id(doc):
    doc["jobs"][1]["id"] = doc["jobs"][0]["id"]


DAMAGE = {  # case -> (the change, the field the error names, what it says is expected)
    "jobs_int": (_set(["jobs"], 5), "jobs", "must be a list of jobs, got 5"),
    "jobs_null": (_set(["jobs"], None), "jobs", "must be a list of jobs, got null"),
    "job_not_an_object": (_set(["jobs"], ["abc"]), "jobs[0]", 'must be a job (an object with'),
    "max_concurrent_str": (_set(["max_concurrent"], "abc"), "max_concurrent", "an integer >= 1), got \"abc\""),
    "max_concurrent_null": (_set(["max_concurrent"], None), "max_concurrent", "an integer >= 1), got null"),
    "max_concurrent_zero": (_set(["max_concurrent"], 0), "max_concurrent", "an integer >= 1), got 0"),
    "running_allowed_str": (_set(["running_allowed"], "false"), "running_allowed",
                            'must be true or false (the queue\'s start/stop switch), got "false"'),
    "pid_str": (_set(["jobs", 2, "pid"], "abc"), "jobs[2].pid", 'must be a process id'),
    "pid_negative": (_set(["jobs", 2, "pid"], -1), "jobs[2].pid", "must be a process id"),  # os.kill(-1): every process
    "duplicate_id": (_same_id, "jobs[1].id", "is also the id of jobs[0]; every job needs its own id"),
    "status": (_set(["jobs", 1, "status"], "weird"), "jobs[1].status", "must be one of ('queued'"),
    "created": (_set(["jobs", 0, "created"], "yesterday"), "jobs[0].created", "must be a time in seconds"),
    "spec_str": (_set(["jobs", 0, "spec"], "abc"), "jobs[0].spec", 'must be an object of job settings, got "abc"'),
    "seed_str": (_set(["jobs", 1, "spec", "seed"], "abc"), "jobs[1].spec.seed", 'must be an integer, got "abc"'),
    "entry_int": (_set(["jobs", 1, "spec", "entry"], 5), "jobs[1].spec.entry", "must be 'module:function', got 5"),
    "unknown_key": (_set(["jobs", 1, "bogus"], 1), "jobs[1]", "unknown field(s) ['bogus']"),
}


def damaged_queue(runs: Path, change) -> Path:
    """A queue of two finished jobs and one running on another machine (no pid), with ``change`` made to its file."""
    q = JobQueue(runs / "queue.json")
    for _ in range(3):
        q.add(smoke())
    for job in q.jobs[:2]:
        q.mark_running(job.id, str(runs / job.id), None)
        q.mark_done(job.id, "finished")
    q.mark_running(q.jobs[2].id, str(runs / q.jobs[2].id), None)
    doc = json.loads(q.path.read_text())
    change(doc)
    q.path.write_text(json.dumps(doc))
    return q.path


@pytest.mark.parametrize("case", list(DAMAGE))
def test_a_damaged_queue_file_is_refused_by_field_and_kept(tmp_path, case):
    change, where, expected = DAMAGE[case]
    path = damaged_queue(tmp_path / "runs", change)
    before = path.read_bytes()
    with pytest.raises(DataError) as err:
        JobQueue(path)
    assert err.value.where == where and str(path) in str(err.value) and expected in str(err.value)
    runs = str(tmp_path / "runs")
    for cmd in (["list"], ["run", "--poll-seconds", "0.05"], ["add", "--task", "target_speed", "--w-prior", "0"]):
        assert_clean_error(main("queue", "--runs", runs, *cmd), f"{path}, {where}: ", expected, "the file is left")
        # the user's jobs are in that file: it is never "repaired" by saving over it
        assert path.read_bytes() == before, cmd
    # no run folder, no temp file (the lock file beside it is the queue's own, from the edits that made it)
    assert sorted(p.name for p in path.parent.iterdir()) == ["queue.json", "queue.json.lock"]


def test_a_queue_file_saved_by_the_queue_loads_as_it_was(tmp_path):
    q = JobQueue(tmp_path / "queue.json", max_concurrent=3)
    q.add_sweep(smoke(), [], [4, 5])
    q.set_running_allowed(False)
    q2 = JobQueue(tmp_path / "queue.json")
    assert [j.to_dict() for j in q2.jobs] == [j.to_dict() for j in q.jobs]
    assert (q2.max_concurrent, q2.running_allowed) == (3, False)


# --- D16: queue run's options -----------------------------------------------------------------------

@pytest.mark.parametrize("option", ["--poll-seconds=-1", "--poll-seconds=nan", "--poll-seconds=inf",
                                    "--poll-seconds=0", "--poll-seconds=1e9", "--max-concurrent=0",
                                    "--max-concurrent=-2"])
def test_queue_run_refuses_an_option_out_of_range_before_starting_anything(tmp_path, option):
    q = JobQueue(tmp_path / "runs" / "queue.json")
    q.add(smoke(iterations=2))
    before = q.path.read_bytes()
    r = main("queue", "--runs", str(tmp_path / "runs"), "run", option)
    assert_clean_error(r, option.split("=")[0], "got")
    assert q.path.read_bytes() == before and JobQueue(q.path).jobs[0].status == "queued"


# --- H1: jobs `queue run` can never start -----------------------------------------------------------

def test_queue_run_on_a_stopped_queue_says_so_instead_of_waiting_for_ever(tmp_path):
    q = JobQueue(tmp_path / "runs" / "queue.json")
    q.add_sweep(smoke(iterations=2), [], [0, 1])
    q.set_running_allowed(False)  # the studio's "Run queue" switch, off
    before = q.path.read_bytes()
    r = main("queue", "--runs", str(tmp_path / "runs"), "run", "--poll-seconds", "0.05", timeout=30)
    assert_clean_error(r, "2 queued jobs", "stopped", "running_allowed", str(q.path), "Run queue")
    assert q.path.read_bytes() == before  # the switch stays as the user set it; nothing started


def test_a_stopped_queue_still_sees_its_running_job_to_the_end(tmp_path):
    q = JobQueue(tmp_path / "runs" / "queue.json")
    first = q.add(smoke(iterations=20, dt=0.05))
    second = q.add(smoke(iterations=2))
    runner = LocalRunner(q, tmp_path / "runs")
    runner.poll()  # starts the first (one at a time)
    runner.shutdown()  # the studio quits; its worker goes on
    q.set_running_allowed(False)
    try:
        r = main("queue", "--runs", str(tmp_path / "runs"), "run", "--poll-seconds", "0.05", timeout=60)
    finally:
        os.waitpid(first.pid, 0)  # this process started it
    assert_clean_error(r, "1 queued job waits", "stopped")
    assert "1 finished" in r.stdout and "watching the jobs that run" in r.stderr
    again = JobQueue(q.path)
    assert again.get(first.id).status == "finished" and again.get(second.id).status == "queued"


def test_queue_run_with_only_a_paused_job_left_says_so(tmp_path):
    q = JobQueue(tmp_path / "runs" / "queue.json")
    job = q.add(smoke(iterations=400, dt=0.02))
    runner = LocalRunner(q, tmp_path / "runs")
    wait_for(lambda: job.run_dir and RunDir(job.run_dir).metrics(), runner)
    runner.pause(job.id)
    runner.shutdown()
    try:
        r = main("queue", "--runs", str(tmp_path / "runs"), "run", "--poll-seconds", "0.05", timeout=30)
    finally:
        os.killpg(job.pid, signal.SIGKILL)
        os.waitpid(job.pid, 0)
    assert_clean_error(r, "1 job is paused", job.name, "resume")
    assert JobQueue(q.path).get(job.id).status == "paused"


def test_queue_run_without_ray_says_how_to_run_the_ray_jobs(tmp_path):
    runs = str(tmp_path / "runs")
    r = main("queue", "--runs", runs, "add", "--task", "target_speed", "--w-prior", "0", "--on-ray")
    assert r.returncode == 0, r.stderr
    r = main("queue", "--runs", runs, "run", "--poll-seconds", "0.05", timeout=30)
    assert_clean_error(r, "1 queued job is for a Ray cluster", "--ray ADDRESS")
    assert JobQueue(tmp_path / "runs" / "queue.json").jobs[0].status == "queued"


def test_queue_run_without_ray_says_it_cannot_watch_a_running_ray_job(tmp_path):
    runs = tmp_path / "runs"
    r = main("queue", "--runs", str(runs), "add", "--task", "target_speed", "--w-prior", "0", "--on-ray")
    assert r.returncode == 0, r.stderr
    doc = json.loads((runs / "queue.json").read_text())
    doc["jobs"][0].update(status="running", started=doc["jobs"][0]["created"])  # as a studio with Ray left it
    (runs / "queue.json").write_text(json.dumps(doc))
    r = main("queue", "--runs", str(runs), "run", "--poll-seconds", "0.05", timeout=30)
    assert_clean_error(r, "1 job is running on a Ray cluster", "--ray ADDRESS")


# --- D17: an experiment's path keys of the wrong type -----------------------------------------------

@pytest.mark.parametrize("key", ["recipe", "motion_dataset"])
def test_an_experiment_path_key_of_another_type_is_named(tmp_path, key):
    exp = tmp_path / "bad.toml"
    exp.write_text(f'{key} = 5\ntask = "target_speed"\nreward = "none"\nnum_envs = 2\niterations = 2\n')
    with pytest.raises(ConfigError, match=f"{key} must be a string, got 5") as err:
        spec_from_experiment(exp)
    assert str(exp) in str(err.value)
    for cmd in ("add", "sweep"):
        r = main("queue", "--runs", str(tmp_path / "runs"), cmd, "--experiment", str(exp))
        assert_clean_error(r, str(exp), f"{key} must be a string, got 5")
    assert not (tmp_path / "runs" / "queue.json").exists() or not JobQueue(tmp_path / "runs" / "queue.json").jobs


# --- D18: relative paths are stored as meant --------------------------------------------------------

def test_relative_prior_and_recipe_are_taken_from_the_folder_the_command_runs_in(tmp_path):
    shutil.copytree(ROOT / PRIOR, tmp_path / "p" / "wjr")
    (tmp_path / "r.json").write_text(json.dumps({"format": "smp-recipe", "version": 1, "prior": str(ROOT / PRIOR),
                                                 "root": {"kind": "style", "style": "walk"}}))
    job = ["--task", "target_speed", "--iterations", "2", "--envs", "2"]
    for given in (["--prior", "p/wjr"], ["--prior", PRIOR], ["--recipe", "r.json"]):
        r = main("queue", "--runs", "q", "add", *job, *given, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
    specs = [j.spec for j in JobQueue(tmp_path / "q" / "queue.json").jobs]
    # outside the project: absolute; inside it: relative to it, where the worker runs (and a Ray node's checkout)
    assert [(s.prior, s.recipe) for s in specs] == [(str((tmp_path / "p/wjr").resolve()), ""), (PRIOR, ""),
                                                     ("", str((tmp_path / "r.json").resolve()))]
    r = main("queue", "--runs", "q", "add", *job, "--prior", "nowhere", cwd=tmp_path)
    assert_clean_error(r, str((tmp_path / "nowhere").resolve()))  # the path the user meant, named


@pytest.mark.slow
def test_a_job_queued_with_relative_paths_trains_from_any_folder(tmp_path):
    """The audit's case end to end: a relative --prior and a relative --runs, from a folder not the project's."""
    shutil.copytree(ROOT / PRIOR, tmp_path / "p" / "wjr")
    r = main("queue", "--runs", "q", "add", "--task", "target_speed", "--prior", "p/wjr", "--iterations", "1",
             "--envs", "2", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = main("queue", "--runs", "q", "run", "--poll-seconds", "0.2", cwd=tmp_path, timeout=300)
    assert r.returncode == 0 and "1 finished" in r.stdout, r.stdout + r.stderr
    run_dir = Path(JobQueue(tmp_path / "q" / "queue.json").jobs[0].run_dir)
    assert run_dir.parent == (tmp_path / "q").absolute() and RunDir(run_dir).status() == "finished"


# --- sweeps -----------------------------------------------------------------------------------------

def test_a_sweep_counts_what_it_queued_and_drops_repeats(tmp_path):
    runs = str(tmp_path / "runs")
    r = main("queue", "--runs", runs, "sweep", "--task", "target_speed", "--w-prior", "0", "--seeds", "1", "1", "2")
    assert r.returncode == 0 and "queued 2 jobs (2 seeds)" in r.stdout, r.stdout + r.stderr
    r = main("queue", "--runs", runs, "sweep", "--task", "target_speed", "--prior", PRIOR,
             "--styles", "walk", "run", "walk", "--seeds", "3")
    assert r.returncode == 0 and "queued 2 jobs (2 styles x 1 seed)" in r.stdout, r.stdout + r.stderr
    jobs = JobQueue(tmp_path / "runs" / "queue.json").jobs
    assert [(j.spec.style, j.spec.seed) for j in jobs] == [("", 1), ("", 2), ("walk", 3), ("run", 3)]
    q = JobQueue(tmp_path / "q.json")
    assert [(j.spec.style, j.spec.seed) for j in q.add_sweep(smoke(), ["b", "a", "b"], [2, 1, 2])] == [
        ("b", 2), ("b", 1), ("a", 2), ("a", 1)]
