"""The ε-prediction network: a small DiT over a window of feature frames (FACTS §4).

x (B, W, C) → 1×1 mix + residual → Linear C→width → + sinusoidal positions →
L × [adaLN-single modulated self-attention and SwiGLU MLP, LayerNorm without affine] →
Linear width→C → 1×1 mix + residual → ε̂ (B, W, C).

Conditioning: a sinusoidal timestep embedding through Linear–SiLU–Linear, plus (when the
prior has styles) a learned style embedding whose last row, index ``num_styles``, is the
null label used for classifier-free guidance. SiLU then one Linear give 6·width modulation
numbers shared by all blocks; each block adds its own learned 6×width table (PixArt-α).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from core.errors import ConfigError
from core.values import is_int


@dataclass(frozen=True)
class DenoiserConfig:
    width: int = 256
    layers: int = 2
    heads: int = 4
    mlp_ratio: int = 4
    num_styles: int = 0  # 0: unconditional; else style ids 0..num_styles-1, num_styles = null
    window: int = 10
    channels: int = 114
    time_channels: int = 256  # sinusoidal timestep embedding size

    def __post_init__(self) -> None:
        for k in ("width", "layers", "heads", "mlp_ratio", "window", "channels", "time_channels", "num_styles"):
            v = getattr(self, k)
            low = 0 if k == "num_styles" else 1
            if not is_int(v) or v < low:
                raise ConfigError(f"denoiser {k} must be an integer >= {low}, got {v!r}")
        # Checked after the types, so heads = 0 is the message above, not a ZeroDivisionError.
        if self.width % self.heads:
            raise ConfigError(f"denoiser width {self.width} is not divisible by heads {self.heads}: "
                              "heads must divide width")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "DenoiserConfig":
        if not isinstance(d, dict):
            raise ConfigError(f"a denoiser config must be a table of integers, got {d!r}")
        known = set(cls.__dataclass_fields__)
        bad = set(d) - known
        if bad:
            raise ConfigError(f"unknown denoiser field(s) {sorted(bad)}; known: {sorted(known)}")
        return cls(**d)  # __post_init__ checks the types: a damaged "width": 1.5 is not rounded


def sinusoidal(x: torch.Tensor, dim: int, flip_sin_to_cos: bool = True, max_period: float = 10000.0) -> torch.Tensor:
    """diffusers-style sinusoidal embedding of a 1-D tensor of (time or position) values."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=x.device) / half)
    arg = x.float()[:, None] * freqs[None]
    emb = torch.cat([torch.sin(arg), torch.cos(arg)], dim=-1)
    if flip_sin_to_cos:
        emb = torch.cat([emb[:, half:], emb[:, :half]], dim=-1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb


class SelfAttention(nn.Module):
    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width, bias=False)
        self.out = nn.Linear(width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, W, D = x.shape
        q, k, v = self.qkv(x).view(B, W, 3, self.heads, D // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v)
        return self.out(y.transpose(1, 2).reshape(B, W, D))


class SwiGLU(nn.Module):
    def __init__(self, width: int, hidden: int):
        super().__init__()
        self.proj_in = nn.Linear(width, 2 * hidden)
        self.proj_out = nn.Linear(hidden, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, gate = self.proj_in(x).chunk(2, dim=-1)
        return self.proj_out(h * F.silu(gate))


class Block(nn.Module):
    """PixArt-α block: modulated attention and MLP with gated residuals."""

    def __init__(self, width: int, heads: int, mlp_ratio: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-5)
        self.attn = SelfAttention(width, heads)
        self.norm2 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-5)
        self.mlp = SwiGLU(width, mlp_ratio * width)
        self.scale_shift_table = nn.Parameter(torch.randn(6, width) / width ** 0.5)

    def forward(self, x: torch.Tensor, mod: torch.Tensor) -> torch.Tensor:
        # mod: (B, 6, width) from the shared adaLN-single projection.
        shift_a, scale_a, gate_a, shift_m, scale_m, gate_m = (self.scale_shift_table[None] + mod).unbind(1)
        h = self.norm1(x) * (1 + scale_a[:, None]) + shift_a[:, None]
        x = x + gate_a[:, None] * self.attn(h)
        h = self.norm2(x) * (1 + scale_m[:, None]) + shift_m[:, None]
        return x + gate_m[:, None] * self.mlp(h)


class Denoiser(nn.Module):
    """Predicts the noise ε in a noised feature window x_t at integer timestep t."""

    def __init__(self, cfg: DenoiserConfig):
        super().__init__()
        self.cfg = cfg
        C, D = cfg.channels, cfg.width
        self.mix_in = nn.Conv1d(C, C, 1, bias=False)
        self.proj_in = nn.Linear(C, D, bias=False)
        self.register_buffer("pos", sinusoidal(torch.arange(max(32, cfg.window)), D, flip_sin_to_cos=False),
                             persistent=False)
        self.time_mlp = nn.Sequential(nn.Linear(cfg.time_channels, D), nn.SiLU(), nn.Linear(D, D))
        self.style_emb = nn.Embedding(cfg.num_styles + 1, D) if cfg.num_styles else None
        self.adaln = nn.Sequential(nn.SiLU(), nn.Linear(D, 6 * D))
        self.blocks = nn.ModuleList(Block(D, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.layers))
        self.proj_out = nn.Linear(D, C, bias=False)
        self.mix_out = nn.Conv1d(C, C, 1, bias=False)

    @property
    def null_style(self) -> int:
        return self.cfg.num_styles

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, style: torch.Tensor | None = None) -> torch.Tensor:
        B, W, C = x_t.shape
        if W != self.cfg.window or C != self.cfg.channels:
            raise ValueError(f"expected windows (B, {self.cfg.window}, {self.cfg.channels}), got {tuple(x_t.shape)}")
        x = x_t + self.mix_in(x_t.transpose(1, 2)).transpose(1, 2)
        h = self.proj_in(x) + self.pos[:W].to(x.dtype)
        emb = self.time_mlp(sinusoidal(t.reshape(-1).expand(B) if t.numel() == 1 else t, self.cfg.time_channels)
                            .to(x.dtype))
        if self.style_emb is not None:
            if style is None:
                style = torch.full((B,), self.null_style, dtype=torch.long, device=x.device)
            emb = emb + self.style_emb(style.long())
        elif style is not None and bool((style != 0).any()):
            raise ValueError("this prior has no styles; pass style=None")
        mod = self.adaln(emb).view(B, 6, -1)
        for blk in self.blocks:
            h = blk(h, mod)
        y = self.proj_out(h)
        return y + self.mix_out(y.transpose(1, 2)).transpose(1, 2)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad)
