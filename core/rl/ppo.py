"""PPO for the humanoid, read top to bottom (CleanRL style): networks, returns, the update.

Follows the reference agent (FACTS section 7): separate actor and critic MLPs with ReLU and
zero biases, the actor's last layer U(+-0.01), a FIXED Gaussian std in normalized action
space, TD(lambda) value targets with GAE(lambda) advantages, the critic updated first (MSE to
the targets, minibatch 2 * num_envs) and the actor after (clipped surrogate, advantages
normalized and clipped to +-4, a penalty on the action mean outside [-1, 1], minibatch
4 * num_envs). Observations pass through a running mean/std normalizer clipped to +-10,
updated after each iteration's update so the stored log-probs stay valid.

Terminal handling lives in the value targets: a fall (terminated) bootstraps with 0, a
timeout (truncated) with V(final_obs). Prefixes: ``b_`` the whole rollout batch, ``mb_`` a
minibatch. A non-finite loss never reaches an optimizer: the update stops and reports it,
and the caller restores its last good state.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from core.values import is_finite_number


# ==========================================================================================
# Config
# ==========================================================================================
@dataclass
class PPOConfig:
    """PPO hyperparameters; defaults are the reference values unless noted."""

    actor_hidden: tuple[int, ...] = (1024, 512)
    """Actor MLP hidden sizes (reference [1024, 512])."""
    critic_hidden: tuple[int, ...] = (1024, 512)
    """Critic MLP hidden sizes (reference [1024, 512])."""
    action_std: float = 0.05
    """Fixed Gaussian std in normalized action space (reference 0.05)."""
    actor_init: str = "rest_pose"
    """Initial mean action: "zero" (the reference: zero output biases, so the untrained policy
    holds mid-range targets, knees half bent, and squats to the floor in about 0.6 s) or
    "rest_pose" (the output biases hold the character's rest pose: it stands about 1.4 s under
    the action noise, longer than 1,200 iterations of training from "zero" reached on target speed)."""
    optimizer: str = "adam"
    """"adam" or "sgd" (the reference: SGD, momentum 0.9, lr 1e-4). Adam at 3e-4 is the default: in
    25-iteration CPU runs (3 seeds, 32 envs) it gained most and varied least; SGD and Adam at 1e-4 tied,
    SGD at 3e-4 varied 4x between seeds."""
    actor_lr: float = 3e-4
    """Actor learning rate (reference: SGD 1e-4; 5e-5 for AMP tasks); the starting rate under
    lr_schedule = "adaptive_kl"."""
    lr_schedule: str = "fixed"
    """"fixed" (the reference) or "adaptive_kl": after each update the actor rate is divided by 1.5
    when the update moved the policy by more than 2 x desired_kl (KL from the rollout policy over
    the whole rollout) and multiplied by 1.5 below desired_kl / 2. Once per iteration, not per
    minibatch: the KL from the rollout policy is 0 at the start of every update, so a per-minibatch
    rule ramps the rate up by 1.5 per step each time and overshoots. Measured on target speed (64
    envs, 80 iterations, one seed each): fixed Adam 3e-4 clipped 70 % of ratios, Adam 1e-4 and SGD
    1e-4 45 %, yet the episode length grew alike in all, so the reference's fixed rate stays the default."""
    desired_kl: float = 0.01
    """Target KL(old || new) of one update, for lr_schedule = "adaptive_kl"."""
    min_lr: float = 1e-8
    """Lower bound of the adaptive actor rate."""
    max_lr: float = 1e-3
    """Upper bound of the adaptive actor rate."""
    critic_lr: float = 3e-4
    """Critic learning rate (reference: SGD 1e-4)."""
    momentum: float = 0.9
    """SGD momentum (only with optimizer = "sgd")."""
    gamma: float = 0.99
    """Discount factor."""
    lam: float = 0.95
    """GAE / TD(lambda) lambda."""
    clip: float = 0.2
    """PPO ratio clip."""
    critic_epochs: int = 2
    """Critic passes over the rollout per iteration."""
    actor_epochs: int = 5
    """Actor passes over the rollout per iteration."""
    critic_minibatch_envs: int = 2
    """Critic minibatch size in multiples of num_envs."""
    actor_minibatch_envs: int = 4
    """Actor minibatch size in multiples of num_envs."""
    adv_clip: float = 4.0
    """Normalized advantages are clipped to +-this."""
    bound_weight: float = 10.0
    """Weight of the squared violation of the action mean outside [-1, 1]."""
    obs_clip: float = 10.0
    """Normalized observations are clipped to +-this."""
    obs_norm_samples: float = 1e8
    """The observation normalizer stops updating after this many samples."""
    update_bf16: bool = False
    """bf16 matmuls in the update where the numbers allow (not a reference setting): the critic's
    hidden layers forward and backward, and the actor's backward. Kept fp32: the actor's forward,
    whose means set the probability ratios (at std 0.02 a bf16 mean, three significant digits,
    moves a log-ratio by ~0.05 against the clip's 0.2, and the first epoch's ratios must start at
    1, to fp32's rounding, against the rollout's log-probs), and the critic's output layer (values
    of ~50 in bf16 are off by ~0.2, the size of a reward). A win only where the CPU multiplies bf16
    natively (AVX512-BF16, AMX); elsewhere torch emulates it, slower than fp32."""

    def __post_init__(self) -> None:
        from core.errors import ConfigError

        for k in ("actor_hidden", "critic_hidden"):
            v = getattr(self, k)
            if not isinstance(v, (list, tuple)) or not all(isinstance(h, numbers.Integral) and not isinstance(h, bool)
                                                           and 1 <= h <= MAX_WIDTH for h in v):
                raise ConfigError(f"ppo.{k} must be a list of layer widths in 1..{MAX_WIDTH}, got {v!r}")
        self.actor_hidden = tuple(int(h) for h in self.actor_hidden)
        self.critic_hidden = tuple(int(h) for h in self.critic_hidden)
        if self.optimizer not in ("adam", "sgd"):
            raise ConfigError(f"ppo.optimizer must be 'adam' or 'sgd', got {self.optimizer!r}")
        if self.actor_init not in ("zero", "rest_pose"):
            raise ConfigError(f"ppo.actor_init must be 'zero' or 'rest_pose', got {self.actor_init!r}")
        if self.lr_schedule not in ("fixed", "adaptive_kl"):
            raise ConfigError(f"ppo.lr_schedule must be 'fixed' or 'adaptive_kl', got {self.lr_schedule!r}")
        for k in ("action_std", "actor_lr", "critic_lr", "clip", "adv_clip", "obs_clip", "desired_kl",
                  "min_lr", "max_lr"):
            v = getattr(self, k)
            if not (is_finite_number(v) and v > 0):
                raise ConfigError(f"ppo.{k} must be a positive number, got {v!r}")
        for k in ("momentum", "bound_weight", "obs_norm_samples", "gamma", "lam"):
            v = getattr(self, k)
            if not (is_finite_number(v) and v >= 0):
                raise ConfigError(f"ppo.{k} must be a finite number >= 0, got {v!r}")
        if not isinstance(self.update_bf16, bool):
            raise ConfigError(f"ppo.update_bf16 must be true or false, got {self.update_bf16!r}")
        for k in ("critic_epochs", "actor_epochs", "critic_minibatch_envs", "actor_minibatch_envs"):
            v = getattr(self, k)
            if not (isinstance(v, numbers.Integral) and not isinstance(v, bool) and v >= 1):
                raise ConfigError(f"ppo.{k} must be a positive integer, got {getattr(self, k)!r}")
        if self.min_lr > self.max_lr:
            raise ConfigError(f"ppo.min_lr ({self.min_lr}) must not exceed ppo.max_lr ({self.max_lr})")
        if not (0 <= self.gamma <= 1 and 0 <= self.lam <= 1):
            raise ConfigError(f"ppo.gamma and ppo.lam must be in [0, 1], got {self.gamma}, {self.lam}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["actor_hidden"], d["critic_hidden"] = list(self.actor_hidden), list(self.critic_hidden)
        return d


# ==========================================================================================
# Networks and the observation normalizer
# ==========================================================================================
def mlp(sizes: list[int], out_init: float | None = None) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        lin = nn.Linear(sizes[i], sizes[i + 1])
        nn.init.zeros_(lin.bias)
        layers.append(lin)
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if out_init is not None:
        nn.init.uniform_(layers[-1].weight, -out_init, out_init)
    return nn.Sequential(*layers)


class Bf16GradLinear(torch.autograd.Function):
    """``x W^T + b`` computed in fp32, its gradients by bf16 matmuls (fp32 results).

    The backward holds two of a layer's three matmuls; rounding the incoming gradient, the
    input and the weight to bf16 perturbs each gradient element by ~0.4 % at random, far below
    a minibatch's sampling noise, while the forward's outputs stay exact to fp32."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x.bfloat16(), weight)  # the backward reads x only in bf16: half the memory
        return torch.addmm(bias, x, weight.t())

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        x, weight = ctx.saved_tensors
        g = grad_out.bfloat16()
        grad_x = (g @ weight.bfloat16()).float() if ctx.needs_input_grad[0] else None
        grad_w = (g.t() @ x).float() if ctx.needs_input_grad[1] else None
        grad_b = grad_out.sum(0) if ctx.needs_input_grad[2] else None
        return grad_x, grad_w, grad_b


def mlp_forward(net: nn.Sequential, x: torch.Tensor, bf16: str | None = None) -> torch.Tensor:
    """``net(x)`` for a 2-D batch, or with bf16 matmuls: ``"grad"`` only in the backward
    (Bf16GradLinear), ``"hidden"`` forward and backward in every layer but the last (its input
    cast back to fp32, so the output keeps fp32's digits)."""
    if bf16 is None:
        return net(x)
    last = len(net) - 1
    for i, layer in enumerate(net):
        if not isinstance(layer, nn.Linear):
            x = layer(x)
        elif bf16 == "grad":
            x = Bf16GradLinear.apply(x, layer.weight, layer.bias)
        elif i == last:
            x = nn.functional.linear(x.float(), layer.weight, layer.bias)
        else:
            x = nn.functional.linear(x.bfloat16(), layer.weight.bfloat16(), layer.bias.bfloat16())
    return x


class ObsNormalizer(nn.Module):
    """Running mean/std of observations (buffers, so they live in the state dict)."""

    def __init__(self, size: int, clip: float = 10.0, max_samples: float = 1e8):
        super().__init__()
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.clip, self.max_samples = float(clip), float(max_samples)

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).double()
        x = x[torch.isfinite(x).all(dim=1)]
        n = x.shape[0]
        if n == 0 or float(self.count) >= self.max_samples:
            return
        m, v = x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = m - self.mean
        self.mean += delta * n / total
        self.var.copy_((self.var * self.count + v * n + delta.pow(2) * self.count * n / total) / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        std = self.var.sqrt().clamp_min(1e-4).float()
        return ((x - self.mean.float()) / std).clamp(-self.clip, self.clip)


class ActorCritic(nn.Module):
    """Gaussian policy with a fixed std and a separate value network, both on normalized obs."""

    def __init__(self, obs_size: int, act_size: int, cfg: PPOConfig):
        super().__init__()
        self.obs_norm = ObsNormalizer(obs_size, cfg.obs_clip, cfg.obs_norm_samples)
        self.actor = mlp([obs_size, *cfg.actor_hidden, act_size], out_init=0.01)
        self.critic = mlp([obs_size, *cfg.critic_hidden, 1])
        self.register_buffer("log_std", torch.full((act_size,), math.log(cfg.action_std)))

    def mean_action(self, obs: torch.Tensor, bf16_grad: bool = False) -> torch.Tensor:
        return mlp_forward(self.actor, self.obs_norm(obs), "grad" if bf16_grad else None)

    def value(self, obs: torch.Tensor, bf16: bool = False) -> torch.Tensor:
        return mlp_forward(self.critic, self.obs_norm(obs), "hidden" if bf16 else None).squeeze(-1)

    def log_prob(self, mean: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        z = (actions - mean) / self.log_std.exp()
        return (-0.5 * z.pow(2) - self.log_std - 0.5 * math.log(2 * math.pi)).sum(-1)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = False,
            generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(actions, log-probs, values) for a batch of raw observations."""
        return self.act_with_mean(obs, deterministic, generator)[:3]

    @torch.no_grad()
    def act_with_mean(self, obs: torch.Tensor, deterministic: bool = False,
                      generator: torch.Generator | None = None):
        """(actions, log-probs, values, means): ``act`` and the means it drew around, which a
        rollout keeps so the update need not compute them again (``Batch.mean_old``)."""
        mean = self.mean_action(obs)
        if deterministic:
            a = mean
        else:
            a = mean + self.log_std.exp() * torch.randn(mean.shape, generator=generator)
        return a, self.log_prob(mean, a), self.value(obs), mean


# ==========================================================================================
# Advantages and value targets
# ==========================================================================================
def compute_gae(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor,
                dones: torch.Tensor, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE(lambda) advantages and TD(lambda) targets, all (T, N).

    ``next_values[t]`` is the value of the state after step t: V(obs_{t+1}) within an
    episode, V(final_obs) after a timeout, 0 after a fall. ``dones[t]`` (either ending)
    stops the lambda-recursion at the episode boundary.
    """
    T = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(T)):
        delta = rewards[t] + gamma * next_values[t] - values[t]
        last = delta + gamma * lam * (1.0 - dones[t]) * last
        advantages[t] = last
    return advantages, advantages + values


# ==========================================================================================
# The update
# ==========================================================================================
def make_optimizer(params, lr: float, cfg: PPOConfig) -> torch.optim.Optimizer:
    if cfg.optimizer == "sgd":
        return torch.optim.SGD(params, lr=lr, momentum=cfg.momentum)
    # fused: one kernel over all parameters instead of a few ops per tensor; the update of the CPU
    # experiments' networks ([512, 256], 72 minibatch steps) took 0.36 s instead of 0.44 (median of 6)
    return torch.optim.Adam(params, lr=lr, fused=True)


def critic_loss(net: ActorCritic, mb_obs: torch.Tensor, mb_targets: torch.Tensor, bf16: bool = False) -> torch.Tensor:
    return (net.value(mb_obs, bf16) - mb_targets).pow(2).mean()


def actor_loss(net: ActorCritic, mb_obs, mb_actions, mb_logp_old, mb_adv, mb_mean_old, cfg: PPOConfig):
    """Clipped surrogate + action-bound penalty; returns (loss, surrogate, bound, clip_frac, kl).

    ``kl`` is KL(old || current) of the two Gaussians, exact for a shared fixed std:
    sum over actions of (mean_old - mean)^2 / (2 std^2), averaged over the minibatch.
    """
    mean = net.mean_action(mb_obs, cfg.update_bf16)
    ratio = (net.log_prob(mean, mb_actions) - mb_logp_old).exp()
    surr = -torch.min(mb_adv * ratio, mb_adv * ratio.clamp(1 - cfg.clip, 1 + cfg.clip)).mean()
    violation = (mean - 1.0).clamp_min(0).pow(2) + (-1.0 - mean).clamp_min(0).pow(2)
    bound = violation.sum(-1).mean()
    with torch.no_grad():
        clip_frac = ((ratio - 1).abs() > cfg.clip).float().mean()
        kl = ((mb_mean_old - mean).pow(2) / (2 * net.log_std.exp().pow(2))).sum(-1).mean()
    return surr + cfg.bound_weight * bound, surr, bound, clip_frac, kl


def adapt_lr(opt: torch.optim.Optimizer, kl: float, cfg: PPOConfig) -> None:
    """The adaptive-KL rule: shrink the actor rate when a step went too far, grow it when too timid."""
    for g in opt.param_groups:
        if kl > 2.0 * cfg.desired_kl:
            g["lr"] = max(g["lr"] / 1.5, cfg.min_lr)
        elif kl < 0.5 * cfg.desired_kl:
            g["lr"] = min(g["lr"] * 1.5, cfg.max_lr)


MAX_WIDTH = 65536  # wider layers are a typo, not a network this machine can hold

@dataclass
class Batch:
    """One rollout, flattened to (T * N, ...)."""

    obs: torch.Tensor
    actions: torch.Tensor
    logp: torch.Tensor
    advantages: torch.Tensor
    targets: torch.Tensor
    # The behaviour policy's means (for the KL statistics; the ratios use ``logp``). None: the
    # update computes them, which is the same numbers as long as the networks and the observation
    # normalizer have not changed since the rollout (the trainer updates the normalizer after it).
    mean_old: torch.Tensor | None = None


@dataclass
class UpdateStats:
    critic_loss: float = 0.0
    actor_loss: float = 0.0
    surrogate: float = 0.0
    bound_loss: float = 0.0
    clip_frac: float = 0.0
    kl: float = 0.0
    actor_lr: float = 0.0
    nonfinite: bool = False
    extra: dict = field(default_factory=dict)


class PPO:
    """Owns the networks and the two optimizers; ``update`` runs one iteration's epochs."""

    def __init__(self, obs_size: int, act_size: int, cfg: PPOConfig, rest_action: np.ndarray | None = None):
        self.cfg = cfg
        self.net = ActorCritic(obs_size, act_size, cfg)
        if cfg.actor_init == "rest_pose" and rest_action is not None:
            with torch.no_grad():
                self.net.actor[-1].bias.copy_(torch.as_tensor(rest_action, dtype=torch.float32))
        self.actor_opt = make_optimizer(self.net.actor.parameters(), cfg.actor_lr, cfg)
        self.critic_opt = make_optimizer(self.net.critic.parameters(), cfg.critic_lr, cfg)

    def update(self, batch: Batch, num_envs: int, generator: torch.Generator | None = None) -> UpdateStats:
        cfg, net = self.cfg, self.net
        stats = UpdateStats()
        b_size = batch.obs.shape[0]
        b_adv = batch.advantages
        b_adv = ((b_adv - b_adv.mean()) / (b_adv.std() + 1e-8)).clamp(-cfg.adv_clip, cfg.adv_clip)

        # --- critic first: MSE to the TD(lambda) targets -------------------------------
        mb_size = min(b_size, cfg.critic_minibatch_envs * num_envs)
        losses = []
        for _ in range(cfg.critic_epochs):
            b_perm = torch.randperm(b_size, generator=generator)
            for start in range(0, b_size, mb_size):
                mb = b_perm[start:start + mb_size]
                loss = critic_loss(net, batch.obs[mb], batch.targets[mb], cfg.update_bf16)
                if not torch.isfinite(loss):
                    stats.nonfinite = True
                    return stats
                self.critic_opt.zero_grad(set_to_none=True)
                loss.backward()
                self.critic_opt.step()
                losses.append(loss.item())
        stats.critic_loss = float(np.mean(losses))

        # --- then the actor: clipped surrogate + action-bound penalty --------------------
        mb_size = min(b_size, cfg.actor_minibatch_envs * num_envs)
        b_mean_old = batch.mean_old
        if b_mean_old is None:
            with torch.no_grad():
                b_mean_old = net.mean_action(batch.obs)  # the normalizer is only updated after this update
        rows = []
        for _ in range(cfg.actor_epochs):
            b_perm = torch.randperm(b_size, generator=generator)
            for start in range(0, b_size, mb_size):
                mb = b_perm[start:start + mb_size]
                loss, surr, bound, cf, kl = actor_loss(net, batch.obs[mb], batch.actions[mb], batch.logp[mb],
                                                       b_adv[mb], b_mean_old[mb], cfg)
                if not torch.isfinite(loss):
                    stats.nonfinite = True
                    return stats
                self.actor_opt.zero_grad(set_to_none=True)
                loss.backward()
                self.actor_opt.step()
                rows.append((loss.item(), surr.item(), bound.item(), cf.item(), kl.item()))
        stats.actor_loss, stats.surrogate, stats.bound_loss, stats.clip_frac, _ = (float(v) for v in np.mean(rows, 0))
        with torch.no_grad():  # how far this whole update moved the policy, over the whole rollout
            stats.kl = float(((b_mean_old - net.mean_action(batch.obs)).pow(2)
                              / (2 * net.log_std.exp().pow(2))).sum(-1).mean())
        if cfg.lr_schedule == "adaptive_kl":
            adapt_lr(self.actor_opt, stats.kl, cfg)
        stats.actor_lr = float(self.actor_opt.param_groups[0]["lr"])
        if not all(torch.isfinite(p).all() for p in net.parameters()):
            stats.nonfinite = True
        return stats

    # --- state (for checkpoints and rollback) -------------------------------------------
    def state(self) -> dict:
        return {"net": self.net.state_dict(), "actor_opt": self.actor_opt.state_dict(),
                "critic_opt": self.critic_opt.state_dict()}

    def load_state(self, st: dict) -> None:
        self.net.load_state_dict(st["net"])
        for opt, key in ((self.actor_opt, "actor_opt"), (self.critic_opt, "critic_opt")):
            # the saved groups carry the implementation they were stepped with (a checkpoint from
            # before Adam was fused says fused = None); this version's choice is kept
            impl = [{k: g[k] for k in ("fused", "foreach") if k in g} for g in opt.param_groups]
            opt.load_state_dict(st[key])
            for g, kept in zip(opt.param_groups, impl):
                g.update(kept)
