"""A loaded motion prior: the EMA denoiser with everything needed to judge or make windows.

A ``Prior`` is what the reward, the GSI sampler and the prior editor use. It is built by
``core.diffusion.checkpoint.load_prior`` (or directly after training) and never needs the
dataset it was trained on.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch

from core.diffusion.denoiser import Denoiser
from core.diffusion.schedule import NoiseSchedule
from core.errors import ConfigError
from core.motion.features import FeatureLayout, FeatureNormalizer

EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def style_index(styles: list[str], name: str) -> int:
    """Where a style name sits in a prior's vocabulary; ConfigError lists the known ones. A function of
    the vocabulary alone, so what only has a checkpoint's header (the editor, the queue) checks alike."""
    if name not in styles:
        known = ", ".join(styles) if styles else "none (this prior is unconditional)"
        raise ConfigError(f"unknown style {name!r}; known styles: {known}")
    return styles.index(name)


@dataclass
class Prior:
    denoiser: Denoiser  # the EMA weights, in eval mode
    normalizer: FeatureNormalizer
    layout: FeatureLayout
    schedule: NoiseSchedule
    styles: list[str] = field(default_factory=list)
    meta: dict = field(default_factory=dict)  # training-data summary, step, train config

    @property
    def character_id(self) -> str:
        return self.layout.character_id

    @property
    def window(self) -> int:
        return self.denoiser.cfg.window

    @property
    def channels(self) -> int:
        return self.denoiser.cfg.channels

    def fingerprint(self) -> str:
        """A short hash of what the prior computes with (weights, normalizer, styles): two priors
        with one fingerprint score alike, whatever their files are called."""
        h = hashlib.sha256()
        for k, v in sorted(self.denoiser.state_dict().items()):
            h.update(k.encode())
            h.update(v.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())  # any dtype
        for a in (self.normalizer.mean, self.normalizer.std):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        h.update(repr(self.styles).encode())
        return h.hexdigest()[:16]

    # --- normalization -------------------------------------------------------------------
    def _stats(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        m = torch.as_tensor(self.normalizer.mean, dtype=like.dtype, device=like.device)
        s = torch.as_tensor(self.normalizer.std, dtype=like.dtype, device=like.device)
        return m, s

    def normalize(self, x):
        """Raw feature windows → the network's normalized space (numpy or torch in, same out)."""
        if isinstance(x, torch.Tensor):
            m, s = self._stats(x)
            return (x - m) / s
        return self.normalizer.normalize(np.asarray(x))

    def denormalize(self, x):
        if isinstance(x, torch.Tensor):
            m, s = self._stats(x)
            return x * s + m
        return self.normalizer.denormalize(np.asarray(x))

    # --- conditioning --------------------------------------------------------------------
    def style_index(self, style: str | int | None) -> int:
        """Index of a style name (or id); None → the null label. Unknown names raise ConfigError."""
        null = len(self.styles)
        if style is None:
            return null
        if isinstance(style, str):
            return style_index(self.styles, style)
        i = int(style)
        if not 0 <= i <= null:
            raise ConfigError(f"style index {i} is out of range 0..{null} ({null} = unconditional)")
        return i

    def eps_fn(self, style: str | int | None = None, cfg_weight: float = 1.0) -> EpsFn:
        """ε(x_t, t) for a style with classifier-free guidance: ε∅ + w·(ε_c − ε∅).

        ``style=None`` (or a prior without styles) gives the unconditional ε; w = 1 gives ε_c.
        Without gradients it runs the folded inference path (``core.diffusion.folded``).
        """
        from core.diffusion.folded import folded

        net = folded(self.denoiser)
        c = self.style_index(style)
        null = len(self.styles)
        if not self.styles:
            return lambda x, t: net(x, t, None)

        def label(n: int, i: int, dev) -> torch.Tensor:
            return torch.full((n,), i, dtype=torch.long, device=dev)

        if c == null or cfg_weight == 1.0:
            return lambda x, t: net(x, t, label(x.shape[0], c, x.device))
        w = float(cfg_weight)

        def guided(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            B = x.shape[0]
            tt = t.expand(B) if t.numel() == 1 else t
            s = torch.cat([label(B, c, x.device), label(B, null, x.device)])
            e_c, e_0 = net(torch.cat([x, x]), torch.cat([tt, tt]), s).chunk(2)
            return e_0 + w * (e_c - e_0)

        return guided


def compiled(prior: Prior) -> Prior:
    """The same prior with a ``torch.compile``d denoiser (fixed batch shapes; the first call
    compiles for tens of seconds, later calls run about 1.25x faster on CPU). Build recipes
    and rewards from the returned prior so they call the compiled network."""
    from dataclasses import replace

    return replace(prior, denoiser=torch.compile(prior.denoiser, dynamic=False))
