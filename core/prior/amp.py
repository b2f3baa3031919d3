"""AMP baselines: an adversarial motion prior trained with the policy, or frozen.

The discriminator D reads the last ``frames`` frames of the same feature windows the SMP
reward reads (features are expressed in the last frame's heading frame, so the trailing
frames of a 10-frame window are exactly a shorter window's features). The reference's AMP
also feeds joint velocities (142 channels per frame, FACTS section 7); we keep the SMP
layout so both priors judge the same numbers. D is trained to tell mocap windows (label 1)
from the policy's (label 0):

    loss = 0.5 (BCE(D(agent), 0) + BCE(D(demo), 1))
           + w_gp * 0.5 (E|grad D(demo)|^2 + E|grad D(agent)|^2) + w_logit |W_logit|^2

and rewards the policy with r = -log(max(1 - sigmoid(D(x)), 1e-4)) * reward_scale.
Unlike SMP this needs the dataset during training: that is what the comparison shows.
AMP-frozen is the same discriminator trained alongside one policy, then reused with no
further updates (``frozen=True``): its weights, input normalizer and replay never change.

A discriminator is described by its ``frames``, ``hidden`` sizes, ``reward_scale`` and the
feature layout it reads; a file or checkpoint whose description does not fit this setup is
refused with the file named (``from_record``).
"""
from __future__ import annotations

import json
import numbers
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from core.errors import ConfigError, DataError, MismatchError
from core.files import atomic_write_bytes
from core.values import is_finite_number

FILE_FORMAT = "smp-amp-discriminator"
FILE_VERSION = 2
MAX_WIDTH = 65536  # wider layers are a typo, not a discriminator this machine can hold
MAX_LAYERS = 16


