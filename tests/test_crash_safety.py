"""Crash safety: kill -9 mid-save and a full disk never lose the last good file.

* A writer process saves a policy checkpoint, a prior checkpoint, the queue JSON, an SMP
  motion ``.npz`` and a DeepMimic clip over and over (each through ``core.files``' atomic
  writes); it is SIGKILLed at random moments, several times. After every kill each file loads
  and is one of the versions the writer completed.
* The real trainer (tiny config, a checkpoint every iteration) is SIGKILLed mid-run: every
  checkpoint left loads and rerunning resumes from the latest.
* The process that owns a queue (a ``LocalRunner`` with jobs queued and running) is SIGKILLed:
  a new queue object from the same JSON has every job with its state, and a new runner adopts
  the running workers, which finish.
* A full disk (a 1 MiB tmpfs mounted here; failure injection where mounting is not allowed)
  during a save: a ``SaveError`` naming the file, the previous file intact, no temp file left.
"""
from __future__ import annotations

import errno
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from core.errors import SMPError
from core.files import SaveError
from core.paths import PROJECT_ROOT

pytestmark = pytest.mark.timeout(180)
STATS: Counter = Counter()
KILLS = 5

WRITER = textwrap.dedent('''
    import json, sys, time
    from pathlib import Path
    import numpy as np, torch
    out = Path(sys.argv[1])
    torch.set_num_threads(1)
    from core.character.humanoid import humanoid
    from core.diffusion.checkpoint import save_prior
    from core.diffusion.denoiser import Denoiser, DenoiserConfig
    from core.diffusion.schedule import NoiseSchedule
    from core.jobs.queue import JobQueue, JobSpec
    from core.motion.deepmimic import save_deepmimic
    from core.motion.features import FeatureNormalizer, feature_layout
    from core.motion.motion import Motion
    from core.motion.storage import save_motion
    from core.rl.checkpoint import save_checkpoint
    from core.rl.config import TrainerConfig
    from core.rl.ppo import PPO
    spec = humanoid()
    cfg = TrainerConfig(reward="none", ppo={"actor_hidden": [256, 256], "critic_hidden": [256, 256]})
    ppo = PPO(200, 28, cfg.ppo)  # ~0.7 MB of weights: a save takes a few ms
    den = Denoiser(DenoiserConfig(width=32, layers=1, heads=2, mlp_ratio=2, time_channels=32))
    norm = FeatureNormalizer(np.zeros(114), np.ones(114))
    q = JobQueue(out / "queue.json")
    T = 300
    quat = np.zeros((T, spec.num_joints, 4)); quat[..., 0] = 1.0
    gen = torch.Generator()
    for i in range(1, 10**9):
        header = {"iteration": i, "samples": i, "config": cfg.to_dict(), "obs_size": 200, "act_size": 28}
        save_checkpoint(out / "policy.safetensors", ppo.state(), header, gen.get_state())
        save_prior(out / "prior.safetensors", model=den, ema=den, normalizer=norm, layout=feature_layout(spec),
                   schedule=NoiseSchedule(50), styles=[], data_summary={"i": i}, step=i)
        q.add(JobSpec(seed=len(q.jobs) + 1))
        m = Motion(fps=30.0, root_pos=np.full((T, 3), float(i)), root_rot=quat[:, 0], joint_rot=quat,
                   loop="clamp", name=f"v{i}", character_id=spec.character_id)
        save_motion(m, out / "clip.npz")
        save_deepmimic(m, out / "humanoid3d_clip.txt")
        print(i, flush=True)
''')


