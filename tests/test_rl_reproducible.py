"""Reproducible training: a seed (with the code) decides a run, and a stopped run rerun goes on
exactly as one never stopped (envs, unfinished episodes, GSI buffer, SDS noise); what a resume
says when its checkpoint or prior no longer fits."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from core.errors import DataError
from core.jobs.run_dir import RunDir
from core.rl.checkpoint import load_checkpoint, load_policy
from core.rl.trainer import train
from test_rl import _cfg, _save_tiny_prior


@pytest.fixture(scope="module")
def tiny_prior(tmp_path_factory):
    return str(_save_tiny_prior(tmp_path_factory.mktemp("prior") / "prior.safetensors"))


def _rows(out) -> list[dict]:
    """A run's metrics rows without what depends on the machine's load (throughput, timings)."""
    return [{k: v for k, v in r.items() if not (k == "sps" or k.startswith("time_"))} for r in RunDir(out).metrics()]


def _run_twice_after_other_work(tmp_path, name, **kw):
    """Two runs of one config, each after the process's global torch generator was left in a
    different state (as two processes, or a studio that trained something else first, leave it)."""
    runs = []
    for i, disturb in enumerate((1, 12345)):
        torch.manual_seed(disturb)
        torch.rand(7)
        res = train(_cfg(tmp_path / f"{name}{i}", **kw))
        rows = _rows(res.run_dir.path)
        net, _ = load_policy(RunDir(res.run_dir.path).latest_checkpoint())
        runs.append((rows, net.state_dict()))
    return runs


@pytest.mark.parametrize("reward", ["smp", "amp"])
def test_one_seed_gives_one_run(tmp_path, tiny_prior, reward):
    """A run is decided by its config and seed: the same config twice gives the same metrics and the
    same policy weights, with the MuJoCo thread pool and the overlapped reward on; another seed differs."""
    kw = dict(threads=2, iterations=2)
    if reward == "smp":
        kw.update(prior=tiny_prior, overlap_reward=True)
    else:
        ds = tmp_path / "walk.toml"
        ds.write_text('name = "walk"\n[[clips]]\nfile = "embedded:humanoid3d_walk.txt"\n')
        kw.update(reward="amp", motion_dataset=str(ds))
    (rows_a, w_a), (rows_b, w_b) = _run_twice_after_other_work(tmp_path, reward, **kw)
    assert rows_a == rows_b
    assert all(torch.equal(w_a[k], w_b[k]) for k in w_a)
    other = train(_cfg(tmp_path / "seed7", seed=7, **kw))
    assert RunDir(other.run_dir.path).metrics()[0]["reward_total_mean"] != rows_a[0]["reward_total_mean"]


@pytest.mark.parametrize("kind", ["smp_gsi", "amp", "dodgeball"])
def test_a_resumed_run_goes_on_exactly_as_one_never_stopped(tmp_path, tiny_prior, kind):
    """Stopped after 2 iterations and rerun to 5, a run matches one trained to 5 at once, number for
    number: its checkpoint holds where the envs, their unfinished episodes and the GSI buffer were."""
    ds = tmp_path / "walk.toml"
    ds.write_text('name = "walk"\n[[clips]]\nfile = "embedded:humanoid3d_walk.txt"\n')
    kw = {"smp_gsi": dict(prior=tiny_prior, state_init="gsi", gsi_size=16, gsi_every=1),  # refreshed every iteration
          "amp": dict(reward="amp", motion_dataset=str(ds)),
          "dodgeball": dict(reward="none", task="dodgeball")}[kind]  # a ball in the scene, thrown on timers

    straight = _cfg(tmp_path / "straight", iterations=5, **kw)
    train(straight)
    stopped = _cfg(tmp_path / "stopped", iterations=2, **kw)
    train(stopped)
    train(dataclasses.replace(stopped, iterations=5))
    assert _rows(stopped.out) == _rows(straight.out)
    a, _ = load_policy(RunDir(straight.out).latest_checkpoint())
    b, _ = load_policy(RunDir(stopped.out).latest_checkpoint())
    assert all(torch.equal(a.state_dict()[k], b.state_dict()[k]) for k in a.state_dict())


def test_gsi_sampled_ahead_trains_the_same_run(tmp_path, tiny_prior):
    """gsi_prefetch samples each refresh on a helper thread while the loop goes on: the run is the
    same, number for number, as one whose refreshes sample in the loop."""
    from core.rl.trainer import Trainer

    kw = dict(prior=tiny_prior, state_init="gsi", gsi_size=16, gsi_every=2, iterations=6)
    ahead = _cfg(tmp_path / "ahead", **kw)
    inline = _cfg(tmp_path / "inline", gsi_prefetch=False, **kw)
    assert ahead.gsi_prefetch and not inline.gsi_prefetch
    trainers = []
    for cfg in (ahead, inline):
        trainers.append(Trainer(cfg))
        trainers[-1].run_loop(None)
    # the trainer starts a sampling ahead after every iteration but while one is under way; none without
    assert trainers[0].gsi.prefetches >= 2 and trainers[1].gsi.prefetches == 0
    assert _rows(ahead.out) == _rows(inline.out)
    a, _ = load_policy(RunDir(ahead.out).latest_checkpoint())
    b, _ = load_policy(RunDir(inline.out).latest_checkpoint())
    assert all(torch.equal(a.state_dict()[k], b.state_dict()[k]) for k in a.state_dict())


def test_a_rollout_state_of_another_version_resumes_with_fresh_episodes(tmp_path):
    """A checkpoint whose env state does not fit (written by a version whose task kept other state)
    still resumes: fresh episodes, said in the log and the events."""
    from core.rl.checkpoint import load_rollout_state, save_checkpoint

    cfg = _cfg(tmp_path / "run", reward="none")
    train(cfg)
    latest = RunDir(cfg.out).latest_checkpoint()
    header, st, rng, tensors = load_checkpoint(latest)
    rollout = load_rollout_state(latest)
    rollout["env.task.speed_hint"] = torch.zeros(cfg.num_envs)  # a field this version's task does not have
    save_checkpoint(latest, st, header, rng, tensors, rollout)
    assert train(dataclasses.replace(cfg, iterations=3)).iteration == 3
    ev = [e for e in RunDir(cfg.out).events() if e["event"] == "rollout_not_restored"]
    assert len(ev) == 1 and "speed_hint" in ev[0]["reason"]
    assert "resuming with fresh episodes" in (tmp_path / "run" / "log.txt").read_text()


def test_a_prior_changed_under_a_run_is_said_on_resume(tmp_path):
    """The same prior path with other weights (a prior folder that trained on): the run resumes on
    the new prior, and its log and events say so with both fingerprints."""
    from core.diffusion.checkpoint import load_prior

    path = _save_tiny_prior(tmp_path / "prior.safetensors")
    cfg = _cfg(tmp_path / "run", prior=str(path))
    train(cfg)
    first = load_prior(path).fingerprint()
    assert RunDir(cfg.out).read_spec()["prior_fingerprint"] == first
    train(dataclasses.replace(cfg, iterations=3))
    assert not [e for e in RunDir(cfg.out).events() if e["event"] == "prior_changed"]  # unchanged: nothing said
    _save_tiny_prior(path, seed=1)
    second = load_prior(path).fingerprint()
    assert second != first
    train(dataclasses.replace(cfg, iterations=4))
    ev = [e for e in RunDir(cfg.out).events() if e["event"] == "prior_changed"]
    assert len(ev) == 1 and (ev[0]["was"], ev[0]["now"], ev[0]["iteration"]) == (first, second, 3)
    assert "the prior has changed since this checkpoint" in (tmp_path / "run" / "log.txt").read_text()


def test_a_resumed_run_continues_the_reward_noise(tmp_path, tiny_prior):
    """The SDS noise stream is checkpointed: a resumed run goes on drawing where it stopped, not
    the first iterations' noise again."""
    from core.rl.trainer import Trainer

    cfg = _cfg(tmp_path / "run", prior=tiny_prior)
    first = Trainer(cfg)
    first.run_loop(None)
    saved = first.reward_model.inner.generator.get_state()
    fresh, again = Trainer(cfg), Trainer(cfg)
    try:
        assert not torch.equal(saved, fresh.reward_model.inner.generator.get_state())
        again.resume(RunDir(cfg.out).latest_checkpoint())
        assert torch.equal(again.reward_model.inner.generator.get_state(), saved)
    finally:
        for tr in (fresh, again):
            tr._close()
    # A damaged noise state is refused naming the checkpoint, not with a traceback from torch.
    from core.rl.checkpoint import save_checkpoint

    latest = RunDir(cfg.out).latest_checkpoint()
    header, st, rng, tensors = load_checkpoint(latest)
    save_checkpoint(latest, st, header, rng, {**tensors, "smp.noise_rng": torch.zeros(3, dtype=torch.uint8)})
    broken = Trainer(cfg)
    try:
        with pytest.raises(DataError, match=f"{latest.name}.*noise_rng is not a generator state"):
            broken.resume(latest)
    finally:
        broken._close()


def test_the_update_on_more_threads_is_one_run_too_and_may_change_on_resume(tmp_path, tiny_prior):
    """update_threads runs the PPO update on more torch threads (the sim's, idle meanwhile): the same
    config still gives the same run, torch's thread count is the run's torch_threads again once the
    update is done, and a resumed run may change it (it orders float sums, nothing the run's rules
    depend on)."""
    from test_rl import TINY_PPO

    kw = dict(prior=tiny_prior, threads=2, update_threads=2, ppo=dict(TINY_PPO, actor_hidden=[256, 128]),
              num_envs=32, rollout_steps=16)  # minibatches of 128 x 256 units: big enough to split
    (rows_a, w_a), (rows_b, w_b) = _run_twice_after_other_work(tmp_path, "threads", **kw)
    assert rows_a == rows_b and all(torch.equal(w_a[k], w_b[k]) for k in w_a)
    assert torch.get_num_threads() == 1  # torch_threads, which the trainer sets for the rest
    first = _cfg(tmp_path / "resumed", **kw)
    train(first)
    res = train(dataclasses.replace(first, iterations=3, update_threads=0))
    assert res.iteration == 3 and RunDir(first.out).read_spec()["config"]["update_threads"] == 0
