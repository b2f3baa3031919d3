"""The SMP reward: ensemble score distillation of a frozen prior, exp-transformed.

    r = reward_scale * exp(-w_s * mean_{i in K} L_i / max(mu_i, 1e-4)),
    L_i = mean over window dims of ||eps_hat_i - eps_i||^2,  K = {22, 15, 8} for N = 50,

with fresh noise at every evaluation and mu_i a count-weighted running mean of L_i per
timestep (initialised to 1, frozen after ``normalizer_samples`` windows). As in the
reference, each call uses the statistics from before the call, then folds its own losses
in; so one call per PPO iteration means each iteration is normalized by the previous ones.
The reward takes batches of raw feature windows and knows nothing of MuJoCo or Qt.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from core.diffusion.sds import sds_losses
from core.errors import ConfigError

PAPER_TIMESTEPS = (22, 15, 8)  # 0.44N, 0.30N, 0.16N for N = 50


def ensemble_timesteps(num_steps: int, fractions=(0.44, 0.30, 0.16)) -> tuple[int, ...]:
    return tuple(int(round(f * num_steps)) for f in fractions)


@dataclass
class RewardOutput:
    rewards: np.ndarray  # (B,) in [0, reward_scale]
    losses: np.ndarray  # (B, K) raw SDS loss per timestep
    normalized: np.ndarray  # (B, K) losses / mu


class SMPReward:
    def __init__(self, prior, eps_fn=None, timesteps: tuple[int, ...] | None = None,
                 loss_scale: float = 6.0, reward_scale: float = 1.0,
                 normalizer_samples: float = 1e8, chunk: int = 4096, seed: int | None = 0,
                 bf16: bool = False):
        self.prior = prior
        self.eps_fn = eps_fn if eps_fn is not None else prior.eps_fn()
        self.timesteps = tuple(timesteps) if timesteps is not None else ensemble_timesteps(prior.schedule.num_steps)
        for name, v in (("loss_scale", loss_scale), ("reward_scale", reward_scale)):
            if not np.isfinite(v) or v < 0:
                raise ConfigError(f"{name} must be a finite number >= 0, got {v}")
        self.loss_scale = float(loss_scale)
        self.reward_scale = float(reward_scale)
        self.normalizer_samples = float(normalizer_samples)
        self.chunk = int(chunk)
        self.bf16 = bf16
        # Its own generator: the noise draws repeat under one seed whatever else draws random numbers
        # (None: torch's global generator).
        self.generator = torch.Generator().manual_seed(seed) if seed is not None else None
        self.mu = np.ones(len(self.timesteps))
        self.count = 0.0

    @property
    def window_shape(self) -> tuple[int, int]:
        return self.prior.window, self.prior.channels

    def _check(self, windows) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(windows) if not isinstance(windows, torch.Tensor) else windows,
                            dtype=torch.float32)
        if x.dim() != 3 or tuple(x.shape[1:]) != self.window_shape:
            raise ConfigError(f"reward windows must have shape (batch, {self.window_shape[0]}, "
                              f"{self.window_shape[1]}), got {tuple(x.shape)}")
        return x

    def losses(self, windows, generator: torch.Generator | None = None) -> np.ndarray:
        """Raw SDS losses ``(B, K)``, the noise drawn from ``generator`` (default: the reward's own)."""
        x = self.prior.normalize(self._check(windows))
        return sds_losses(self.prior, x, self.timesteps, eps_fn=self.eps_fn,
                          generator=self.generator if generator is None else generator,
                          chunk=self.chunk, bf16=self.bf16).numpy().astype(np.float64)

    def __call__(self, windows, update: bool = True, losses: np.ndarray | None = None) -> RewardOutput:
        """Rewards for ``windows``; ``losses`` (from :meth:`losses`, computed earlier, e.g. while
        the simulation ran on) skips the denoiser calls. Normalizing and recording happen here,
        in call order, so precomputed losses give the same running means."""
        L = self.losses(windows) if losses is None else np.asarray(losses, dtype=np.float64)
        if L.shape != (len(windows), len(self.timesteps)):
            raise ConfigError(f"precomputed losses must have shape ({len(windows)}, {len(self.timesteps)}), "
                              f"got {L.shape}")
        finite = np.isfinite(L).all(axis=1)
        norm = L / np.maximum(self.mu, 1e-4)
        r = self.reward_scale * np.exp(-self.loss_scale * norm.mean(axis=1))
        r = np.where(finite, r, 0.0)  # a non-finite window earns nothing and is not recorded
        if update:
            self.record(L[finite])
        return RewardOutput(rewards=r, losses=L, normalized=norm)

    def residuals(self, windows) -> np.ndarray:
        """Squared ε error per timestep and channel, ``(B, K, W, C)``, one denoiser pass (fp32): its
        mean over the last two axes is :meth:`losses`, so one pass can give the reward (``losses=``)
        and :meth:`body_heat` (``residuals=``) together."""
        from core.diffusion.sds import sds_residuals

        x = self.prior.normalize(self._check(windows))
        return sds_residuals(self.prior, x, self.timesteps, eps_fn=self.eps_fn, generator=self.generator).numpy()

    def body_heat(self, windows, spec, residuals: np.ndarray | None = None) -> np.ndarray:
        """Per-body disagreement of the prior, ``(B, num_bodies)``: each body's channels' squared
        ε error over the window and the ensemble timesteps, divided by the running mean loss of
        each timestep. About 1 where the body moves as the prior expects, higher where not.
        ``residuals`` (from :meth:`residuals` of the same windows) skips the denoiser pass."""
        res = self.residuals(windows) if residuals is None else np.asarray(residuals)
        res = res / np.maximum(self.mu, 1e-4)[None, :, None, None]
        per_channel = res.mean(axis=(1, 2))  # (B, C)
        return np.stack([per_channel[:, idx].mean(axis=1) for idx in self.prior.layout.body_channels(spec)], axis=1)

    def record(self, losses: np.ndarray) -> None:
        """Fold losses into the running means (until ``normalizer_samples`` windows)."""
        n = len(losses)
        if n == 0 or self.count >= self.normalizer_samples:
            return
        total = self.count + n
        self.mu = (self.mu * self.count + np.abs(losses).sum(axis=0)) / total
        self.count = total

    def state_dict(self) -> dict:
        return {"mu": self.mu.tolist(), "count": self.count, "timesteps": list(self.timesteps)}

    def load_state_dict(self, d: dict) -> None:
        if list(d["timesteps"]) != list(self.timesteps):
            raise ConfigError(f"reward state is for timesteps {d['timesteps']}, not {list(self.timesteps)}")
        self.mu = np.asarray(d["mu"], dtype=float)
        self.count = float(d["count"])
