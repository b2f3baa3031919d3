"""The PPO math on its own (core/rl/ppo.py): returns, the normalizer, the update and its settings."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from core.errors import ConfigError
from core.rl import ppo as P


def test_gae_by_hand():
    r = torch.tensor([[1.0], [1.0], [1.0]])
    v = torch.tensor([[0.5], [0.5], [0.5]])
    nv = torch.tensor([[0.5], [0.0], [2.0]])  # step 1 fell (0); step 2 timed out (bootstrap 2.0)
    d = torch.tensor([[0.0], [1.0], [1.0]])
    adv, tgt = P.compute_gae(r, v, nv, d, gamma=0.9, lam=0.5)
    a2 = 1 + 0.9 * 2.0 - 0.5
    a1 = 1 + 0.0 - 0.5
    a0 = (1 + 0.9 * 0.5 - 0.5) + 0.45 * a1
    torch.testing.assert_close(adv[:, 0], torch.tensor([a0, a1, a2]))
    torch.testing.assert_close(tgt, adv + v)


def test_obs_normalizer_matches_numpy():
    x = torch.randn(1000, 5, dtype=torch.float64) * 3 + 2
    n = P.ObsNormalizer(5)
    n.update(x[:300].float())
    n.update(x[300:].float())
    np.testing.assert_allclose(n.mean.numpy(), x.mean(0).numpy(), rtol=1e-5)
    np.testing.assert_allclose(n.var.numpy(), x.var(0, unbiased=False).numpy(), rtol=1e-4)


@pytest.mark.parametrize("update_bf16", [False, True])
def test_ppo_learns_a_point_mass_task(update_bf16):
    """obs = position x, action = velocity; reward exp(-x^2). Can fail: asserts a clear margin."""
    torch.manual_seed(0)
    torch.set_num_threads(1)
    cfg = P.PPOConfig(actor_hidden=(64, 64), critic_hidden=(64, 64), action_std=0.3, actor_lr=1e-3, critic_lr=1e-3,
                      update_bf16=update_bf16)
    agent = P.PPO(1, 1, cfg)
    g = torch.Generator().manual_seed(0)
    N, T = 64, 32

    def rollout():
        x = torch.rand(N, generator=g) * 4 - 2
        obs, acts, logps, vals, rews = [], [], [], [], []
        for _ in range(T):
            o = x[:, None].clone()
            a, lp, v = agent.net.act(o, generator=g)
            x = (x + 0.2 * a[:, 0].clamp(-1, 1)).clamp(-3, 3)
            obs.append(o), acts.append(a), logps.append(lp), vals.append(v), rews.append(torch.exp(-x ** 2))
        with torch.no_grad():
            last = agent.net.value(x[:, None])
        vals_t = torch.stack(vals)
        nv = torch.cat([vals_t[1:], last[None]])
        dones = torch.zeros(T, N)
        dones[-1] = 1.0  # timeout: bootstrap from the last value
        adv, tgt = P.compute_gae(torch.stack(rews), vals_t, nv, dones, cfg.gamma, cfg.lam)
        b = P.Batch(torch.cat(obs), torch.cat(acts), torch.cat(logps), adv.reshape(-1), tgt.reshape(-1))
        return b, torch.stack(rews).mean().item()

    first = [rollout()[1] for _ in range(3)]
    for _ in range(25):
        b, _ = rollout()
        agent.net.obs_norm.update(b.obs)
        assert not agent.update(b, N, g).nonfinite
    last = [rollout()[1] for _ in range(3)]
    assert np.mean(last) > np.mean(first) + 0.2, (first, last)


def test_bf16_update_keeps_the_actor_forward_exact_and_its_gradients_close():
    """ppo.update_bf16: the actor's means (so the ratios) are bit-for-bit the fp32 ones, its
    gradients and the critic's values and gradients within bf16's rounding of fp32's."""
    torch.manual_seed(0)
    cfg = P.PPOConfig(actor_hidden=(256, 128), critic_hidden=(256, 128), action_std=0.02)
    net = P.PPO(40, 8, cfg).net
    with torch.no_grad():
        for p in net.parameters():
            p.add_(torch.randn_like(p) * 0.05)  # biases off zero, so their gradients count too
    obs = torch.randn(512, 40) * 3
    assert torch.equal(net.mean_action(obs, bf16_grad=True), net.mean_action(obs))

    def grads(loss_of) -> list[torch.Tensor]:
        net.zero_grad(set_to_none=True)
        loss_of().backward()
        return [p.grad.clone() for p in net.parameters() if p.grad is not None]

    target = torch.randn(512, 8)
    exact = grads(lambda: (net.mean_action(obs) - target).pow(2).sum())
    rough = grads(lambda: (net.mean_action(obs, bf16_grad=True) - target).pow(2).sum())
    v_exact, v_rough = net.value(obs), net.value(obs, bf16=True)
    assert v_rough.dtype == torch.float32
    assert (v_rough - v_exact).abs().max() < 0.02 * v_exact.abs().max()
    targets = torch.randn(512) * 10 + 40
    exact += grads(lambda: (net.value(obs) - targets).pow(2).mean())
    rough += grads(lambda: (net.value(obs, bf16=True) - targets).pow(2).mean())
    assert len(exact) == len(rough) == 12  # the actor's and the critic's weights and biases
    # the actor's forward is exact, only its backward rounded; the critic's hidden layers run in
    # bf16 both ways (measured: actor <= 0.4 %, critic <= 2.3 %, its first layer's weights)
    for i, (e, r) in enumerate(zip(exact, rough)):
        rel = float((r - e).norm() / e.norm())
        assert rel < (0.01 if i < 6 else 0.05), (i, rel)
    with pytest.raises(ConfigError, match="update_bf16"):
        P.PPOConfig(update_bf16="yes")