@dataclass
class AMPConfig:
    """Discriminator settings (the trainer's ``[amp]`` table); defaults are the reference's unless noted."""

    frames: int = 2
    """Trailing frames of each feature window the discriminator reads (2 = one transition s -> s')."""
    hidden: list[int] = field(default_factory=lambda: [1024, 512])
    """Hidden layer widths (reference [1024, 512])."""
    optimizer: str = "adam"
    """"adam" (the CPU default, as for PPO) or "sgd" (the reference: SGD with momentum 0.9)."""
    lr: float = 2.5e-4
    """Learning rate (reference 2.5e-4)."""
    weight_decay: float = 1e-4
    """Weight decay (reference 1e-4)."""
    grad_penalty: float = 5.0
    """Gradient-penalty weight w_gp on demo and agent inputs (reference 5)."""
    logit_reg: float = 0.01
    """Weight of the squared logit-layer weights (reference 0.01)."""
    reward_scale: float = 2.0
    """r = -log(max(1 - sigmoid(D), 1e-4)) * reward_scale (reference 2)."""
    replay_size: int = 200_000
    """Agent windows kept from earlier iterations (reference 200 000). The filled part is saved in every
    checkpoint (frames x 114 x 4 bytes a window), so CPU experiments use a smaller buffer."""
    replay_add_when_full: int = 1000
    """Once the replay is full, this many of each iteration's windows overwrite random slots (reference 1000)."""
    epochs: int = 2
    """Passes over each iteration's agent windows (reference 2)."""
    minibatch: int = 0
    """Windows per discriminator step; 0 = 2 x num_envs (the reference)."""

    def __post_init__(self) -> None:
        v = self.hidden
        if not isinstance(v, (list, tuple)) or not 1 <= len(v) <= MAX_LAYERS or not all(
                isinstance(h, numbers.Integral) and not isinstance(h, bool) and 1 <= h <= MAX_WIDTH for h in v):
            raise ConfigError(f"amp.hidden must be a list of 1..{MAX_LAYERS} layer widths in 1..{MAX_WIDTH}, got {v!r}")
        self.hidden = [int(h) for h in v]
        if self.optimizer not in ("adam", "sgd"):
            raise ConfigError(f"amp.optimizer must be 'adam' or 'sgd', got {self.optimizer!r}")
        for k in ("frames", "replay_size", "replay_add_when_full", "epochs"):
            v = getattr(self, k)
            if not (isinstance(v, numbers.Integral) and not isinstance(v, bool) and 1 <= v <= 2**31):
                raise ConfigError(f"amp.{k} must be a positive integer, got {v!r}")
        v = self.minibatch
        if not (isinstance(v, numbers.Integral) and not isinstance(v, bool) and 0 <= v <= 2**31):
            raise ConfigError(f"amp.minibatch must be an integer >= 0 (0 = 2 x num_envs), got {v!r}")
        if not (is_finite_number(self.lr) and self.lr > 0):
            raise ConfigError(f"amp.lr must be a positive number, got {self.lr!r}")
        for k in ("weight_decay", "grad_penalty", "logit_reg", "reward_scale"):
            v = getattr(self, k)
            if not (is_finite_number(v) and v >= 0):
                raise ConfigError(f"amp.{k} must be a finite number >= 0, got {v!r}")

    def to_dict(self) -> dict:
        return asdict(self)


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
    def __init__(self, in_size: int, hidden: list[int] | tuple[int, ...] = (1024, 512)):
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
    """The AMP reward model for windows of ``layout``; ``demo_windows`` are mocap windows ``(M, W, C)``.

    ``demo_weights`` (one per demo window, any positive scale) make demo sampling follow the
    dataset's clip weights rather than clip lengths. A frozen model needs no demos: it is
    made from saved weights (``from_file`` / ``from_record``) and never updates.
    """

    def __init__(self, layout, config: AMPConfig | None = None, demo_windows: np.ndarray | None = None,
                 demo_weights: np.ndarray | None = None, frozen: bool = False, seed: int = 0):
        self.cfg = config or AMPConfig()
        self.layout = layout
        self.window, self.channels = int(layout.window), int(layout.per_frame)
        if not 1 <= self.cfg.frames <= self.window:
            raise ConfigError(f"amp.frames must be in 1..{self.window} (the feature window), got {self.cfg.frames}")
        self.frames = self.cfg.frames
        self.in_size = self.frames * self.channels
        self.frozen = bool(frozen)
        with torch.random.fork_rng(devices=[]):  # the seed, not the caller's generator, picks its first weights
            torch.manual_seed(int(seed))
            self.disc = Discriminator(self.in_size, self.cfg.hidden)
        self.demo: torch.Tensor | None = None
        self.demo_p: torch.Tensor | None = None
        if demo_windows is not None:
            demo = np.asarray(demo_windows, dtype=np.float32)
            if demo.ndim != 3 or len(demo) == 0:
                raise ConfigError(f"AMP needs demo windows (M, W, C), got shape {demo.shape}")
            if not np.isfinite(demo).all():
                raise DataError(None, "the AMP demo windows contain NaN or infinity (broken frames in a clip?)")
            self.demo = torch.as_tensor(self._slice(demo))
            if demo_weights is not None:
                p = np.asarray(demo_weights, dtype=np.float64)
                if p.shape != (len(demo),) or not np.isfinite(p).all() or (p < 0).any() or p.sum() <= 0:
                    raise ConfigError(f"AMP demo weights must be {len(demo)} finite numbers >= 0, not all 0")
                self.demo_p = torch.as_tensor(p / p.sum())
            self.disc.norm.update(self.demo)
        elif not self.frozen:
            raise ConfigError("AMP trains its discriminator against mocap windows; give demo windows "
                              "(the experiment's motion_dataset), or load a frozen discriminator")
        if self.cfg.optimizer == "sgd":
            self.opt = torch.optim.SGD(self.disc.parameters(), lr=self.cfg.lr, momentum=0.9,
                                       weight_decay=self.cfg.weight_decay)
        else:
            self.opt = torch.optim.Adam(self.disc.parameters(), lr=self.cfg.lr, weight_decay=self.cfg.weight_decay)
        self.replay: torch.Tensor | None = None  # allocated at the first update (frozen models never need it)
        self.replay_count = 0
        self.updates = 0
        self.rng = torch.Generator().manual_seed(int(seed))

    # --- scoring -----------------------------------------------------------------------------
    def _slice(self, windows: np.ndarray) -> np.ndarray:
        w = np.asarray(windows, dtype=np.float32)
        if w.ndim != 3 or w.shape[1:] != (self.window, self.channels):
            raise ConfigError(f"AMP windows must have shape (batch, {self.window}, {self.channels}), got {w.shape}")
        return w[:, -self.frames:].reshape(len(w), -1)

    @torch.no_grad()
    def __call__(self, windows) -> AMPOutput:
        """Rewards and logits; a window with NaN/inf (a blown-up state) gets reward 0 and logit NaN."""
        x = torch.as_tensor(self._slice(windows))
        ok = torch.isfinite(x).all(dim=1)
        logits = torch.full((len(x),), float("nan"))
        logits[ok] = self.disc(self.disc.norm(x[ok]))
        prob = torch.sigmoid(logits[ok])
        r = torch.zeros(len(x))
        r[ok] = -torch.log(torch.clamp(1.0 - prob, min=1e-4)) * self.cfg.reward_scale
        return AMPOutput(rewards=r.numpy().astype(np.float64), logits=logits.numpy())

    # --- training ----------------------------------------------------------------------------
    def _demo_batch(self, n: int) -> torch.Tensor:
        if self.demo_p is not None:
            idx = torch.multinomial(self.demo_p, n, replacement=True, generator=self.rng)
        else:
            idx = torch.randint(0, len(self.demo), (n,), generator=self.rng)
        return self.demo[idx]

    def _store(self, x: torch.Tensor) -> None:
        size = self.cfg.replay_size
        if self.replay is None:
            self.replay = torch.empty((size, self.in_size))
        free = size - self.replay_count
        if free > 0:  # while filling, keep everything
            k = min(free, len(x))
            self.replay[self.replay_count:self.replay_count + k] = x[:k]
            self.replay_count += k
            return
        # Full: a few of the newest windows replace random old ones, so the buffer remembers many iterations.
        k = min(self.cfg.replay_add_when_full, len(x))
        pick = torch.randperm(len(x), generator=self.rng)[:k]
        slots = torch.randint(0, size, (k,), generator=self.rng)
        self.replay[slots] = x[pick]

    def update(self, agent_windows, minibatch: int | None = None) -> dict:
        """Train D on the new agent windows (plus replay) against demo windows; no-op when frozen."""
        if self.frozen:
            return {}
        x_new = torch.as_tensor(self._slice(agent_windows))
        x_new = x_new[torch.isfinite(x_new).all(dim=1)]  # blown-up states must not reach the normalizer or replay
        n = len(x_new)
        if n == 0:
            return {}
        mbs = int(minibatch or self.cfg.minibatch or 512)
        self._store(x_new)
        self.disc.norm.update(torch.cat([x_new, self._demo_batch(n)]))
        sums = {"amp_loss": 0.0, "amp_bce": 0.0, "amp_grad_penalty": 0.0, "amp_acc_demo": 0.0, "amp_acc_agent": 0.0}
        steps = 0
        for _ in range(self.cfg.epochs):
            order = torch.randperm(n, generator=self.rng)
            for i in range(0, n, mbs):
                mb = order[i:i + mbs]
                half = max(1, len(mb) // 2)  # half fresh windows, half from earlier iterations
                old = torch.randint(0, self.replay_count, (len(mb) - half,), generator=self.rng)
                agent = torch.cat([x_new[mb[:half]], self.replay[old]])
                parts = self._loss(agent, self._demo_batch(len(mb)))
                self.opt.zero_grad()
                parts["amp_loss"].backward()
                self.opt.step()
                for k, v in parts.items():
                    sums[k] += float(v.detach())
                steps += 1
        self.updates += 1
        out = {k: v / max(steps, 1) for k, v in sums.items()}
        out["amp_replay"] = self.replay_count
        return out

    def _loss(self, agent: torch.Tensor, demo: torch.Tensor) -> dict[str, torch.Tensor]:
        a = self.disc.norm(agent).requires_grad_(True)
        d = self.disc.norm(demo).requires_grad_(True)
        la, ld = self.disc(a), self.disc(d)
        bce_fn = nn.functional.binary_cross_entropy_with_logits
        bce = 0.5 * (bce_fn(la, torch.zeros_like(la)) + bce_fn(ld, torch.ones_like(ld)))
        ga, gd = torch.autograd.grad(la.sum() + ld.sum(), (a, d), create_graph=True)
        gp = 0.5 * (ga.pow(2).sum(-1).mean() + gd.pow(2).sum(-1).mean())
        loss = bce + self.cfg.grad_penalty * gp + self.cfg.logit_reg * self.disc.logit.weight.pow(2).sum()
        return {"amp_loss": loss, "amp_bce": bce, "amp_grad_penalty": gp,
                "amp_acc_demo": (ld > 0).float().mean(), "amp_acc_agent": (la < 0).float().mean()}

    # --- state (for the training checkpoint) -------------------------------------------------
    def describe(self) -> dict:
        """What a saved discriminator must agree on to be reused (JSON)."""
        return {"frames": self.frames, "hidden": list(self.cfg.hidden), "reward_scale": self.cfg.reward_scale,
                "layout": self.layout.to_dict()}

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue bit-exactly (torch-native; the trainer flattens it)."""
        count = self.replay_count
        replay = self.replay[:count].clone() if self.replay is not None else torch.zeros((0, self.in_size))
        return {"describe": self.describe(), "frozen": self.frozen, "replay_count": count, "updates": self.updates,
                "disc": {k: v.detach().clone() for k, v in self.disc.state_dict().items()},
                "opt": self.opt.state_dict(), "replay": replay, "rng": self.rng.get_state()}

    def load_state_dict(self, st: dict, source: str | Path = "<checkpoint>") -> None:
        d = _check_description(st.get("describe"), source, self.layout)
        mine = {"frames": self.frames, "hidden": list(self.cfg.hidden), "reward_scale": self.cfg.reward_scale}
        if d != mine:
            raise MismatchError(f"{source}: the saved discriminator {d} differs from this run's {mine}; "
                                "restore the [amp] settings it was trained with, or start a new run")
        self._load_weights(st["disc"], source)
        try:
            self.opt.load_state_dict(st["opt"])
            count = int(st["replay_count"])
            replay = st["replay"]
            if count and (replay.shape != (count, self.in_size) or count > self.cfg.replay_size):
                raise ValueError(f"replay of shape {tuple(replay.shape)} for {count} windows")
            if count:
                self.replay = torch.empty((self.cfg.replay_size, self.in_size))
                self.replay[:count] = replay
            self.replay_count, self.updates = count, int(st["updates"])
            self.rng.set_state(st["rng"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise DataError(source, f"the AMP state is incomplete or damaged ({type(exc).__name__}: {exc})") from None

    def _load_weights(self, tensors: dict[str, torch.Tensor], source) -> None:
        _check_shapes(self.disc, tensors, source)
        if not all(torch.isfinite(v).all() for v in tensors.values() if v.is_floating_point()):
            raise DataError(source, "the discriminator weights contain NaN or infinity")
        self.disc.load_state_dict(tensors)

    # --- files (safetensors: no pickle) ------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """The discriminator alone (weights and input normalizer), for reuse as AMP-frozen."""
        from safetensors.torch import save

        meta = {"format": FILE_FORMAT, "format_version": str(FILE_VERSION), "describe": json.dumps(self.describe())}
        state = {k: v.contiguous() for k, v in self.disc.state_dict().items()}
        atomic_write_bytes(path, save(state, metadata=meta))

    @classmethod
    def from_record(cls, tensors: dict[str, torch.Tensor], describe, source, layout, seed: int = 0) -> "AMPReward":
        """A frozen model from saved weights and their description; refuses another feature layout."""
        d = _check_description(describe, source, layout)
        with torch.device("meta"):  # sizes from the untrusted description, checked before allocating
            _check_shapes(Discriminator(d["frames"] * layout.per_frame, d["hidden"]), tensors, source)
        cfg = AMPConfig(frames=d["frames"], hidden=d["hidden"], reward_scale=d["reward_scale"])
        amp = cls(layout, cfg, frozen=True, seed=seed)
        amp._load_weights(tensors, source)
        return amp

    @classmethod
    def from_file(cls, path: str | Path, layout, seed: int = 0) -> "AMPReward":
        from core.files import read_safetensors

        path = Path(path)
        tensors, meta = read_safetensors(path, "AMP discriminator")
        if meta.get("format") != FILE_FORMAT:
            raise DataError(path, f"not an SMP AMP discriminator file (format {meta.get('format')!r}, "
                                  f"expected {FILE_FORMAT!r})")
        if meta.get("format_version") != str(FILE_VERSION):
            raise DataError(path, f"discriminator file version {meta.get('format_version')!r}, this SMP Studio "
                                  f"reads version {FILE_VERSION}; retrain the AMP run")
        try:
            describe = json.loads(meta["describe"])
        except (KeyError, TypeError, ValueError, RecursionError):
            raise DataError(path, "the discriminator file lacks a valid 'describe' entry") from None
        return cls.from_record(tensors, describe, path, layout, seed)


def _check_shapes(disc: Discriminator, tensors: dict[str, torch.Tensor], source) -> None:
    want = {k: tuple(v.shape) for k, v in disc.state_dict().items()}
    got = {k: tuple(v.shape) for k, v in tensors.items()}
    if want != got:
        raise DataError(source, "the stored weights do not fit the discriminator its description names "
                                f"(expected {len(want)} tensors {sorted(want)} with shapes {list(want.values())})")


def _check_description(d, source, layout) -> dict:
    """Validate a saved discriminator's description (untrusted JSON) against this setup's layout."""
    from core.motion.features import FeatureLayout

    if not isinstance(d, dict):
        raise DataError(source, f"the discriminator description must be a JSON object, got {type(d).__name__}")
    try:
        cfg = AMPConfig(frames=d["frames"], hidden=d["hidden"], reward_scale=d["reward_scale"])
        saved = FeatureLayout.from_dict(d["layout"])
    except (KeyError, TypeError, ValueError, ConfigError, OverflowError) as exc:
        raise DataError(source, f"bad discriminator description ({type(exc).__name__}: {exc})") from None
    try:
        saved.check_matches(layout, what="discriminator")
    except MismatchError as exc:
        hint = ("; its AMP run and this one must agree on global_obs (world-frame windows)"
                if saved.frame != layout.frame else "")
        raise MismatchError(f"{source}: {exc}{hint}; train an AMP run on this character and feature layout") from None
    if cfg.frames > layout.window:
        raise DataError(source, f"the discriminator reads {cfg.frames} frames, more than the window of {layout.window}")
    return {"frames": cfg.frames, "hidden": cfg.hidden, "reward_scale": cfg.reward_scale}
