"""AMP baselines: the discriminator learns to tell mocap from other motion; frozen means frozen;
both are trainer reward modes whose state survives a resume bit for bit."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from core.character.humanoid import humanoid
from core.errors import ConfigError, DataError, MismatchError
from core.jobs.run_dir import RunDir
from core.motion.deepmimic import load_deepmimic
from core.motion.features import feature_layout, motion_windows
from core.prior.amp import AMPConfig, AMPReward
from core.rl.checkpoint import load_checkpoint
from core.rl.config import TrainerConfig, load_trainer_config
from core.rl.trainer import Trainer, train

ROOT = Path(__file__).resolve().parent.parent
WALK_DATASET = str(ROOT / "resources/datasets/clip_walk.toml")
LAYOUT = feature_layout(humanoid())


@pytest.fixture(scope="module")
def windows(shared_data):
    spec = humanoid()
    dm = shared_data / "motions/deepmimic/motions"
    walk = motion_windows(load_deepmimic(dm / "humanoid3d_walk.txt"), spec)
    crawl = motion_windows(load_deepmimic(dm / "humanoid3d_crawl.txt"), spec)
    return walk, crawl


def _amp(demo, seed=0, **kw):
    return AMPReward(LAYOUT, AMPConfig(**kw), demo_windows=demo, seed=seed)


def test_the_seed_decides_the_first_discriminator(windows):
    """Whatever the caller drew from torch's generator before, one seed gives one discriminator, and
    the caller's generator is left where it was."""
    walk, _ = windows
    nets = []
    for disturb in (1, 99):
        torch.manual_seed(disturb)
        amp = _amp(walk[:64], seed=5, hidden=[32])
        after = torch.rand(1)
        torch.manual_seed(disturb)
        assert torch.equal(after, torch.rand(1))  # not moved by building the discriminator
        nets.append(amp.disc.state_dict())
    assert all(torch.equal(nets[0][k], nets[1][k]) for k in nets[0])
    other = _amp(walk[:64], seed=6, hidden=[32]).disc.state_dict()
    assert not all(torch.equal(nets[0][k], other[k]) for k in other)


def test_discriminator_learns_and_rewards_the_demo(windows):
    walk, crawl = windows
    amp = _amp(walk, hidden=[64, 32], minibatch=64)
    before = amp(walk).rewards.mean() - amp(crawl).rewards.mean()
    for _ in range(15):
        stats = amp.update(crawl)
    after_walk, after_crawl = amp(walk).rewards, amp(crawl).rewards
    assert np.isfinite(stats["amp_loss"])
    assert after_walk.mean() > after_crawl.mean() + 0.3
    assert after_walk.mean() - after_crawl.mean() > before
    assert np.all(after_walk >= 0)


def test_frozen_discriminator_never_changes(windows, tmp_path):
    walk, crawl = windows
    amp = _amp(walk, hidden=[32], minibatch=64)
    for _ in range(5):
        amp.update(crawl)
    amp.save(tmp_path / "d.safetensors")
    frozen = AMPReward.from_file(tmp_path / "d.safetensors", LAYOUT, seed=1)
    assert frozen.frozen and frozen.cfg.hidden == [32]
    r0 = frozen(crawl).rewards
    assert frozen.update(crawl) == {}
    np.testing.assert_array_equal(frozen(crawl).rewards, r0)
    np.testing.assert_allclose(r0, amp(crawl).rewards, rtol=1e-5)


def test_replay_keeps_a_few_new_windows_once_full(windows):
    walk, crawl = windows
    amp = _amp(walk, hidden=[8], minibatch=32, replay_size=40, replay_add_when_full=5, epochs=1)
    amp.update(crawl[:30])
    assert amp.replay_count == 30
    amp.update(crawl[30:60])
    assert amp.replay_count == 40
    before = amp.replay.clone()
    amp.update(crawl[60:90])
    changed = (amp.replay != before).any(dim=1).sum()
    assert 1 <= int(changed) <= 5


def test_blown_up_windows_get_no_reward_and_never_reach_the_discriminator(windows):
    walk, crawl = windows
    amp = _amp(walk, hidden=[16], minibatch=32, replay_size=64)
    w = crawl[:20].astype(np.float32).copy()
    w[0, -1, 5] = np.nan
    w[1] = np.inf
    w[2, :, 0] = -np.inf
    out = amp(w)
    assert (out.rewards[:3] == 0).all() and np.isfinite(out.rewards).all() and np.isfinite(out.logits[3:]).all()
    stats = amp.update(w)
    assert np.isfinite(stats["amp_loss"]) and stats["amp_replay"] == 17
    assert all(torch.isfinite(v).all() for v in amp.disc.state_dict().values())
    assert np.isfinite(amp(w[3:]).rewards).all()


