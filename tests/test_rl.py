"""PPO trainer: end to end with a tiny prior, resume, learning checks, refusals, NaN rollback."""
from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from core.errors import ConfigError, MismatchError
from core.jobs.run_dir import RunDir
from core.rl import ppo as P
from core.rl.checkpoint import load_checkpoint, load_policy
from core.rl.config import TrainerConfig, load_trainer_config
from core.rl.trainer import TrainingError, train

TINY_PPO = dict(actor_hidden=[32, 32], critic_hidden=[32, 32])


def _save_tiny_prior(path, character_id=None, frame="heading", seed=0):
    from core.character.humanoid import humanoid
    from core.diffusion.checkpoint import save_prior
    from core.diffusion.denoiser import Denoiser, DenoiserConfig
    from core.diffusion.schedule import NoiseSchedule
    from core.motion.features import FeatureNormalizer, feature_layout

    torch.manual_seed(seed)
    layout = feature_layout(humanoid(), frame=frame)
    if character_id:
        layout = dataclasses.replace(layout, character_id=character_id)
    net = Denoiser(DenoiserConfig(width=32, layers=1, heads=2, mlp_ratio=2, time_channels=32)).eval()
    norm = FeatureNormalizer(mean=np.zeros(114), std=np.ones(114))
    return save_prior(path, model=net, ema=net, normalizer=norm, layout=layout, schedule=NoiseSchedule(50),
                      styles=[], data_summary={}, step=0)


@pytest.fixture(scope="module")
def tiny_prior(tmp_path_factory):
    return str(_save_tiny_prior(tmp_path_factory.mktemp("prior") / "prior.safetensors"))


def _cfg(out, **kw) -> TrainerConfig:
    base = dict(out=str(out), task="target_speed", num_envs=8, rollout_steps=16, iterations=2,
                checkpoint_every=1, threads=1, ppo=dict(TINY_PPO))  # 1 thread: fast on a busy 2-core box
    base.update(kw)
    return TrainerConfig(**base)


# --- end to end ----------------------------------------------------------------------------
def test_smp_training_end_to_end_and_resume(tmp_path, tiny_prior):
    cfg = _cfg(tmp_path / "run", prior=tiny_prior)
    seen = []
    res = train(cfg, callback=lambda row: seen.append(row) or True)
    assert res.iteration == 2 and [r["iteration"] for r in seen] == [1, 2]
    run = RunDir(cfg.out)
    rows = run.metrics()
    assert [r["iteration"] for r in rows] == [1, 2]
    for r in rows:
        for k in ("sps", "reward_total_mean", "reward_prior_mean", "critic_loss", "actor_loss", "sds_loss_t22"):
            assert np.isfinite(r[k]), k
        assert 0 < r["reward_prior_mean"] <= 1 and r["samples"] == r["iteration"] * 128
    assert [e["event"] for e in run.events()][0] == "started" and run.status() == "finished"
    assert run.read_spec()["config"]["prior_weight"] == 0.5
    code = run.read_spec()["code"]  # the commit it trained with, beside the seed that decides it
    assert set(code) == {"commit", "dirty"} and run.events()[0]["code"] == code
    if (Path(__file__).resolve().parent.parent / ".git").exists():  # a checkout, not an unpacked copy
        assert re.fullmatch(r"[0-9a-f]{40}", code["commit"]) and isinstance(code["dirty"], bool), code
    header, st, _, _ = load_checkpoint(run.latest_checkpoint())
    assert header["iteration"] == 2 and header["reward_state"]["inner"]["count"] == 2 * 128
    net, _ = load_policy(run.latest_checkpoint())
    assert all(torch.isfinite(v).all() for v in net.state_dict().values())

    # An evaluation of iteration 1 (main.py eval writes the same record): that checkpoint outlives the pruning.
    run.write_eval({"checkpoint": str(run.checkpoint_path(1)), "iteration": 1, "normalized_task_return": 0.1})
    # Rerun the same command with more iterations: continues at 3.
    res2 = train(dataclasses.replace(cfg, iterations=4), callback=lambda row: seen.append(row) or True)
    assert res2.iteration == 4 and [r["iteration"] for r in seen[2:]] == [3, 4]
    assert [r["iteration"] for r in run.metrics()] == [1, 2, 3, 4]
    assert "resumed" in [e["event"] for e in run.events()]
    # each start's cost (building the run, reading the checkpoint) is in the first row after it
    assert [r["time_setup"] > 0 for r in run.metrics()] == [True, False, True, False]
    mu = load_checkpoint(run.latest_checkpoint())[0]["reward_state"]["inner"]
    assert mu["count"] == 4 * 128  # the reward normalizer carried over
    assert [i for i, _ in run.list_checkpoints()] == [1, 2, 3, 4]  # keep_checkpoints = 3, and the evaluated one
    assert run.best_path.exists()

    # A different setting in the same folder is refused, naming it.
    with pytest.raises(MismatchError, match="num_envs"):
        train(dataclasses.replace(cfg, iterations=5, num_envs=4))


