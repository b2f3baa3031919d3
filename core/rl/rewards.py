"""Reward models the trainer adds to the task reward: SMP (ensemble or one random timestep), none.

Architecture: the trainer knows only the ``RewardModel`` protocol and a registry of builders
keyed by ``TrainerConfig.reward``. A builder gets the config and the env and returns a model;
the model scores a whole rollout's prior windows in one call after collection (as the
reference does), may learn from them after the PPO update (AMP's discriminator does), and
saves its state as JSON plus tensors inside the policy checkpoint. AMP and AMP-frozen plug in
with ``register_reward("amp", builder)`` without touching the trainer (``core.rl.amp_reward``,
imported at the end of this module so that every built-in reward is known to ``build_reward``).
"""
from __future__ import annotations

import os
from typing import Callable, Protocol

import numpy as np
import torch

from core.errors import ConfigError, MismatchError


class RewardModel(Protocol):
    name: str

    def rewards(self, windows: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        """Rewards ``(M,)`` for raw feature windows ``(M, W, C)``, plus scalar stats to log."""

    def after_update(self, windows: np.ndarray) -> dict[str, float]:
        """Called once per iteration after the PPO update (e.g. train a discriminator)."""

    # Optional: a model with ``overlappable`` True also has ``losses(windows, seed)`` (the expensive,
    # state-free part, run on slices of the rollout while the simulation steps on, its noise drawn
    # from ``seed``), ``slice_seed()`` (each slice's seed, drawn in rollout order) and accepts
    # ``rewards(windows, losses=...)`` with their concatenation.

    def state(self) -> tuple[dict, dict[str, torch.Tensor]]:
        """(JSON-able state, tensors) to store in the checkpoint."""

    def load_state(self, meta: dict, tensors: dict[str, torch.Tensor]) -> None:
        ...


Builder = Callable[..., RewardModel]
_BUILDERS: dict[str, Builder] = {}


def register_reward(name: str) -> Callable[[Builder], Builder]:
    def deco(fn: Builder) -> Builder:
        _BUILDERS[name] = fn
        return fn
    return deco


def reward_names() -> list[str]:
    return sorted(_BUILDERS)


def build_reward(cfg, env) -> RewardModel:
    try:
        builder = _BUILDERS[cfg.reward]
    except KeyError:
        raise ConfigError(f"unknown reward {cfg.reward!r}; known rewards: {', '.join(reward_names())}") from None
    return builder(cfg, env)


# ==========================================================================================
class NoReward:
    """reward = "none": task reward only."""

    name = "none"

    def rewards(self, windows):
        return np.zeros(len(windows)), {}

    def after_update(self, windows):
        return {}

    def state(self):
        return {}, {}

    def load_state(self, meta, tensors):
        pass


@register_reward("none")
def _build_none(cfg, env) -> RewardModel:
    return NoReward()


# ==========================================================================================
def load_checked_prior(path: str, env):
    """Load a prior checkpoint and refuse it (MismatchError) if it was made for another character/layout."""
    return _load_fitting_prior(path, env.spec, env.feature_layout)


def _load_fitting_prior(path: str, spec, want):
    from core.diffusion.checkpoint import load_prior

    if not path:
        raise ConfigError("reward 'smp' needs 'prior' (a prior checkpoint) or a 'recipe' that names one")
    from core.paths import resolve_project_path

    prior = load_prior(resolve_project_path(path))
    try:
        check_prior_matches(prior, spec, want)
    except MismatchError as exc:
        raise MismatchError(f"{path}: {exc}") from None
    return prior


def check_prior_matches(prior, spec, want) -> None:
    """Refuse (MismatchError) a prior made for another character than ``spec`` or other windows than the
    env's feature layout ``want``."""
    if prior.character_id != spec.character_id:
        raise MismatchError(f"the prior was trained for character {prior.character_id!r}, but the env simulates "
                            f"{spec.character_id!r}; train a prior on this character's motions")
    if prior.layout.frame != want.frame:
        raise MismatchError(f"the prior judges '{prior.layout.frame}'-frame windows, but this env makes "
                            f"'{want.frame}'-frame ones; " + ("set global_obs = true in the trainer config"
                            if prior.layout.frame == "world" else "train the prior with frame = \"world\" "
                            "or set global_obs = false"))
    prior.layout.check_matches(want)
    if (prior.window, prior.channels) != (want.window, want.per_frame):
        raise MismatchError(f"the prior's windows are {prior.window}x{prior.channels}, the env makes "
                            f"{want.window}x{want.per_frame}")


def check_prior_inputs(cfg, styles: list[str] | None = None) -> None:
    """What building this config's SMP reward would refuse, found before any env is built (the queue
    checks a job with it when it is added, not hours later when it starts): a prior or recipe file that
    is missing or of another kind, a prior for another character or feature frame, a style the prior
    lacks (``styles``: each style a sweep will give the job; default the config's own), a recipe whose
    styles or masks do not fit it, diffusion_steps beyond its noise levels.
    It loads the prior (a few MB, well under a second), but builds no env."""
    if cfg.reward != "smp":
        return
    from core.character.humanoid import humanoid
    from core.motion.features import feature_layout

    spec = humanoid()  # the env's character and window layout (core.sim.vec_env)
    prior = _load_fitting_prior(prior_path(cfg), spec,
                                feature_layout(spec, frame="world" if cfg.global_obs else "heading"))
    _check_timesteps(cfg, prior)
    try:
        if cfg.recipe:
            from core.prior.recipe import Recipe, check_recipe

            check_recipe(Recipe.load(cfg.recipe).root, prior.styles, prior.layout, spec)
            return
        from core.diffusion.prior import style_index

        for st in (styles if styles is not None else [cfg.style]):
            if st:
                style_index(prior.styles, st)
    except ConfigError as exc:  # which file the refusal is about: the recipe, else the prior
        raise ConfigError(f"{cfg.recipe or prior_path(cfg)}: {exc}") from None


class SMPRewardModel:
    """The SMP reward (``core.prior.reward.SMPReward``), or the random-single-timestep ablation.

    Ablation: each window gets one timestep drawn uniformly from ``[min K, max K]`` of the
    ensemble K (so the same noise band, one level instead of three), normalized by a running
    mean per timestep of all N, with the same exp transform.
    """

    name = "smp"

    def __init__(self, prior, eps_fn, timesteps: tuple[int, ...] | None, loss_scale: float,
                 normalizer_samples: float, bf16: bool, random_single_timestep: bool, seed: int,
                 chunk: int = 4096):
        from core.prior.reward import SMPReward

        self.inner = SMPReward(prior, eps_fn=eps_fn, timesteps=timesteps, loss_scale=loss_scale,
                               normalizer_samples=normalizer_samples, chunk=chunk, seed=seed, bf16=bf16)
        self.random_single = bool(random_single_timestep)
        n = prior.schedule.num_steps
        self.mu = np.ones(n)
        self.count = np.zeros(n)
        self.rng = np.random.default_rng(seed + 1)

    @property
    def timesteps(self) -> tuple[int, ...]:
        return self.inner.timesteps

    @property
    def overlappable(self) -> bool:
        """Whether :meth:`losses` may run ahead on finished rollout steps (not for the ablation,
        whose per-window timestep draw happens in :meth:`rewards`)."""
        return not self.random_single

    def slice_seed(self) -> int:
        """The noise seed of the rollout's next slice, drawn from the reward's own stream (saved
        in checkpoints) in rollout order, so a slice's losses are the same whichever thread
        computes them, and whenever."""
        g = self.inner.generator
        if g is None:  # an unseeded reward: any seed (not torch.seed(), which reseeds torch's global stream)
            return int.from_bytes(os.urandom(8), "little") % 2 ** 62
        return int(torch.randint(0, 2 ** 62, (1,), generator=g))

    def losses(self, windows, seed: int | None = None) -> np.ndarray:
        """The denoiser work for a slice of the rollout's windows, its noise from ``seed`` (from
        :meth:`slice_seed`; None: the reward's own stream); pass the concatenation to ``rewards``."""
        if seed is None:
            return self.inner.losses(windows)
        return self.inner.losses(windows, generator=torch.Generator().manual_seed(seed))

    def rewards(self, windows, losses: np.ndarray | None = None):
        if self.random_single:
            return self._single(windows)
        out = self.inner(windows, update=True, losses=losses)
        stats = {"smp_reward_mean": float(out.rewards.mean()), "smp_reward_std": float(out.rewards.std())}
        for k, t in enumerate(self.timesteps):
            stats[f"sds_loss_t{t}"] = float(np.nanmean(out.losses[:, k]))
        stats["sds_loss_normalized"] = float(np.nanmean(out.normalized))
        return out.rewards, stats

    def _single(self, windows):
        from core.diffusion.sds import sds_losses

        inner = self.inner
        x = inner.prior.normalize(inner._check(windows))
        lo, hi = min(self.timesteps), max(self.timesteps)
        ts = self.rng.integers(lo, hi + 1, size=len(x))
        L = np.zeros(len(x))
        for t in np.unique(ts):
            sel = np.flatnonzero(ts == t)
            L[sel] = sds_losses(inner.prior, x[torch.as_tensor(sel)], (int(t),), eps_fn=inner.eps_fn,
                                generator=inner.generator, chunk=inner.chunk, bf16=inner.bf16)[:, 0].numpy()
        finite = np.isfinite(L)
        norm = L / np.maximum(self.mu[ts], 1e-4)
        r = np.where(finite, inner.reward_scale * np.exp(-inner.loss_scale * norm), 0.0)
        if self.count.sum() < inner.normalizer_samples:
            for t in np.unique(ts[finite]):
                v = np.abs(L[finite & (ts == t)])
                total = self.count[t] + len(v)
                self.mu[t] = (self.mu[t] * self.count[t] + v.sum()) / total
                self.count[t] = total
        stats = {"smp_reward_mean": float(r.mean()), "smp_reward_std": float(r.std()),
                 "sds_loss_single": float(np.nanmean(L)), "sds_loss_normalized": float(np.nanmean(norm))}
        return r, stats

    def after_update(self, windows):
        return {}

    def state(self):
        # The SDS noise stream too: without it a resumed run would draw its first iterations' noise again.
        noise = {"smp.noise_rng": self.inner.generator.get_state()} if self.inner.generator is not None else {}
        return {"inner": self.inner.state_dict(), "single_mu": self.mu.tolist(),
                "single_count": self.count.tolist(), "rng": self.rng.bit_generator.state}, noise

    def load_state(self, meta, tensors):
        self.inner.load_state_dict(meta["inner"])
        self.mu = np.asarray(meta["single_mu"], dtype=float)
        self.count = np.asarray(meta["single_count"], dtype=float)
        self.rng.bit_generator.state = meta["rng"]
        if "smp.noise_rng" in tensors and self.inner.generator is not None:  # checkpoints before it restart the stream
            try:
                self.inner.generator.set_state(tensors["smp.noise_rng"])
            except (RuntimeError, TypeError) as exc:
                raise ValueError(f"reward.smp.noise_rng is not a generator state ({exc})") from None


def smp_eps_fn(cfg, prior, env):
    """The ε-function: the recipe's composition if one is given, else a style with CFG."""
    if cfg.recipe:
        from core.prior.recipe import Recipe, compile_recipe

        return compile_recipe(Recipe.load(cfg.recipe).root, prior, env.spec)
    return prior.eps_fn(cfg.style or None, cfg.cfg_weight)


def prior_path(cfg) -> str:
    if cfg.prior:
        return cfg.prior
    if cfg.recipe:
        from core.prior.recipe import Recipe

        return Recipe.load(cfg.recipe).prior
    return ""


def _check_timesteps(cfg, prior) -> None:
    n = prior.schedule.num_steps
    bad = [t for t in cfg.diffusion_steps if not 0 <= t < n]
    if bad:
        raise ConfigError(f"diffusion_steps {cfg.diffusion_steps}: the prior {prior_path(cfg)} has {n} noise levels, "
                          f"so each must be in 0..{n - 1} (the paper's ensemble is 0.44N, 0.30N, 0.16N; empty = that)")


@register_reward("smp")
def _build_smp(cfg, env) -> RewardModel:
    prior = load_checked_prior(prior_path(cfg), env)
    _check_timesteps(cfg, prior)
    ts = tuple(cfg.diffusion_steps) or None
    try:
        eps_fn = smp_eps_fn(cfg, prior, env)
    except ConfigError as exc:  # a style or mask the prior cannot give: say which file asked for it
        raise ConfigError(f"{cfg.recipe or prior_path(cfg)}: {exc}") from None
    return SMPRewardModel(prior, eps_fn, ts, cfg.sds_loss_scale,
                          cfg.reward_normalizer_samples, cfg.reward_bf16, cfg.random_single_timestep,
                          seed=cfg.seed + 7919, chunk=cfg.reward_chunk)


# The AMP baselines live in their own module; importing it registers "amp" and "amp_frozen".
from core.rl import amp_reward as _amp_reward  # noqa: E402,F401
