"""Samplers over an ε-function: DDPM (every step) and DDIM (k steps, deterministic).

Both take ``eps_fn(x_t, t) -> ε̂`` (see ``Prior.eps_fn``; the reward's recipes compose
their own) and return windows in the prior's normalized space; ``Prior.denormalize`` turns
them into features. The update rules follow diffusers' DDPMScheduler (fixed-small variance,
no clipping) and DDIMScheduler (η = 0, "leading" spacing, final ᾱ = 1).
"""
from __future__ import annotations

from typing import Callable

import torch

from core.diffusion.schedule import NoiseSchedule
from core.errors import ConfigError
from core.values import is_finite_number, is_int

EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


CLIP_X0 = 15.0  # normalized units; real locomotion windows reach about ±10.6 (root travel over 0.3 s)


def _noise(shape, generator, device) -> torch.Tensor:
    return torch.randn(shape, generator=generator, device=device)


@torch.no_grad()
def ddpm_sample(eps_fn: EpsFn, schedule: NoiseSchedule, shape: tuple[int, ...],
                generator: torch.Generator | None = None, device: str | torch.device = "cpu",
                x_T: torch.Tensor | None = None, clip_x0: float | None = CLIP_X0) -> torch.Tensor:
    """Ancestral sampling through all N steps.

    x̂0 is clamped to ±``clip_x0`` (normalized units) at every step, as diffusers' samplers do
    by default: at t = N−1 the cosine schedule's ᾱ is ~1e-6, so any ε error is amplified
    ~1000× in x̂0, and an imperfect prior would otherwise diverge.
    """
    ab = schedule.alphas_cumprod.to(device)
    betas = schedule.betas.to(device)
    x = _noise(shape, generator, device) if x_T is None else x_T.to(device).float()
    for t in range(schedule.num_steps - 1, -1, -1):
        tt = torch.full((shape[0],), t, dtype=torch.long, device=device)
        eps = eps_fn(x, tt).float()
        a_t = ab[t]
        a_prev = ab[t - 1] if t > 0 else torch.ones((), dtype=ab.dtype, device=device)
        x0 = (x - (1 - a_t).sqrt() * eps) / a_t.sqrt()
        if clip_x0 is not None:
            x0 = x0.clamp(-clip_x0, clip_x0)
        c0 = a_prev.sqrt() * betas[t] / (1 - a_t)
        ct = (1 - betas[t]).sqrt() * (1 - a_prev) / (1 - a_t)
        x = (c0 * x0 + ct * x).float()
        if t > 0:
            var = ((1 - a_prev) / (1 - a_t) * betas[t]).clamp(min=1e-20)
            x = x + var.sqrt().float() * _noise(shape, generator, device)
    return x


def ddim_timesteps(num_steps: int, k: int) -> list[int]:
    if not 1 <= k <= num_steps:
        raise ConfigError(f"DDIM steps must be in 1..{num_steps}, got {k}")
    ratio = num_steps // k
    return [i * ratio for i in range(k)][::-1]


@torch.no_grad()
def ddim_sample(eps_fn: EpsFn, schedule: NoiseSchedule, shape: tuple[int, ...], steps: int = 10,
                generator: torch.Generator | None = None, device: str | torch.device = "cpu",
                x_T: torch.Tensor | None = None, clip_x0: float | None = CLIP_X0) -> torch.Tensor:
    """Deterministic DDIM (η = 0) in ``steps`` steps (x̂0 clamped as in :func:`ddpm_sample`)."""
    ab = schedule.alphas_cumprod.to(device)
    ts = ddim_timesteps(schedule.num_steps, steps)
    ratio = schedule.num_steps // steps
    x = _noise(shape, generator, device) if x_T is None else x_T.to(device).float()
    for t in ts:
        tt = torch.full((shape[0],), t, dtype=torch.long, device=device)
        eps = eps_fn(x, tt).float()
        a_t = ab[t]
        a_prev = ab[t - ratio] if t - ratio >= 0 else torch.ones((), dtype=ab.dtype, device=device)
        x0 = (x - (1 - a_t).sqrt() * eps) / a_t.sqrt()
        if clip_x0 is not None:
            x0 = x0.clamp(-clip_x0, clip_x0)
            eps = (x - a_t.sqrt() * x0) / (1 - a_t).sqrt()  # keep ε consistent with the clamped x̂0
        x = (a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps).float()
    return x


def sample_windows(prior, n: int, sampler: str = "ddpm", steps: int = 10, style=None, cfg_weight: float = 1.0,
                   generator: torch.Generator | None = None, batch: int = 256) -> torch.Tensor:
    """``n`` feature windows from a Prior, denormalized, in batches (GSI buffers, previews)."""
    for k, v in (("n", n), ("batch", batch)):
        if not is_int(v) or v < 1:
            raise ConfigError(f"{k} (windows to sample{' per batch' if k == 'batch' else ''}) must be a positive "
                              f"integer, got {v!r}")
    if not is_finite_number(cfg_weight):
        raise ConfigError("cfg_weight (the classifier-free guidance weight) must be a finite number, "
                          f"got {cfg_weight!r}")
    fn = prior.eps_fn(style, cfg_weight)
    out = []
    for i in range(0, n, batch):
        shape = (min(batch, n - i), prior.window, prior.channels)
        if sampler == "ddpm":
            x = ddpm_sample(fn, prior.schedule, shape, generator)
        elif sampler == "ddim":
            x = ddim_sample(fn, prior.schedule, shape, steps, generator)
        else:
            raise ConfigError(f"unknown sampler {sampler!r}; known: 'ddpm', 'ddim'")
        out.append(prior.denormalize(x))
    return torch.cat(out)