def _env():
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(PROJECT_ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


def _check_all_load(out: Path) -> dict:
    """Load every file the writer keeps rewriting; each must be a complete version."""
    from core.diffusion.checkpoint import load_prior
    from core.jobs.queue import JobQueue
    from core.motion.deepmimic import load_deepmimic
    from core.motion.storage import load_motion_npz
    from core.rl.checkpoint import load_checkpoint, load_policy

    header, _, _, _ = load_checkpoint(out / "policy.safetensors")
    load_policy(out / "policy.safetensors")
    prior = load_prior(out / "prior.safetensors")
    q = JobQueue(out / "queue.json")
    m = load_motion_npz(out / "clip.npz")
    dm = load_deepmimic(out / "humanoid3d_clip.txt")
    i_motion = int(m.name[1:])
    assert np.all(m.root_pos == i_motion)  # one whole version, not a mix
    assert dm.num_frames == m.num_frames
    seeds = [j.spec.seed for j in q.jobs]
    assert seeds == list(range(1, len(seeds) + 1)), "the queue lost or reordered jobs"
    return {"policy": header["iteration"], "prior": prior.meta["step"], "queue": len(seeds), "motion": i_motion}


def test_kill_9_mid_save_never_breaks_a_file(tmp_path):
    out = tmp_path / "files"
    out.mkdir()
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    rng = random.Random(1234)
    last_done = 0
    for k in range(KILLS):
        proc = subprocess.Popen([sys.executable, str(script), str(out)], cwd=PROJECT_ROOT, env=_env(),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            first = proc.stdout.readline()  # one full round written: every file exists
            assert first.strip(), proc.stderr.read()
            time.sleep(rng.uniform(0.0, 0.6))
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        STATS["kills"] += 1
        tmp_left = list(out.glob(".*.tmp"))
        STATS["kills_mid_write"] += bool(tmp_left)  # a kill inside atomic_open leaves its temp file
        got = _check_all_load(out)
        assert got["policy"] >= 1 and got["prior"] >= 1 and got["motion"] >= 1
        assert got["queue"] >= last_done  # jobs added before the kill are all still there
        last_done = got["queue"]
        STATS["files_checked"] += 5
        for t in tmp_left:  # litter of a killed writer: harmless, never read (opening the queue swept its own)
            t.unlink(missing_ok=True)
    print(f"\n[crash] {dict(STATS)}")


TRAIN_TOML = '''out = "{out}"
task = "target_speed"
reward = "none"
num_envs = 4
rollout_steps = 8
iterations = 1000
checkpoint_every = 1
keep_checkpoints = 3
threads = 1
[ppo]
actor_hidden = [64]
critic_hidden = [64]
'''


@pytest.mark.slow
def test_trainer_killed_mid_checkpoint_resumes(tmp_path):
    from core.jobs.run_dir import RunDir
    from core.rl.checkpoint import load_checkpoint, load_policy
    from core.rl.cli import train_main

    out = tmp_path / "run"
    p = tmp_path / "exp.toml"
    p.write_text(TRAIN_TOML.format(out=out))
    run = RunDir(out)
    proc = subprocess.Popen([sys.executable, "-m", "core.rl.cli", str(p)], cwd=PROJECT_ROOT, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 90
        while time.time() < deadline and len(run.list_checkpoints()) < 3:
            time.sleep(0.02)
        time.sleep(random.Random(7).uniform(0.0, 0.3))  # a checkpoint is written every iteration
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    STATS["trainer_kills"] += 1
    cks = run.list_checkpoints()
    assert cks, "no checkpoint before the kill"
    for it, ck in cks:
        header, _, _, _ = load_checkpoint(ck)
        assert header["iteration"] == it
        load_policy(ck)
    last = cks[-1][0]
    assert train_main(p, [f"iterations={last + 1}"]) == 0
    assert [r["iteration"] for r in run.metrics()] == list(range(1, last + 2))
    assert run.status() == "finished" and run.list_checkpoints()[-1][0] == last + 1


OWNER = textwrap.dedent('''
    import sys, time
    from core.jobs.local_runner import LocalRunner
    from core.jobs.queue import JobQueue, JobSpec
    root = sys.argv[1]
    q = JobQueue(root + "/queue.json", max_concurrent=2)
    r = LocalRunner(q, root + "/runs")
    extra = {"seconds_per_iteration": 0.05}
    for n in (30, 30, 3, 3):
        q.add(JobSpec(entry="core.jobs.smoke:train", iterations=n, extra=extra))
    done = q.add(JobSpec(entry="core.jobs.smoke:train", iterations=1, extra=extra))
    r.cancel(q.jobs[-1].id)  # one job already in a final state
    while len(q.with_status("running")) < 2:
        r.poll(); time.sleep(0.02)
    print("ready", flush=True)
    while True:
        r.poll(); time.sleep(0.02)
''')


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()[0] == "Z"
    except OSError:
        return True


def test_kill_9_of_the_queue_owner_keeps_the_queue(tmp_path):
    from core.jobs.local_runner import LocalRunner
    from core.jobs.queue import JobQueue

    script = tmp_path / "owner.py"
    script.write_text(OWNER)
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path)], cwd=PROJECT_ROOT, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
        before = json.loads((tmp_path / "queue.json").read_text())
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    STATS["queue_owner_kills"] += 1
    q = JobQueue(tmp_path / "queue.json")
    assert len(q.jobs) == 5
    statuses = [j.status for j in q.jobs]
    assert statuses[-1] == "cancelled" and statuses.count("running") == 2 and statuses.count("queued") == 2, statuses
    assert [j["id"] for j in before["jobs"]] == [j.id for j in q.jobs]
    pids = [j.pid for j in q.with_status("running")]
    assert all(p and not _gone(p) for p in pids), "the workers should outlive their owner"
    r = LocalRunner(q, tmp_path / "runs")
    try:
        end = time.time() + 60
        while time.time() < end and not all(j.status in ("finished", "failed", "cancelled") for j in q.jobs):
            r.poll()
            time.sleep(0.05)
        assert [j.status for j in q.jobs] == ["finished"] * 4 + ["cancelled"], [(j.status, j.message) for j in q.jobs]
    finally:
        r.shutdown(stop_workers=True)
        for p in pids:  # never leave a worker behind, even when the test fails
            if not _gone(p):
                os.kill(p, signal.SIGKILL)
    end = time.time() + 10
    while time.time() < end and not all(_gone(p) for p in pids):
        time.sleep(0.05)
    assert all(_gone(p) for p in pids)
    assert JobQueue(tmp_path / "queue.json").jobs[0].status == "finished"


# --- full disk ------------------------------------------------------------------------------
@pytest.fixture(params=["tmpfs", "injected"])
def tiny_disk(request):
    """A 1 MiB folder: a real tmpfs when this process may mount one; else (and in the "injected"
    variant) an ordinary folder where, once "full", every write fails with ENOSPC."""
    d = Path(tempfile.mkdtemp(prefix="smp-tinydisk-"))
    mounted = False
    if request.param == "tmpfs" and os.geteuid() == 0 and shutil.which("mount"):
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(d)],
                                 capture_output=True).returncode == 0
    try:
        yield d, mounted
    finally:
        if mounted:
            subprocess.run(["umount", str(d)], capture_output=True)
        shutil.rmtree(d, ignore_errors=True)