def test_update_bf16_reaches_the_update(monkeypatch):
    """The setting is used by PPO.update (the actor through Bf16GradLinear), and only when set."""
    calls = []
    real = P.Bf16GradLinear.apply
    monkeypatch.setattr(P.Bf16GradLinear, "apply", lambda *a: calls.append(1) or real(*a))
    seen_critic = []
    real_forward = P.mlp_forward
    monkeypatch.setattr(P, "mlp_forward", lambda net, x, bf16=None: seen_critic.append(bf16) or real_forward(net, x, bf16))
    for on in (False, True):
        calls.clear(), seen_critic.clear()
        torch.manual_seed(0)
        agent = P.PPO(6, 2, P.PPOConfig(actor_hidden=(16,), critic_hidden=(16,), update_bf16=on))
        obs = torch.randn(64, 6)
        acts, logp, _ = agent.net.act(obs)
        assert not agent.update(P.Batch(obs, acts, logp, torch.randn(64), torch.randn(64)), 8).nonfinite
        assert bool(calls) == on and ("hidden" in seen_critic) == on, (on, len(calls), set(seen_critic))


def test_adaptive_kl_rate_tracks_the_kl_target():
    """A rate far too large for the fixed std is cut, update by update, until one update moves the
    policy by about desired_kl; a fixed rate keeps moving it far more. Fresh rollouts of the current
    policy each update, same seeds: only the schedule differs."""
    def kls_of(schedule: str) -> tuple[list[float], float]:
        torch.manual_seed(0)
        cfg = P.PPOConfig(actor_hidden=(32,), critic_hidden=(32,), action_std=0.05, actor_lr=1e-2,
                          lr_schedule=schedule, desired_kl=0.01, max_lr=0.1)
        agent = P.PPO(4, 2, cfg)
        g = torch.Generator().manual_seed(1)
        kls = []
        for _ in range(24):
            obs = torch.randn(512, 4, generator=g)
            acts, logp, _ = agent.net.act(obs, generator=g)
            adv = torch.randn(512, generator=g)
            kls.append(agent.update(P.Batch(obs, acts, logp, adv, torch.zeros(512)), 64, g).kl)
        return kls, agent.actor_opt.param_groups[0]["lr"]

    kl_fixed, lr_fixed = kls_of("fixed")
    kl_adapt, lr_adapt = kls_of("adaptive_kl")
    assert lr_fixed == 1e-2 and lr_adapt < 1e-3
    late_fixed, late_adapt = np.mean(kl_fixed[-8:]), np.mean(kl_adapt[-8:])
    assert late_adapt < 0.4 * late_fixed and 0.005 < late_adapt < 0.02, (late_fixed, late_adapt)


