"""Training health: non-finite rewards and observations are caught, counted, reported, never saved.

tests/test_rl.py covers a NaN *loss* (rolled back, then a TrainingError after max_rollbacks).
Here the poison comes from the inputs instead: NaN / inf rewards from the reward model, a NaN
task reward, NaN observations, and NaN feature windows fed to the SMP reward. Each time: the
update is skipped and rolled back, the metrics row counts what was non-finite, an event is
written, and every checkpoint on disk holds finite weights (and loads).
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from core.jobs.run_dir import RunDir
from core.rl.checkpoint import load_checkpoint, load_policy
from core.rl.config import TrainerConfig
from core.rl.trainer import TrainingError, train

pytestmark = pytest.mark.timeout(180)


def _cfg(out, **kw) -> TrainerConfig:
    base = dict(out=str(out), task="target_speed", reward="none", num_envs=4, rollout_steps=8, iterations=3,
                checkpoint_every=1, threads=1, ppo={"actor_hidden": [16], "critic_hidden": [16]})
    base.update(kw)
    return TrainerConfig(**base)


def _all_checkpoints_finite(run: RunDir) -> int:
    paths = [p for _, p in run.list_checkpoints()] + ([run.best_path] if run.best_path.exists() else [])
    for p in paths:
        _, st, _, _ = load_checkpoint(p)
        assert all(torch.isfinite(v).all() for v in st["net"].values() if v.is_floating_point()), p
        net, _ = load_policy(p)
        assert all(torch.isfinite(v).all() for v in net.state_dict().values() if v.is_floating_point()), p
    return len(paths)


def _poison_reward_model(monkeypatch, bad_calls: set[int], value=float("nan"), where="prior"):
    """Make the reward model (or the task reward) return ``value`` for a few windows on some calls."""
    from core.rl import rewards as R

    calls = {"n": 0}
    real = R.NoReward.rewards

    def rewards(self, windows):
        r, stats = real(self, windows)
        calls["n"] += 1
        if calls["n"] in bad_calls and where == "prior":
            r = np.array(r, dtype=float)
            r[::7] = value
        return r, stats

    monkeypatch.setattr(R.NoReward, "rewards", rewards)
    return calls


def test_nan_and_inf_rewards_from_the_reward_model_are_caught(tmp_path, monkeypatch):
    _poison_reward_model(monkeypatch, {2}, float("nan"))
    rows = {}
    train(_cfg(tmp_path / "a"), callback=lambda row: rows.__setitem__(row["iteration"], row) or True)
    run = RunDir(tmp_path / "a")
    assert rows[2]["update_skipped"] and rows[2]["nonfinite_rewards"] > 0 and rows[2]["nonfinite_updates"] == 1
    assert not rows[1]["update_skipped"] and not rows[3]["update_skipped"] and rows[3]["nonfinite_rewards"] == 0
    ev = [e for e in run.events() if e["event"] == "nonfinite_update"]
    assert [e["iteration"] for e in ev] == [2]
    assert [i for i, _ in run.list_checkpoints()] == [1, 3]  # the poisoned iteration wrote no checkpoint
    assert _all_checkpoints_finite(run) >= 2
    # reported: the metrics file keeps valid JSON (NaN written as null) with the counts
    assert [r["nonfinite_rewards"] > 0 for r in run.metrics()] == [False, True, False]


def test_inf_rewards_every_iteration_fail_the_run_without_saving_garbage(tmp_path, monkeypatch):
    _poison_reward_model(monkeypatch, set(range(2, 100)), float("inf"))
    with pytest.raises(TrainingError, match="non-finite"):
        train(_cfg(tmp_path / "b", iterations=20, max_rollbacks=2))
    run = RunDir(tmp_path / "b")
    assert run.status() == "failed"
    assert [i for i, _ in run.list_checkpoints()] == [1]
    assert _all_checkpoints_finite(run) >= 1
    assert sum(e["event"] == "nonfinite_update" for e in run.events()) == 3


@pytest.mark.parametrize("with_reward", [False, True])
def test_nan_task_rewards_and_observations_are_caught(tmp_path, monkeypatch, with_reward):
    """A NaN observation is zeroed before the policy sees it and counted; a NaN task reward skips the update."""
    from core.sim import vec_env

    real_step = vec_env.VecEnv.step
    calls = {"n": 0}

    def step(self, actions):
        obs, r, te, tr, info = real_step(self, actions)
        calls["n"] += 1
        if calls["n"] == 10:  # iteration 2 (8 steps per rollout): a NaN observation and a NaN task reward
            obs = obs.copy()
            obs[0, :3] = np.nan
            if with_reward:
                r = r.copy()
                r[1] = np.nan
            tr = tr.copy()
            tr[2] = True  # env 2 times out here, with a broken final observation
            info = dict(info, final_obs=np.full_like(obs, np.inf))
        return obs, r, te, tr, info

    monkeypatch.setattr(vec_env.VecEnv, "step", step)
    rows = {}
    train(_cfg(tmp_path / "c"), callback=lambda row: rows.__setitem__(row["iteration"], row) or True)
    run = RunDir(tmp_path / "c")
    assert rows[2]["update_skipped"] == with_reward and not rows[3]["update_skipped"]
    assert (rows[2]["nonfinite_rewards"] > 0) == with_reward and rows[2]["nonfinite_obs"] >= 1
    assert rows[1]["nonfinite_obs"] == rows[3]["nonfinite_obs"] == 0
    assert [i for i, _ in run.list_checkpoints()] == ([1, 3] if with_reward else [1, 2, 3])
    assert _all_checkpoints_finite(run) >= 2
    # the observation normalizer never saw the NaN
    _, st, _, _ = load_checkpoint(run.latest_checkpoint())
    assert all(torch.isfinite(v).all() for k, v in st["net"].items() if k.startswith("obs_norm"))


def test_smp_reward_ignores_nan_windows(tmp_path):
    """NaN feature windows (a blown-up state) get reward 0 and never enter the running means."""
    from core.character.humanoid import humanoid
    from core.diffusion.checkpoint import load_prior, save_prior
    from core.diffusion.denoiser import Denoiser, DenoiserConfig
    from core.diffusion.schedule import NoiseSchedule
    from core.motion.features import FeatureNormalizer, feature_layout
    from core.prior.reward import SMPReward

    torch.manual_seed(0)
    layout = feature_layout(humanoid())
    net = Denoiser(DenoiserConfig(width=16, layers=1, heads=2, mlp_ratio=2, time_channels=16)).eval()
    p = save_prior(tmp_path / "p.safetensors", model=net, ema=net, normalizer=FeatureNormalizer(np.zeros(114), np.ones(114)),
                   layout=layout, schedule=NoiseSchedule(50), styles=[], data_summary={}, step=0)
    prior = load_prior(p)
    rw = SMPReward(prior, seed=0)
    rng = np.random.default_rng(0)
    w = rng.normal(size=(12, layout.window, layout.per_frame)).astype(np.float32)
    w[0, 3, 5] = np.nan
    w[1] = np.inf
    w[2, :, 0] = -np.inf
    out = rw(w, update=True)
    assert np.isfinite(out.rewards).all() and (out.rewards[:3] == 0).all() and (out.rewards[3:] > 0).all()
    state = rw.state_dict()
    flat = np.concatenate([np.ravel(np.asarray(v, dtype=float)) for v in state.values()
                           if isinstance(v, (list, float, int, np.ndarray)) and not isinstance(v, bool)])
    assert np.isfinite(flat).all(), state
    out2 = rw(w[3:], update=True)
    assert np.isfinite(out2.rewards).all()