def test_overlapped_reward_scores_every_window_in_rollout_order(tmp_path, tiny_prior):
    """With overlap_reward the denoiser runs on slices of the rollout during the simulation; the
    concatenated losses must line up with the flattened windows. A stand-in loss that encodes
    each window's content (its mean) shows any misalignment."""
    from core.rl.trainer import Trainer

    cfg = _cfg(tmp_path / "run", prior=tiny_prior, rollout_steps=10, reward_chunk=24)  # slices of 3 steps
    tr = Trainer(cfg)
    seen_slices, got = [], {}
    model = tr.reward_model

    def fake_losses(w, seed=None):
        seen_slices.append(len(w))
        return np.repeat(w.reshape(len(w), -1).mean(axis=1, dtype=np.float64)[:, None], 3, axis=1)

    real_rewards = model.rewards

    def spy_rewards(windows, losses=None):
        got["windows"], got["losses"] = windows, losses
        return real_rewards(windows, losses=losses)

    model.losses, model.rewards = fake_losses, spy_rewards
    obs, _ = tr.env.reset()
    try:
        tr.iterate(obs)
    finally:
        tr.env.close()
        tr.scorer.shutdown()
    # ceil(24 / 8 envs) = 3 steps per slice, the rest at the end; scored in any order (the reward
    # thread from the front, the trainer's own thread from the back once the simulation is done)
    assert sorted(seen_slices) == [8, 24, 24, 24]
    want = got["windows"].reshape(len(got["windows"]), -1).mean(axis=1, dtype=np.float64)
    np.testing.assert_allclose(got["losses"][:, 0], want, rtol=1e-12)


def test_a_slice_scores_alike_on_the_reward_thread_and_the_trainers(tmp_path, tiny_prior):
    """After the rollout the trainer's thread takes back the slices the reward thread has not
    started. Each slice's noise comes from its own seed: the same losses whoever scores them."""
    import threading

    from core.rl.trainer import Trainer

    def losses(reward_thread_busy: bool):
        tr = Trainer(_cfg(tmp_path / f"run_{reward_thread_busy}", prior=tiny_prior, rollout_steps=6, reward_chunk=16))
        gate = threading.Event()
        try:
            if reward_thread_busy:  # every slice waits behind this: the trainer's thread scores them all
                tr.scorer.submit(gate.wait)
            obs, _ = tr.env.reset()
            _, roll = tr.rollout(obs)
            pending = roll["pending_losses"]
            if not reward_thread_busy:
                [f.result() for f, _, _ in pending]  # all scored by the reward thread
            out = tr._gather_losses(pending)
            taken = [f.cancelled() for f, _, _ in pending]
        finally:
            gate.set()
            tr.env.close()
            tr.scorer.shutdown()
        return out, taken

    here, taken_here = losses(True)
    there, taken_there = losses(False)
    assert len(taken_here) == 3 and all(taken_here) and not any(taken_there)  # 6 steps in slices of 2
    np.testing.assert_array_equal(here, there)
    assert here.shape == (6 * 8, 3) and np.isfinite(here).all()


def test_reward_overlap_off_scores_once_after_the_rollout(tmp_path, tiny_prior):
    from core.rl.trainer import Trainer

    tr = Trainer(_cfg(tmp_path / "run", prior=tiny_prior, overlap_reward=False))
    try:
        assert tr.scorer is None
        obs, _ = tr.env.reset()
        _, row = tr.iterate(obs)
    finally:
        tr.env.close()
    assert np.isfinite(row["reward_prior_mean"]) and row["sds_loss_t22"] > 0