def test_adam_state_saved_unfused_loads_into_the_fused_optimizer():
    """A checkpoint written before Adam was fused resumes on the fused kernel with the moments and
    step counts it saved (loading a state otherwise brings back the saved groups' fused = None)."""
    def agent():
        torch.manual_seed(0)
        return P.PPO(4, 2, P.PPOConfig(actor_hidden=(16,), critic_hidden=(16,)))

    g = torch.Generator().manual_seed(1)
    old = agent()
    obs = torch.randn(256, 4, generator=g)
    acts, logp, _ = old.net.act(obs, generator=g)
    batch = P.Batch(obs, acts, logp, torch.randn(256, generator=g), torch.randn(256, generator=g))
    for o in (old.actor_opt, old.critic_opt):  # as the earlier version made its optimizers
        for grp in o.param_groups:
            grp["fused"] = None
    old.update(batch, 64, torch.Generator().manual_seed(2))
    saved = old.state()
    new = agent()
    new.load_state(saved)
    assert all(grp["fused"] is True for o in (new.actor_opt, new.critic_opt) for grp in o.param_groups)
    for key, o in (("actor_opt", new.actor_opt), ("critic_opt", new.critic_opt)):
        mine, theirs = o.state_dict()["state"], saved[key]["state"]
        assert mine.keys() == theirs.keys() and all(
            torch.equal(mine[i][k], theirs[i][k]) for i in mine for k in ("step", "exp_avg", "exp_avg_sq"))
    before = [p.detach().clone() for p in new.net.parameters()]
    steps = int(saved["actor_opt"]["state"][0]["step"])
    assert not new.update(batch, 64, torch.Generator().manual_seed(3)).nonfinite
    assert any(not torch.equal(a, b) for a, b in zip(before, new.net.parameters()))
    assert int(new.actor_opt.state_dict()["state"][0]["step"]) == steps + new.cfg.actor_epochs  # one minibatch each


def test_untrained_policy_holds_the_rest_pose_or_mid_range():
    from core.character.humanoid import humanoid

    spec = humanoid()
    obs = torch.randn(32, 140)
    for init, want in (("rest_pose", spec.rest_action), ("zero", np.zeros(spec.num_actions))):
        torch.manual_seed(0)
        agent = P.PPO(140, spec.num_actions, P.PPOConfig(actor_hidden=(64,), critic_hidden=(64,), actor_init=init),
                      rest_action=spec.rest_action)
        with torch.no_grad():
            mean = agent.net.mean_action(obs).numpy()
        np.testing.assert_allclose(mean, np.broadcast_to(want, mean.shape), atol=0.15)
    knees = [spec.joints[j].action_slice.start for j, jt in enumerate(spec.joints) if jt.name.endswith("knee")]
    assert np.allclose(spec.rest_action[knees], -0.714, atol=0.01)  # straight knees, not half bent (0)
    with pytest.raises(ConfigError, match="actor_init"):
        P.PPOConfig(actor_init="random")


def test_ppo_schedule_settings_are_checked():
    with pytest.raises(ConfigError, match="lr_schedule"):
        P.PPOConfig(lr_schedule="cosine")
    with pytest.raises(ConfigError, match="min_lr"):
        P.PPOConfig(min_lr=1e-2, max_lr=1e-3)


def test_the_rollouts_means_stand_in_for_the_updates_own():
    """A batch carrying the behaviour means (as the trainer's rollout keeps them) updates the
    networks exactly as one without, where the update computes them itself; its KL is the same."""
    def agent():
        torch.manual_seed(0)
        return P.PPO(6, 3, P.PPOConfig(actor_hidden=(32,), critic_hidden=(32,), actor_epochs=2))

    g = torch.Generator().manual_seed(4)
    a, b = agent(), agent()
    obs = torch.randn(8, 32, 6, generator=g)  # 8 steps of 32 envs, acted on a step at a time
    steps = [a.net.act_with_mean(o, generator=torch.Generator().manual_seed(t)) for t, o in enumerate(obs)]
    acts, logp, _, mean = (torch.cat(x) for x in zip(*steps))
    adv, tgt = torch.randn(256, generator=g), torch.randn(256, generator=g)
    torch.testing.assert_close(mean, a.net.mean_action(obs.reshape(256, 6)))
    s_own = a.update(P.Batch(obs.reshape(256, 6), acts, logp, adv, tgt), 32, torch.Generator().manual_seed(5))
    s_kept = b.update(P.Batch(obs.reshape(256, 6), acts, logp, adv, tgt, mean_old=mean), 32,
                      torch.Generator().manual_seed(5))
    assert all(torch.equal(p, q) for p, q in zip(a.net.parameters(), b.net.parameters()))
    assert s_own.kl > 0 and s_kept.kl == pytest.approx(s_own.kl, rel=1e-5)