def _fill(d: Path, mounted: bool, monkeypatch) -> None:
    """Take the rest of the space (or make every further write fail as if it were gone)."""
    if mounted:
        fd = os.open(d / "filler", os.O_WRONLY | os.O_CREAT)
        try:
            for chunk in (65536, 4096, 1):
                try:
                    while True:
                        os.write(fd, b"\0" * chunk)
                except OSError as exc:
                    assert exc.errno == errno.ENOSPC
        finally:
            os.close(fd)
    else:
        import core.files

        def full(*_a):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        monkeypatch.setattr(core.files.os, "fsync", full)


def test_full_disk_during_saves_keeps_the_last_good_files(tiny_disk, monkeypatch, tmp_path):
    import torch

    from core.character.humanoid import humanoid
    from core.diffusion.checkpoint import load_prior, save_prior
    from core.diffusion.denoiser import Denoiser, DenoiserConfig
    from core.diffusion.schedule import NoiseSchedule
    from core.jobs.queue import JobQueue, JobSpec
    from core.motion.deepmimic import load_deepmimic, save_deepmimic
    from core.motion.features import FeatureNormalizer, feature_layout
    from core.motion.motion import Motion
    from core.motion.storage import load_motion_npz, save_motion
    from core.rl.checkpoint import load_checkpoint, save_checkpoint
    from core.rl.config import TrainerConfig
    from core.rl.ppo import PPO

    d, mounted = tiny_disk
    spec = humanoid()
    cfg = TrainerConfig(reward="none", ppo={"actor_hidden": [8], "critic_hidden": [8]})
    ppo = PPO(10, 3, cfg.ppo)
    gen = torch.Generator()
    den = Denoiser(DenoiserConfig(width=8, layers=1, heads=1, mlp_ratio=1, time_channels=8))
    norm = FeatureNormalizer(np.zeros(114), np.ones(114))

    def motion(T):
        q = np.zeros((T, spec.num_joints, 4))
        q[..., 0] = 1
        return Motion(fps=30.0, root_pos=np.zeros((T, 3)), root_rot=q[:, 0], joint_rot=q, loop="clamp",
                      name=f"t{T}", character_id=spec.character_id)

    def save_policy(path, it, big=False):
        p = PPO(10, 3, TrainerConfig(reward="none", ppo={"actor_hidden": [512], "critic_hidden": [8]}).ppo) if big else ppo
        save_checkpoint(path, p.state(), {"iteration": it, "config": cfg.to_dict(), "obs_size": 10, "act_size": 3},
                        gen.get_state())

    def save_pr(path, step, big=False):
        net = Denoiser(DenoiserConfig(width=64, layers=2, heads=2, mlp_ratio=2, time_channels=32)) if big else den
        save_prior(path, model=net, ema=net, normalizer=norm, layout=feature_layout(spec), schedule=NoiseSchedule(50),
                   styles=[], data_summary={}, step=step)

    queue = JobQueue(d / "queue.json")
    queue.add(JobSpec(seed=1))
    targets = {
        "policy": (lambda: save_policy(d / "policy.safetensors", 1), lambda: save_policy(d / "policy.safetensors", 2, True),
                   lambda: load_checkpoint(d / "policy.safetensors")[0]["iteration"], 1),
        "prior": (lambda: None, lambda: save_pr(d / "prior.safetensors", 2, True),
                  lambda: load_prior(d / "prior.safetensors").meta["step"], 1),
        "queue": (lambda: None, lambda: [queue.add(JobSpec(seed=s, extra={"pad": "x" * 2000})) for s in range(2, 40)],
                  lambda: len(JobQueue(d / "queue.json").jobs), 1),
        "motion_npz": (lambda: save_motion(motion(2), d / "clip.npz"), lambda: save_motion(motion(3000), d / "clip.npz"),
                       lambda: load_motion_npz(d / "clip.npz").num_frames, 2),
        "deepmimic": (lambda: save_deepmimic(motion(2), d / "humanoid3d_c.txt"),
                      lambda: save_deepmimic(motion(3000), d / "humanoid3d_c.txt"),
                      lambda: load_deepmimic(d / "humanoid3d_c.txt").num_frames, 2),
    }
    save_pr(d / "prior.safetensors", 1)
    for name, (good, _, _, _) in targets.items():
        good()
    _fill(d, mounted, monkeypatch)
    for name, (_, bad, check, expect) in targets.items():
        with pytest.raises(SaveError) as ei:
            bad()
        assert isinstance(ei.value, SMPError) and "previous file is kept" in str(ei.value), str(ei.value)
        assert check() == expect, f"{name}: the last good file was not kept"
        assert not [p for p in d.iterdir() if p.name.endswith(".tmp")], f"{name}: a temp file was left"
        STATS["full_disk_saves"] += 1
    STATS["full_disk_mode_tmpfs" if mounted else "full_disk_mode_injected"] += 1
    print(f"\n[crash] {dict(STATS)}")


