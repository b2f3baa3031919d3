"""AMP baselines: an adversarial motion prior trained with the policy, or frozen.

The discriminator D reads the last ``frames`` frames of the same feature windows the SMP
reward reads (features are expressed in the last frame's heading frame, so the trailing
frames of a 10-frame window are exactly a shorter window's features). It is trained to
tell mocap windows (label 1) from the policy's (label 0):

    loss = 0.5 (BCE(D(agent), 0) + BCE(D(demo), 1))
           + w_gp * 0.5 (E|grad D(demo)|^2 + E|grad D(agent)|^2) + w_logit |W_logit|^2

and rewards the policy with r = -log(max(1 - sigmoid(D(x)), 1e-4)) * reward_scale.
Unlike SMP this needs the dataset during training: that is what the comparison shows.
AMP-frozen is the same discriminator trained alongside one policy, then reused with no
further updates (``frozen=True``).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from core.errors import ConfigError, DataError
from core.files import atomic_write_bytes


@dataclass
class AMPOutput:
    rewards: np.ndarray
    logits: np.ndarray


class RunningNorm(nn.Module):
    def __init__(self, size: int, clip: float = 10.0):
        super().__init__()
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("var", torch.ones(size))
        self.register_buffer("count", torch.tensor(1e-4))
        self.clip = clip

    def update(self, x: torch.Tensor) -> None:
        n = x.shape[0]
        m, v = x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = m - self.mean
        self.mean += delta * n / total
        self.var = (self.var * self.count + v * n + delta.pow(2) * self.count * n / total) / total
        self.count = total

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / (self.var.sqrt() + 1e-5)).clamp(-self.clip, self.clip)


class Discriminator(nn.Module):
    def __init__(self, in_size: int, hidden: tuple[int, ...] = (1024, 512)):
        super().__init__()
        self.norm = RunningNorm(in_size)
        layers: list[nn.Module] = []
        last = in_size
        for h in hidden:
            layers += [nn.Linear(last, h), nn.ReLU()]
            last = h
        self.body = nn.Sequential(*layers)
        self.logit = nn.Linear(last, 1)
        nn.init.uniform_(self.logit.weight, -1.0, 1.0)
        nn.init.zeros_(self.logit.bias)

    def forward(self, x_normed: torch.Tensor) -> torch.Tensor:
        return self.logit(self.body(x_normed)).squeeze(-1)


class AMPReward:
    """The AMP reward model; ``demo_windows`` are mocap feature windows ``(M, W, C)``."""

    def __init__(self, demo_windows: np.ndarray, frames: int = 2, hidden: tuple[int, ...] = (1024, 512),
                 lr: float = 2.5e-4, weight_decay: float = 1e-4, grad_penalty: float = 5.0,
                 logit_reg: float = 0.01, reward_scale: float = 2.0, replay_size: int = 200_000,
                 epochs: int = 2, minibatch: int = 512, frozen: bool = False, seed: int = 0):
        demo = np.asarray(demo_windows, dtype=np.float32)
        if demo.ndim != 3 or len(demo) == 0:
            raise ConfigError(f"AMP needs demo windows (M, W, C), got shape {demo.shape}")
        if not 1 <= frames <= demo.shape[1]:
            raise ConfigError(f"AMP frames must be in 1..{demo.shape[1]}, got {frames}")
        self.frames, self.window, self.channels = frames, demo.shape[1], demo.shape[2]
        self.demo = torch.as_tensor(self._slice(demo))
        self.disc = Discriminator(self.demo.shape[1], hidden)
        self.disc.norm.update(self.demo)
        self.opt = torch.optim.Adam(self.disc.parameters(), lr=lr, weight_decay=weight_decay)
        self.grad_penalty, self.logit_reg, self.reward_scale = grad_penalty, logit_reg, reward_scale
        self.replay = torch.zeros((replay_size, self.demo.shape[1]))
        self.replay_count = 0
        self.epochs, self.minibatch, self.frozen = epochs, minibatch, frozen
        self.rng = torch.Generator().manual_seed(seed)

    def _slice(self, windows: np.ndarray) -> np.ndarray:
        w = np.asarray(windows, dtype=np.float32)
        if w.ndim != 3 or w.shape[1:] != (self.window, self.channels):
            raise ConfigError(f"AMP windows must have shape (batch, {self.window}, {self.channels}), got {w.shape}")
        return w[:, -self.frames:].reshape(len(w), -1)

    @torch.no_grad()
    def __call__(self, windows) -> AMPOutput:
        x = torch.as_tensor(self._slice(windows))
        logits = self.disc(self.disc.norm(x))
        prob = torch.sigmoid(logits)
        r = -torch.log(torch.clamp(1.0 - prob, min=1e-4)) * self.reward_scale
        return AMPOutput(rewards=r.numpy().astype(np.float64), logits=logits.numpy())

    def _store(self, x: torch.Tensor) -> None:
        n = len(x)
        size = len(self.replay)
        if n >= size:
            self.replay[:] = x[-size:]
            self.replay_count = size
            return
        if self.replay_count < size:
            k = min(n, size - self.replay_count)
            self.replay[self.replay_count:self.replay_count + k] = x[:k]
            self.replay_count += k
            x = x[k:]
        if len(x):
            idx = torch.randint(0, size, (len(x),), generator=self.rng)
            self.replay[idx] = x

    def update(self, agent_windows) -> dict:
        """Train D on the new agent windows (plus replay) against demo windows; no-op when frozen."""
        if self.frozen:
            return {}
        x_new = torch.as_tensor(self._slice(agent_windows))
        self._store(x_new)
        self.disc.norm.update(torch.cat([x_new, self.demo[torch.randint(0, len(self.demo), (len(x_new),), generator=self.rng)]]))
        stats = {"amp_loss": 0.0, "amp_acc_demo": 0.0, "amp_acc_agent": 0.0}
        steps = 0
        n = len(x_new)
        for _ in range(self.epochs):
            order = torch.randperm(n, generator=self.rng)
            for i in range(0, n, self.minibatch):
                mb = order[i:i + self.minibatch]
                half = max(1, len(mb) // 2)
                agent = torch.cat([x_new[mb[:half]],
                                   self.replay[torch.randint(0, self.replay_count, (len(mb) - half,), generator=self.rng)]])
                demo = self.demo[torch.randint(0, len(self.demo), (len(mb),), generator=self.rng)]
                loss, acc_d, acc_a = self._loss(agent, demo)
                self.opt.zero_grad()
                loss.backward()
                self.opt.step()
                stats["amp_loss"] += float(loss.detach())
                stats["amp_acc_demo"] += acc_d
                stats["amp_acc_agent"] += acc_a
                steps += 1
        return {k: v / max(steps, 1) for k, v in stats.items()}

    def _loss(self, agent: torch.Tensor, demo: torch.Tensor):
        a = self.disc.norm(agent).requires_grad_(True)
        d = self.disc.norm(demo).requires_grad_(True)
        la, ld = self.disc(a), self.disc(d)
        bce = nn.functional.binary_cross_entropy_with_logits
        loss = 0.5 * (bce(la, torch.zeros_like(la)) + bce(ld, torch.ones_like(ld)))
        ga, gd = torch.autograd.grad(la.sum() + ld.sum(), (a, d), create_graph=True)
        loss = loss + self.grad_penalty * 0.5 * (ga.pow(2).sum(-1).mean() + gd.pow(2).sum(-1).mean())
        loss = loss + self.logit_reg * self.disc.logit.weight.pow(2).sum()
        return loss, float((ld > 0).float().mean()), float((la < 0).float().mean())

    # --- persistence (safetensors: no pickle) ----------------------------------------------
    def save(self, path: str | Path) -> None:
        from safetensors.torch import save

        meta = {"format": "smp-amp-discriminator", "frames": str(self.frames), "window": str(self.window),
                "channels": str(self.channels)}
        state = {k: v.contiguous() for k, v in self.disc.state_dict().items()}
        atomic_write_bytes(path, save(state, metadata=meta))

    def load(self, path: str | Path, frozen: bool = True) -> None:
        from core.files import read_safetensors

        path = Path(path)
        state, meta = read_safetensors(path, "AMP discriminator")
        if meta.get("format") != "smp-amp-discriminator":
            raise DataError(path, "not an SMP AMP discriminator file")
        try:
            frames, channels = int(meta["frames"]), int(meta["channels"])
        except (KeyError, TypeError, ValueError):
            raise DataError(path, "the discriminator file lacks valid 'frames'/'channels' metadata") from None
        if frames != self.frames or channels != self.channels:
            raise DataError(path, f"discriminator reads {meta['frames']} frames x {meta['channels']} channels, "
                                  f"this setup {self.frames} x {self.channels}")
        try:
            self.disc.load_state_dict(state)
        except RuntimeError as exc:
            raise DataError(path, f"the weights do not fit this discriminator ({exc})") from None
        self.frozen = frozen