def test_stop_from_callback_writes_checkpoint(tmp_path):
    cfg = _cfg(tmp_path / "run", reward="none", iterations=10, checkpoint_every=100)
    res = train(cfg, callback=lambda row: False)
    assert res.stopped and res.iteration == 1
    assert RunDir(cfg.out).latest_checkpoint().name == "iter_000001.safetensors"


def test_random_single_timestep_ablation(tmp_path, tiny_prior):
    cfg = _cfg(tmp_path / "run", prior=tiny_prior, iterations=1, random_single_timestep=True)
    row = train(cfg).last_metrics
    assert np.isfinite(row["sds_loss_single"]) and 0 < row["smp_reward_mean"] <= 1


# --- refusals ------------------------------------------------------------------------------
def test_bad_config_keys_are_named(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text('task = "target_speed"\nnum_envz = 4\n')
    with pytest.raises(ConfigError, match="num_envz"):
        load_trainer_config(p)
    p.write_text('[ppo]\nactor_lr = 1e-4\nclipp = 0.2\n')
    with pytest.raises(ConfigError, match="ppo.clipp"):
        load_trainer_config(p)
    with pytest.raises(ConfigError, match="bogus"):
        load_trainer_config(None, ["bogus=1"])
    cfg = load_trainer_config(None, ["iterations=7", "ppo.actor_lr=3e-4", "task=imitation", "reward=none"])
    assert cfg.iterations == 7 and cfg.ppo.actor_lr == 3e-4 and cfg.task_weight == 1.0
    with pytest.raises(ConfigError, match="unknown reward 'amp2'"):
        train(_cfg(tmp_path / "r", reward="amp2"))


def test_prior_for_another_character_is_refused(tmp_path):
    other = _save_tiny_prior(tmp_path / "other.safetensors", character_id="robot_v9")
    with pytest.raises(MismatchError, match="robot_v9"):
        train(_cfg(tmp_path / "run", prior=str(other)))


def test_world_frame_prior_needs_global_obs(tmp_path):
    """A prior of world-frame windows (single-clip imitation, the reference's global_obs) judges only
    an env that makes them, and the other way round; each refusal says which setting to change. A
    global_obs run evaluates in the env it trained in, and AMP reads its demos in the env's frame."""
    from core.rl.amp_reward import demo_windows
    from core.rl.evaluate import evaluate
    from core.rl.rewards import build_reward

    ds = tmp_path / "walk.toml"
    ds.write_text('name = "walk"\n[[clips]]\nfile = "embedded:humanoid3d_walk.txt"\n')
    imit = dict(task="imitation", state_init="reference", motion_dataset=str(ds), episode_seconds=1.0)
    world = str(_save_tiny_prior(tmp_path / "world.safetensors", frame="world"))
    with pytest.raises(MismatchError, match="global_obs = true"):
        train(_cfg(tmp_path / "a", prior=world, **imit))
    heading = str(_save_tiny_prior(tmp_path / "heading.safetensors"))
    with pytest.raises(MismatchError, match='frame = "world"'):
        train(_cfg(tmp_path / "b", prior=heading, global_obs=True, **imit))
    run = train(_cfg(tmp_path / "c", prior=world, global_obs=True, iterations=1, **imit))
    assert np.isfinite(run.last_metrics["smp_reward_mean"])
    out = evaluate(tmp_path / "c", episodes=2, num_envs=2, dtw_envs=1)
    assert 0 < out["dtw_position_error"] < 1.0
    with pytest.raises(ConfigError, match="global_obs"):
        _cfg(tmp_path / "d", global_obs="yes")
    with pytest.raises(ConfigError, match="goal observation"):  # target speed observes its goal by heading
        train(_cfg(tmp_path / "e", prior=world, global_obs=True))
    cfg = _cfg(tmp_path / "f", reward="amp", global_obs=True, **imit)
    from core.rl.trainer import build_env
    env = build_env(cfg, num_envs=2)
    amp = build_reward(cfg, env).amp
    x_world, _ = demo_windows(str(ds), env.spec, "world")
    assert amp.layout.frame == "world"
    np.testing.assert_allclose(amp.demo.numpy(), amp._slice(x_world), atol=1e-6)
    assert np.abs(amp._slice(demo_windows(str(ds), env.spec)[0]) - amp.demo.numpy()).max() > 1e-3
    env.close()


# --- non-finite update ---------------------------------------------------------------------
def test_nan_loss_is_skipped_and_rolled_back(tmp_path, monkeypatch):
    cfg = _cfg(tmp_path / "run", reward="none", iterations=3)
    real = P.actor_loss
    calls = {"n": 0}
    states = {}

    def poisoned(net, *a, **k):
        loss, *rest = real(net, *a, **k)
        calls["n"] += 1
        if calls["n"] == 3:  # inside iteration 1's actor epochs, after some real steps
            return (loss * float("nan"), *rest)
        return (loss, *rest)

    monkeypatch.setattr(P, "actor_loss", poisoned)

    def cb(row):
        states[row["iteration"]] = row
        return True

    res = train(cfg, callback=cb)
    assert res.iteration == 3
    assert states[1]["update_skipped"] and states[1]["nonfinite_updates"] == 1
    assert not states[2]["update_skipped"] and np.isfinite(states[2]["actor_loss"])
    run = RunDir(cfg.out)
    assert any(e["event"] == "nonfinite_update" for e in run.events())
    assert [i for i, _ in run.list_checkpoints()] == [2, 3]  # no checkpoint of the skipped iteration
    net, _ = load_policy(run.latest_checkpoint())
    assert all(torch.isfinite(v).all() for v in net.state_dict().values())

    monkeypatch.setattr(P, "actor_loss", lambda *a, **k: (torch.tensor(float("nan")),) * 5)
    with pytest.raises(TrainingError, match="non-finite"):
        train(dataclasses.replace(cfg, out=str(tmp_path / "run2"), max_rollbacks=1))
    assert RunDir(tmp_path / "run2").status() == "failed"


# --- PPO math and learning -----------------------------------------------------------------
def test_run_saved_before_a_new_setting_resumes(tmp_path, tiny_prior):
    """A checkpoint whose config predates a setting (here ppo.lr_schedule and friends) resumes when
    the new setting keeps its default, and is refused when the setting is changed."""
    cfg = _cfg(tmp_path / "run", prior=tiny_prior, iterations=1)
    train(cfg)
    run = RunDir(cfg.out)
    path = run.latest_checkpoint()
    header, st, rng, tensors = load_checkpoint(path)
    for k in ("lr_schedule", "desired_kl", "min_lr", "max_lr"):
        del header["config"]["ppo"][k]
    from core.rl.checkpoint import save_checkpoint
    save_checkpoint(path, st, header, rng, tensors)
    assert train(dataclasses.replace(cfg, iterations=2)).iteration == 2
    with pytest.raises(MismatchError, match="ppo"):
        train(dataclasses.replace(cfg, iterations=3, ppo=P.PPOConfig(**{**TINY_PPO, "lr_schedule": "adaptive_kl"})))


def test_trainer_learns_a_directly_controllable_task(tmp_path, monkeypatch):
    """A test task rewarding the right hand's height above the root: a few iterations must raise it."""
    from core.tasks import registry
    from core.tasks.base import Task

    class HandUp(Task):
        name = "test_hand_up"
        episode_seconds = 2.0

        def reward(self, frame):
            h = frame.body_pos[:, 5, 2] - frame.body_pos[:, 0, 2]  # right_hand over pelvis
            return np.clip(0.5 + h, 0.0, 1.0)

    monkeypatch.setitem(registry._TASKS, "test_hand_up", HandUp)
    rows = []
    cfg = _cfg(tmp_path / "run", task="test_hand_up", reward="none", num_envs=16, iterations=20,
               checkpoint_every=100, ppo=dict(TINY_PPO, action_std=0.2, actor_lr=3e-3, critic_lr=3e-3,
                                              actor_init="zero"))  # as measured below
    train(cfg, callback=lambda r: rows.append(r["reward_task_mean"]) or True)
    # Measured over 3 seeds: 0.68 -> 0.82..0.85; a learner that does nothing stays near 0.70.
    assert np.mean(rows[-3:]) > np.mean(rows[:2]) + 0.08, rows


# --- run folder ----------------------------------------------------------------------------
def test_run_dir_tells_whether_a_trainer_holds_it(tmp_path):
    """RunDir.locked reads the kernel's lock table: held while folder_lock is, free after, without taking it."""
    from core.files import FolderBusyError, folder_lock

    rd = RunDir(tmp_path / "run")
    assert rd.locked() is False  # no folder, no lock file
    with folder_lock(rd.path, "a training"):
        assert rd.locked() is True
        with pytest.raises(FolderBusyError):  # the lock is real: a second holder is refused
            with folder_lock(rd.path, "a training"):
                pass
    assert rd.locked() is False
    with folder_lock(rd.path, "a training"):
        assert rd.locked() is True  # asking did not take it: the holder still has it
    import os
    import socket
    (rd.path / ".lock").write_text(f"{os.getpid()} another-host")
    assert rd.locked() is None  # a shared folder locked elsewhere: this kernel cannot tell
    (rd.path / ".lock").write_text(f"{os.getpid()} {socket.gethostname()}")
    assert rd.locked() is None  # its taker alive here but no lock entry found (btrfs): not told "stopped"
    (rd.path / ".lock").write_text(f"999999999 {socket.gethostname()}")
    assert rd.locked() is False  # the taker is gone


def test_run_dir_ignores_torn_lines(tmp_path):
    run = RunDir(tmp_path)
    run.append_metrics({"iteration": 1, "x": float("nan")})
    with open(run.metrics_file, "a") as f:
        f.write('{"iteration": 2, "x"')
    assert run.metrics() == [{"iteration": 1, "x": None}]
    run.truncate_metrics(0)
    assert run.metrics() == []
    with pytest.raises(ValueError, match="unknown event"):
        run.event("exploded")


def test_run_dir_keeps_every_evaluation(tmp_path):
    run = RunDir(tmp_path)
    (tmp_path / "eval.json").write_text('{"checkpoint": "a", "iteration": 20, "score": 0.5}')  # before the history
    assert [e["iteration"] for e in run.evals()] == [20]
    run.write_eval({"checkpoint": "b", "iteration": 40, "score": float("nan")})
    run.write_eval({"checkpoint": "b", "iteration": 40, "score": 0.7})  # evaluated again, e.g. more episodes
    assert run.latest_eval() == {"checkpoint": "b", "iteration": 40, "score": 0.7}
    assert [(e["iteration"], e["score"]) for e in run.evals()] == [(20, 0.5), (40, None), (40, 0.7)]
    with open(run.evals_file, "a") as f:
        f.write('{"checkpoint": "c", "itera')  # an evaluation killed mid-write
    run.write_eval({"checkpoint": "d", "iteration": 60, "score": 0.9})
    assert [e["iteration"] for e in run.evals()] == [20, 40, 40, 60]  # the next one is not glued to the torn line


# --- evaluation and the CLI entry ----------------------------------------------------------
def test_evaluate_imitation_with_dtw(tmp_path):
    from core.rl.evaluate import evaluate

    ds = tmp_path / "walk.toml"
    ds.write_text('name = "walk"\n[[clips]]\nfile = "embedded:humanoid3d_walk.txt"\n')
    cfg = _cfg(tmp_path / "run", task="imitation", reward="none", iterations=1, state_init="reference",
               motion_dataset=str(ds), episode_seconds=1.0)
    train(cfg)
    out = evaluate(cfg.out, episodes=4, num_envs=2, dtw_envs=2)
    assert out["episodes"] >= 4 and 0 < out["episode_length"] <= 30
    assert out["normalized_task_return"] == 0.0  # imitation: only the prior rewards
    assert out["dtw_position_error"] is not None and 0 < out["dtw_position_error"] < 1.0
    # beside it, standing in the rest pose for as long: an untrained policy collapses, so the two differ
    assert 0.05 < out["dtw_standing_still"] < 0.2 and out["dtw_standing_still"] != out["dtw_position_error"]
    assert json.loads((tmp_path / "run" / "eval.json").read_text())["episodes"] == out["episodes"]
    assert [e["episodes"] for e in RunDir(tmp_path / "run").evals()] == [out["episodes"]]
    assert len((tmp_path / "run" / "evals.jsonl").read_text().splitlines()) == 1  # the history, not eval.json


def test_normalized_return_counts_a_fall_as_lost_time(tmp_path):
    """An untrained policy falls within a second of a 4 s episode: its normalized task return (return
    over the full episode's 120 steps) must be far below its mean reward over the steps it lived."""
    from core.rl.evaluate import evaluate

    cfg = _cfg(tmp_path / "run", reward="none", iterations=1, episode_seconds=4.0,
               ppo=dict(TINY_PPO, actor_init="zero"))  # mid-range targets: it squats and falls
    train(cfg)
    out = evaluate(cfg.out, episodes=4, num_envs=4)
    assert out["fall_rate"] == 1.0 and out["episode_length"] < 60
    assert out["normalized_task_return"] < 0.6 * out["task_reward_per_step"], out
    assert out["normalized_task_return"] > 0


def test_evaluate_starts_a_gsi_run_from_prior_states(tmp_path, tiny_prior, monkeypatch):
    """A policy trained from GSI states is evaluated from GSI states of its own prior, not the rest pose."""
    from core.prior import gsi as G
    from core.rl.evaluate import evaluate

    cfg = _cfg(tmp_path / "run", prior=tiny_prior, state_init="gsi", gsi_size=8, iterations=1, episode_seconds=1.0)
    train(cfg)
    made = []
    real = G.GSIBuffer.__init__

    def spy(self, *a, **k):
        real(self, *a, **k)
        made.append(self)

    monkeypatch.setattr(G.GSIBuffer, "__init__", spy)
    out = evaluate(cfg.out, episodes=2, num_envs=2)
    assert len(made) == 1 and made[0].generated >= 2 and out["episodes"] >= 2


def test_evaluate_getup_reports_success(tmp_path):
    from core.rl.evaluate import evaluate

    cfg = _cfg(tmp_path / "run", task="getup", reward="none", iterations=1, episode_seconds=0.5,
               task_config={"fallen_count": 8})
    train(cfg)
    out = evaluate(cfg.out, episodes=4, num_envs=4)
    assert out["success_rate"] is not None and 0 <= out["success_rate"] <= 1
    assert 0 <= out["normalized_task_return"] <= 1


def test_train_main_cli(tmp_path, capsys):
    from core.rl.cli import eval_main, train_main

    p = tmp_path / "exp.toml"
    p.write_text(f'out = "{tmp_path / "run"}"\ntask = "target_speed"\nreward = "none"\nnum_envs = 4\n'
                 f'rollout_steps = 8\niterations = 1\nthreads = 1\n[ppo]\nactor_hidden = [16]\ncritic_hidden = [16]\n')
    assert train_main(p, ["iterations=2"]) == 0
    assert [r["iteration"] for r in RunDir(tmp_path / "run").metrics()] == [1, 2]
    assert train_main(p, ["num_envz=3"]) == 2
    assert "num_envz" in capsys.readouterr().err
    assert eval_main(tmp_path / "run", episodes=2) == 0


def test_kill_9_then_rerun_resumes(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time as _time

    from core.rl.cli import train_main

    out = tmp_path / "run"
    p = tmp_path / "exp.toml"
    p.write_text(f'out = "{out}"\ntask = "target_speed"\nreward = "none"\nnum_envs = 4\nrollout_steps = 8\n'
                 f'iterations = 1000\ncheckpoint_every = 2\nthreads = 1\n[ppo]\nactor_hidden = [16]\ncritic_hidden = [16]\n')
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.Popen([sys.executable, "-m", "core.rl.cli", str(p)], cwd=root,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    run = RunDir(out)
    try:
        deadline = _time.time() + 60
        while _time.time() < deadline and len(run.list_checkpoints()) < 2:
            _time.sleep(0.1)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    last = run.list_checkpoints()[-1][0]
    assert last >= 4 and run.status() == "running"  # killed: no finished event
    assert train_main(p, [f"iterations={last + 2}"]) == 0
    its = [r["iteration"] for r in run.metrics()]
    assert its == list(range(1, last + 3))
    assert run.status() == "finished"


def test_experiment_configs_load():
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "resources" / "experiments"
    files = sorted(root.glob("*.toml"))
    assert len(files) >= 8
    for f in files:
        cfg = load_trainer_config(f)
        assert cfg.task and cfg.out.startswith("runs/train/")
        if cfg.motion_dataset:
            assert Path(cfg.motion_dataset).is_file(), f
    assert load_trainer_config(root / "ablation_run_single_timestep.toml").random_single_timestep