# --- temp files a killed save left in a folder nobody locks ----------------------------------
HALF_WRITER = textwrap.dedent('''
    import sys, time
    from core.files import atomic_open
    with atomic_open(sys.argv[1]) as f:
        f.write(b"half a file")
        f.flush()
        print("mid-save", flush=True)
        time.sleep(600)
''')


def _half_save(tmp_path: Path, target: Path) -> subprocess.Popen:
    """A real process stopped in the middle of an atomic save of ``target``."""
    script = tmp_path / "half_writer.py"
    script.write_text(HALF_WRITER)
    proc = subprocess.Popen([sys.executable, str(script), str(target)], cwd=PROJECT_ROOT, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "mid-save", proc.stderr.read()
    return proc


def test_temps_of_killed_saves_in_unlocked_folders_are_swept_and_nothing_else(tmp_path):
    from core.files import STALE_AFTER_S, atomic_write_text, sweep_stale_temps
    from core.jobs.queue import JobQueue

    out = tmp_path / "exports"  # no folder lock here: the queue's folder, exported motions, copied-back runs
    out.mkdir()
    (out / "notes.json").write_text("v1")
    killed = _half_save(tmp_path, out / "notes.json")
    live = _half_save(tmp_path, out / "other.json")
    try:
        killed.send_signal(signal.SIGKILL)  # not reaped yet: a zombie counts as gone
        end = time.time() + 10
        while not _gone(killed.pid) and time.time() < end:
            time.sleep(0.02)
        left = sorted(p.name for p in out.glob(".notes.json.*.tmp"))
        assert len(left) == 1 and f".smp{killed.pid}-" in left[0], left  # the writer's pid is in the name
        live_temp = next(out.glob(".other.json.*.tmp"))
        old = time.time() - STALE_AFTER_S - 60
        planted = {  # name -> (age, should go)
            "notes.tmp": (old, False), ".hidden.tmp": (old, False), ".notes.json.abc.tmp": (old, False),
            ".other.json.smp1-00000000.abcdefgh.tmp": (time.time(), False),  # another host, writing now
            ".other.json.smp1-00000000.zyxwvuts.tmp": (old, True),  # another host, untouched for over an hour
            ".queue.json.k3j2h1g0.tmp": (time.time(), False),  # an older temp name without a writer: age decides
            ".queue.json.a1b2c3d4.tmp": (old, True),
        }
        for name, (mtime, _) in planted.items():
            (out / name).write_text("x")
            os.utime(out / name, (mtime, mtime))
        atomic_write_text(out / "notes.json", "v2")  # the next save of the same file sweeps its own
        assert (out / "notes.json").read_text() == "v2" and not list(out.glob(".notes.json.smp*.tmp"))
        JobQueue(out / "queue.json")  # a queue opening its folder sweeps the whole folder
        for name, (_, goes) in planted.items():
            assert (out / name).exists() != goes, name
        assert live_temp.exists(), "the temp of a save in progress was removed"
        STATS["stale_temps_swept"] += 1 + sum(goes for _, goes in planted.values())
        STATS["temps_kept"] += 1 + sum(not goes for _, goes in planted.values())
        live.send_signal(signal.SIGKILL)
        live.wait()
        assert sweep_stale_temps(out) == 1 and not live_temp.exists()  # its writer is gone now
        STATS["stale_temps_swept"] += 1
    finally:
        for p in (killed, live):
            p.kill()
            p.wait()
    print(f"\n[crash] {dict(STATS)}")


# --- the queue on a full disk: memory and file never disagree --------------------------------
def _fill_only(d: Path, mounted: bool, monkeypatch) -> None:
    """Fill ``d``; in the injected variant only writes under ``d`` fail (others go on as usual)."""
    if mounted:
        _fill(d, mounted, monkeypatch)
        return
    import core.files

    real = os.fsync

    def fsync(fd):
        if os.readlink(f"/proc/self/fd/{fd}").startswith(str(d)):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(core.files.os, "fsync", fsync)


def _worker_pids(runs: Path) -> list[int]:
    pids = []
    for p in Path("/proc").iterdir():
        try:
            cmd = (p / "cmdline").read_bytes()
        except OSError:
            continue
        if p.name.isdigit() and b"core.jobs.worker" in cmd and str(runs).encode() in cmd and not _gone(int(p.name)):
            pids.append(int(p.name))
    return pids


def test_queue_changes_that_cannot_be_saved_are_undone(tiny_disk, monkeypatch, tmp_path):
    from core.files import SaveError
    from core.jobs.local_runner import LocalRunner
    from core.jobs.queue import JobQueue, JobSpec

    d, mounted = tiny_disk
    smoke = JobSpec(entry="core.jobs.smoke:train", iterations=3, extra={"seconds_per_iteration": 0.05})
    q = JobQueue(d / "queue.json")
    a, b, c = q.add(smoke), q.add(JobSpec(seed=2, runner="ray")), q.add(JobSpec(seed=3, runner="ray"))
    q.mark_running(b.id, str(tmp_path / "b"), None)
    q.set_running_allowed(False)
    heard = []
    q.subscribe(heard.append)
    _fill_only(d, mounted, monkeypatch)

    def state(queue):
        return [j.to_dict() for j in queue.jobs], queue.max_concurrent, queue.running_allowed

    before, text = state(q), (d / "queue.json").read_text()
    changes = {
        "add job": lambda: q.add(JobSpec(seed=9)),
        "add a sweep of 2 jobs": lambda: q.add_sweep(JobSpec(), ["a"], [1, 2]),
        "remove job": lambda: q.remove(c.id),
        "move job": lambda: q.move(c.id, -2),
        "change how many jobs run at once": lambda: q.set_max_concurrent(4),
        "start": lambda: q.set_running_allowed(True),
        "mark it running": lambda: q.mark_running(a.id, str(tmp_path / "a"), 123),
        "note its message": lambda: q.set_message(b.id, "hello"),
        "mark it paused": lambda: q.mark_paused(b.id, True),
        "mark it finished": lambda: q.mark_done(b.id, "finished"),
        "mark it cancelled": lambda: q.mark_done(c.id, "cancelled"),
    }
    for what, change in changes.items():
        with pytest.raises(SaveError) as ei:
            change()
        msg = str(ei.value)
        assert f"could not {what}" in msg and "No space left on device" in msg and str(d / "queue.json") in msg, msg
        assert "undone" in msg
        assert state(q) == before, f"{what}: the queue in memory changed although its file did not"
        assert (d / "queue.json").read_text() == text and state(JobQueue(d / "queue.json")) == before
        STATS["queue_saves_refused"] += 1
    assert heard == [], "listeners heard of changes that never happened"
    assert [j for j in q.jobs] == [a, b, c] and b.status == "running", "the runners' Job objects are the same"

    # A runner on the same full disk: the worker it starts is stopped again, since the queue
    # cannot say it runs (else the next poll would start it twice); the job stays queued.
    runs = tmp_path / "runs"  # the run folders are on another disk; only the queue's is full
    q.running_allowed = True  # in memory only: the file cannot take it
    r = LocalRunner(q, runs)
    try:
        with pytest.raises(SaveError, match="could not mark it running"):
            r.poll()
        assert a.status == "queued" and a.pid is None and not _worker_pids(runs)
        assert not list(runs.iterdir()), "the refused start left a run folder"
        STATS["queue_saves_refused"] += 1
        monkeypatch.undo()
        if mounted:
            (d / "filler").unlink()
        end = time.time() + 30
        while a.status != "finished" and time.time() < end:
            r.poll()
            time.sleep(0.05)
        assert a.status == "finished" and JobQueue(d / "queue.json").get(a.id).status == "finished"
    finally:
        r.shutdown(stop_workers=True)
    assert not _worker_pids(runs)
    print(f"\n[crash] {dict(STATS)}")