def test_bad_amp_input(windows, tmp_path):
    walk, _ = windows
    with pytest.raises(ConfigError, match="frames"):
        _amp(walk, frames=20)
    with pytest.raises(ConfigError, match="amp.hidden"):
        AMPConfig(hidden=[0])
    with pytest.raises(ConfigError, match="demo"):
        AMPReward(LAYOUT, AMPConfig())  # a training discriminator without mocap
    amp = _amp(walk, hidden=[8])
    with pytest.raises(ConfigError, match="shape"):
        amp(np.zeros((3, 4, 114)))
    (tmp_path / "x.safetensors").write_bytes(b"garbage")
    with pytest.raises(DataError, match="x.safetensors"):
        AMPReward.from_file(tmp_path / "x.safetensors", LAYOUT)
    with pytest.raises(ConfigError, match="amp.replay_siz"):
        TrainerConfig.from_dict({"reward": "amp", "amp": {"replay_siz": 3}}, "exp.toml")


# --- AMP as a trainer reward mode ----------------------------------------------------------
def _cfg(out, **kw) -> TrainerConfig:
    base = dict(out=str(out), task="target_speed", reward="amp", motion_dataset=WALK_DATASET, num_envs=8,
                rollout_steps=16, iterations=2, checkpoint_every=1, threads=1,
                ppo=dict(actor_hidden=[32, 32], critic_hidden=[32, 32]),
                amp=dict(hidden=[32, 32], replay_size=200, replay_add_when_full=50))
    base.update(kw)
    return TrainerConfig(**base)


@pytest.fixture(scope="module")
def amp_run(tmp_path_factory, shared_data):
    """A two-iteration AMP training (the source of the AMP-frozen runs below)."""
    cfg = _cfg(tmp_path_factory.mktemp("amp") / "run")
    res = train(cfg)
    return cfg, res


def _reward_tensors(path):
    return load_checkpoint(path)[3]


def test_amp_training_end_to_end_and_resume(tmp_path, shared_data):
    cfg = _cfg(tmp_path / "run")
    res = train(cfg)
    assert res.iteration == 2
    rows = RunDir(cfg.out).metrics()
    assert [r["iteration"] for r in rows] == [1, 2]
    for r in rows:
        for k in ("reward_total_mean", "reward_prior_mean", "amp_reward_mean", "amp_loss", "amp_bce",
                  "amp_grad_penalty", "amp_acc_demo", "amp_acc_agent", "critic_loss", "actor_loss"):
            assert np.isfinite(r[k]), k
        assert r["reward_prior_mean"] == r["amp_reward_mean"] >= 0
    assert rows[1]["amp_replay"] == 200  # 2 x 128 windows offered, the buffer holds 200

    # The discriminator's state is in the checkpoint (no pickle: safetensors + JSON header).
    header, _, _, tensors = load_checkpoint(RunDir(cfg.out).latest_checkpoint())
    assert header["reward_state"]["amp"]["updates"] == 2 and not header["reward_state"]["amp"]["frozen"]
    assert {"disc.logit.weight", "disc.norm.mean", "replay", "rng"} <= set(tensors)
    assert any(k.startswith("opt.") for k in tensors)

    # Resume: the restored state equals the saved one bit for bit, and training continues at 3.
    out = Path(cfg.out)
    cfg2 = dataclasses.replace(cfg, iterations=3)
    saved_meta, saved = header["reward_state"], tensors
    t = Trainer(cfg2)
    try:
        t.resume(RunDir(out).latest_checkpoint())
        meta, restored = t.reward_model.state()
    finally:
        t.env.close()
    assert meta == saved_meta
    assert set(restored) == set(saved)
    for k in saved:
        assert restored[k].dtype == saved[k].dtype and torch.equal(restored[k], saved[k]), k
    res2 = train(cfg2)
    assert res2.iteration == 3 and [r["iteration"] for r in RunDir(out).metrics()] == [1, 2, 3]
    after = _reward_tensors(RunDir(out).latest_checkpoint())
    assert not torch.equal(after["disc.logit.weight"], saved["disc.logit.weight"])  # AMP keeps training
    assert load_checkpoint(RunDir(out).latest_checkpoint())[0]["reward_state"]["amp"]["updates"] == 3


def test_amp_needs_a_dataset(tmp_path):
    with pytest.raises(ConfigError, match="motion_dataset"):
        train(_cfg(tmp_path / "run", motion_dataset=""))


