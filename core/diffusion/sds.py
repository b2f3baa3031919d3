"""Score-distillation losses of feature windows under a prior: the SMP reward's raw signal.

For each timestep t: draw ε, noise the (normalized) window to x_t, ask the denoiser for ε̂
and take the mean squared error over all window dims (FACTS §5; the DDIM x̂0 round trip of
the reference code returns ε̂ itself, so it is skipped). All timesteps of a chunk run as one
stacked batch under no_grad.
"""
from __future__ import annotations

from contextlib import nullcontext
from typing import Callable, Sequence

import torch

EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
DEFAULT_TIMESTEPS = (22, 15, 8)


@torch.no_grad()
def sds_losses(prior, windows_normalized: torch.Tensor, timesteps: Sequence[int] = DEFAULT_TIMESTEPS,
               eps_fn: EpsFn | None = None, generator: torch.Generator | None = None,
               chunk: int = 4096, bf16: bool = False, noise: torch.Tensor | None = None) -> torch.Tensor:
    """(B, len(timesteps)) mean squared ε error of each window at each timestep.

    ``noise`` (optional, ``(len(timesteps), B, W, C)``) fixes ε instead of drawing it, so two
    code paths can be compared on the same draw (benchmarks).
    """
    x0 = torch.as_tensor(windows_normalized, dtype=torch.float32)
    if x0.dim() != 3:
        raise ValueError(f"expected normalized windows (B, W, C), got shape {tuple(x0.shape)}")
    fn = eps_fn if eps_fn is not None else prior.eps_fn()
    ts = torch.as_tensor(list(timesteps), dtype=torch.long, device=x0.device)
    if len(ts) == 0 or int(ts.min()) < 0 or int(ts.max()) >= prior.schedule.num_steps:
        raise ValueError(f"timesteps must be in 0..{prior.schedule.num_steps - 1}, got {list(timesteps)}")
    T = len(ts)
    out = []
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext()
    for i in range(0, x0.shape[0], chunk):
        xb = x0[i:i + chunk]
        B = xb.shape[0]
        x = xb.repeat(T, 1, 1)  # timestep-major: rows [k*B, (k+1)*B) use ts[k]
        t = ts.repeat_interleave(B)
        if noise is not None:
            eps = noise[:, i:i + chunk].reshape(x.shape).to(x.device, torch.float32)
        else:
            eps = torch.randn(x.shape, generator=generator, device=x.device)
        x_t = prior.schedule.q_sample(x, t, eps)
        with ctx:
            eps_hat = fn(x_t, t)
        err = (eps_hat.float() - eps).pow(2).mean(dim=(1, 2))
        out.append(err.view(T, B).T)
    return torch.cat(out)


@torch.no_grad()
def sds_residuals(prior, windows_normalized: torch.Tensor, timesteps: Sequence[int] = DEFAULT_TIMESTEPS,
                  eps_fn: EpsFn | None = None, generator: torch.Generator | None = None) -> torch.Tensor:
    """Squared ε error per channel, ``(B, len(timesteps), W, C)``: where in the window (and so
    on which body) the prior disagrees. Its mean over the last two axes is :func:`sds_losses`."""
    x0 = torch.as_tensor(windows_normalized, dtype=torch.float32)
    fn = eps_fn if eps_fn is not None else prior.eps_fn()
    ts = torch.as_tensor(list(timesteps), dtype=torch.long)
    B, T = x0.shape[0], len(ts)
    x = x0.repeat(T, 1, 1)
    t = ts.repeat_interleave(B)
    eps = torch.randn(x.shape, generator=generator)
    err = (fn(prior.schedule.q_sample(x, t, eps), t).float() - eps).pow(2)
    return err.view(T, B, *x0.shape[1:]).transpose(0, 1)
