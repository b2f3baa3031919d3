"""Headless prior commands: train, sample, inspect (wired into ``main.py prior ...``)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from core.values import is_int


def train_cmd(config: str | None, dataset: str | None, out: str | None, steps: int | None, overrides: dict) -> int:
    """``steps`` None means --steps was not given (the config's count stands); 0 or less is refused."""
    from core.diffusion.train import TrainConfig, load_train_config, train_prior
    from core.errors import ConfigError

    from dataclasses import fields

    extra = {k: v for k, v in overrides.items() if v is not None}
    known = {f.name for f in fields(TrainConfig)}
    bad = sorted(set(extra) - known)
    if bad:
        raise ConfigError(f"--set: unknown prior config field(s) {bad}; known: {sorted(known)}")
    if steps is not None:
        if not is_int(steps) or steps < 1:
            raise ConfigError(f"--steps must be a positive integer (the total number of training steps), got {steps!r}")
        extra["steps"] = steps  # --steps wins over a --set steps=...
    if config:
        cfg = load_train_config(config, **extra)
        if dataset:
            cfg.dataset = dataset
        if out:
            cfg.out = out
    else:
        if not (dataset and out):
            raise ConfigError("prior train needs --config, or both --dataset and --out")
        cfg = TrainConfig(**{**extra, "dataset": dataset, "out": out})  # --dataset/--out win over --set
    res = train_prior(cfg)
    print(f"prior at {res.checkpoint} (step {res.step})")
    return 0


MAX_SAMPLES = 10_000  # one .npz per sample: more is a typo (or a full disk), not a request


def check_sample_options(n, cfg_weight, seed) -> None:
    """``prior sample``'s options, checked before the prior loads; ConfigError names the option."""
    from core.errors import ConfigError
    from core.prior.recipe import CFG_RANGE
    from core.values import is_finite_number

    if not is_int(n) or not 1 <= n <= MAX_SAMPLES:
        raise ConfigError(f"--n must be an integer in 1..{MAX_SAMPLES} (the number of samples to write), got {n!r}")
    lo, hi = CFG_RANGE  # the range a recipe's cfg_weight may take
    if not is_finite_number(cfg_weight) or not lo <= cfg_weight <= hi:
        raise ConfigError(f"--cfg must be a number in [{lo:g}, {hi:g}] (the classifier-free guidance weight; "
                          f"1 is plain conditioning), got {cfg_weight!r}")
    if not is_int(seed) or not 0 <= seed < 2 ** 63:
        raise ConfigError(f"--seed must be an integer in 0..{2 ** 63 - 1}, got {seed!r}")


def sample_cmd(prior_path: str, out: str, n: int, style: str | None, cfg_weight: float, sampler: str,
               steps: int, seed: int) -> int:
    import torch

    from core.character.humanoid import humanoid
    from core.diffusion.checkpoint import load_prior
    from core.diffusion.sampling import sample_windows
    from core.motion.feature_inverse import window_to_motion
    from core.motion.storage import save_motion

    check_sample_options(n, cfg_weight, seed)
    spec = humanoid()
    prior = load_prior(prior_path)
    g = torch.Generator().manual_seed(seed)
    w = sample_windows(prior, n, sampler=sampler, steps=steps, style=style, cfg_weight=cfg_weight, generator=g)
    from core.files import make_folder

    out_dir = make_folder(out)
    tag = style or "uncond"
    for i, win in enumerate(w.numpy().astype(np.float64)):
        save_motion(window_to_motion(spec, prior.layout, win, name=f"{tag}_{i:03d}"), out_dir / f"{tag}_{i:03d}.npz")
    print(f"wrote {n} samples to {out_dir} (view one with: python main.py motion view {out_dir / f'{tag}_000.npz'})")
    return 0


def inspect_cmd(prior_path: str, motion_path: str, out: str | None, donor: str | None) -> int:
    from core.diffusion.checkpoint import load_prior
    from core.eval.inspect_prior import inspect
    from core.motion.loaders import load_any

    prior = load_prior(prior_path)
    m = load_any(motion_path)
    d = load_any(donor) if donor else None
    out_dir = Path(out) if out else Path(".")
    res = inspect(prior, m, out_dir / f"inspect_{m.name}.json", out_dir / f"inspect_{m.name}.png", donor_motion=d)
    width = max(len(k) for k in res["ensemble_loss"])
    print(f"ensemble SDS loss (timesteps {res['ensemble_timesteps']}) for {m.name}:")
    for k, v in res["ensemble_loss"].items():
        print(f"  {k:<{width}}  {v:.4f}")
    print(f"wrote {out_dir / f'inspect_{m.name}.json'} and .png")
    return 0


def export_cmd(prior_path: str, out: str) -> int:
    from core.diffusion.checkpoint import checkpoint_file, export_prior

    src = checkpoint_file(prior_path)
    dst = export_prior(src, out)
    print(f"exported {src} ({src.stat().st_size / 1e6:.1f} MB) -> {dst} ({dst.stat().st_size / 1e6:.1f} MB)")
    return 0


def parse_overrides(pairs: list[str] | None) -> dict:
    out = {}
    for p in pairs or []:
        k, eq, v = p.partition("=")
        if not eq or not k.strip():
            from core.errors import ConfigError

            raise ConfigError(f"--set expects KEY=VALUE (e.g. --set lr=1e-4), got {p!r}")
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out