def test_amp_frozen_weights_do_not_change(amp_run, tmp_path):
    src_cfg, _ = amp_run
    src = _reward_tensors(RunDir(src_cfg.out).latest_checkpoint())
    cfg = _cfg(tmp_path / "frozen", reward="amp_frozen", motion_dataset="", discriminator=src_cfg.out)
    res = train(cfg)
    assert res.iteration == 2
    rows = RunDir(cfg.out).metrics()
    for r in rows:
        assert np.isfinite(r["amp_reward_mean"]) and np.isfinite(r["critic_loss"])
        assert "amp_loss" not in r  # no discriminator training
    header, _, _, frozen = load_checkpoint(RunDir(cfg.out).latest_checkpoint())
    assert header["reward_state"]["amp"]["frozen"] and header["reward_state"]["amp"]["updates"] == 0
    weights = [k for k in src if k.startswith("disc.")]
    assert weights and all(torch.equal(frozen[k], src[k]) for k in weights)
    # Resuming the frozen run keeps the same weights too.
    train(dataclasses.replace(cfg, iterations=3))
    again = _reward_tensors(RunDir(cfg.out).latest_checkpoint())
    assert all(torch.equal(again[k], src[k]) for k in weights)


def test_amp_frozen_from_a_discriminator_file(amp_run, tmp_path, windows):
    walk, _ = windows
    amp = _amp(walk, hidden=[16])
    amp.save(tmp_path / "d.safetensors")
    cfg = _cfg(tmp_path / "run", reward="amp_frozen", iterations=1, discriminator=str(tmp_path / "d.safetensors"))
    train(cfg)
    got = _reward_tensors(RunDir(cfg.out).latest_checkpoint())
    for k, v in amp.disc.state_dict().items():
        assert torch.equal(got[f"disc.{k}"], v), k


def test_amp_frozen_refuses_missing_or_foreign_discriminators(amp_run, tmp_path, windows):
    walk, _ = windows
    with pytest.raises(ConfigError, match="discriminator"):
        train(_cfg(tmp_path / "a", reward="amp_frozen"))
    with pytest.raises(DataError, match="missing.safetensors.*not found"):
        train(_cfg(tmp_path / "b", reward="amp_frozen", discriminator=str(tmp_path / "missing.safetensors")))
    (tmp_path / "empty_run").mkdir()
    with pytest.raises(DataError, match="empty_run.*no training checkpoint"):
        train(_cfg(tmp_path / "c", reward="amp_frozen", discriminator=str(tmp_path / "empty_run")))

    # A discriminator made for another feature layout (one block fewer per frame).
    other = dataclasses.replace(LAYOUT, blocks=LAYOUT.blocks[:-1])
    foreign = AMPReward(other, AMPConfig(hidden=[8]), demo_windows=walk[:, :, :other.per_frame])
    foreign.save(tmp_path / "other_layout.safetensors")
    with pytest.raises(MismatchError, match="other_layout.safetensors.*feature blocks"):
        train(_cfg(tmp_path / "d", reward="amp_frozen", discriminator=str(tmp_path / "other_layout.safetensors")))
    robot = AMPReward(dataclasses.replace(LAYOUT, character_id="robot"), AMPConfig(hidden=[8]), demo_windows=walk)
    robot.save(tmp_path / "robot.safetensors")
    with pytest.raises(MismatchError, match="robot.safetensors.*character_id"):
        train(_cfg(tmp_path / "e", reward="amp_frozen", discriminator=str(tmp_path / "robot.safetensors")))

    # A policy checkpoint of a run that had no discriminator.
    none_cfg = _cfg(tmp_path / "none", reward="none", iterations=1)
    train(none_cfg)
    ck = RunDir(none_cfg.out).latest_checkpoint()
    with pytest.raises(DataError, match=f"{ck.name}.*reward = 'none'"):
        train(_cfg(tmp_path / "f", reward="amp_frozen", discriminator=str(ck)))


def test_amp_experiment_configs():
    root = ROOT / "resources" / "experiments"
    pairs = {"target_speed_amp_cpu": "target_speed_cpu", "imitation_walk_amp_cpu": "imitation_walk_cpu"}
    for amp_name, smp_name in pairs.items():
        amp = load_trainer_config(root / f"{amp_name}.toml")
        frozen = load_trainer_config(root / f"{amp_name.replace('_amp_', '_amp_frozen_')}.toml")
        smp = load_trainer_config(root / f"{smp_name}.toml")
        assert amp.reward == "amp" and Path(amp.motion_dataset).is_file()
        assert frozen.reward == "amp_frozen" and frozen.discriminator == amp.out
        for c in (amp, frozen):  # the paper weighs AMP as SMP (0.5/0.5 with a task); sizes: tests/test_results.py
            assert (c.prior_weight, c.task_weight) == (smp.prior_weight, smp.task_weight), c.name
