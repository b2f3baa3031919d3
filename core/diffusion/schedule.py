"""The discrete noise schedule: cosine betas ("squaredcos_cap_v2", as diffusers) over N steps.

Timesteps are integers 0..N-1; t = 0 is the least noisy. ``alphas_cumprod[t]`` is ᾱ_t.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from core.errors import ConfigError
from core.values import is_int

KINDS = ("squaredcos_cap_v2",)
# Far above any useful schedule (the reference uses 50): the betas are built in a Python loop and
# every sampler walks all N steps, so a header saying 1e9 would otherwise hang and fill memory.
MAX_STEPS = 10_000


def cosine_betas(n: int, max_beta: float = 0.999) -> torch.Tensor:
    """Betas of the cosine schedule (Nichol & Dhariwal), float64, as diffusers builds them."""
    def abar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    return torch.tensor([min(1 - abar((i + 1) / n) / abar(i / n), max_beta) for i in range(n)],
                        dtype=torch.float64)


@dataclass
class NoiseSchedule:
    """ᾱ_t and the conversions between x_t, x0 and ε."""

    num_steps: int = 50
    kind: str = "squaredcos_cap_v2"

    def __post_init__(self) -> None:
        if not isinstance(self.kind, str) or self.kind not in KINDS:
            raise ConfigError(f"unknown beta schedule {self.kind!r}; known: {list(KINDS)}")
        n = self.num_steps
        if not is_int(n) or not 2 <= n <= MAX_STEPS:
            raise ConfigError(f"the schedule's number of diffusion steps must be an integer in 2..{MAX_STEPS}, "
                              f"got {n!r}")
        self.betas = cosine_betas(self.num_steps)
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)

    def to_dict(self) -> dict:
        return {"num_steps": self.num_steps, "kind": self.kind}

    @classmethod
    def from_dict(cls, d: dict) -> "NoiseSchedule":
        """From a checkpoint header; ConfigError when it is not a valid schedule (no coercion:
        a 1.5 or "50" there means a damaged file, not a value to round)."""
        if not isinstance(d, dict) or "num_steps" not in d or "kind" not in d:
            raise ConfigError(f"a schedule must be a table with 'num_steps' and 'kind', got {d!r}")
        return cls(num_steps=d["num_steps"], kind=d["kind"])

    def _coef(self, t: torch.Tensor, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a = self.alphas_cumprod.to(like.device)[t.long()].to(like.dtype)
        a = a.reshape(a.shape + (1,) * (like.dim() - a.dim()))
        return a.sqrt(), (1.0 - a).sqrt()

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """x_t = √ᾱ_t·x0 + √(1−ᾱ_t)·ε."""
        sa, sb = self._coef(t, x0)
        return sa * x0 + sb * noise

    def x0_from_eps(self, x_t: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        sa, sb = self._coef(t, x_t)
        return (x_t - sb * eps) / sa

    def eps_from_x0(self, x_t: torch.Tensor, t: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
        sa, sb = self._coef(t, x_t)
        return (x_t - sa * x0) / sb
