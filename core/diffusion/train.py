"""Training a motion prior from a dataset file, with EMA, CFG label dropout, eval and resume.

``train_prior(cfg)`` loads the dataset's clips, cuts every feature window, fits the
normalizer, and trains the denoiser to predict ε at t ~ U{0..N-1}. A held-out tail of each
clip's windows gives the eval loss. Checkpoints go to ``<out>/prior.safetensors``; when that
file exists, training continues from it (weights, EMA, AdamW state, data RNG, step), so an
interrupted run rerun with the same config ends where the uninterrupted one would.
The ``progress`` callback receives a dict per log step and may return False to stop.
"""
from __future__ import annotations

import copy
import json
import time
import warnings
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from core.diffusion.checkpoint import (FILE_NAME, build_denoiser, check_normalizer, load_prior, optimizer_state,
                                       read_checkpoint, rng_state, save_prior, _subdict)
from core.diffusion.denoiser import Denoiser, DenoiserConfig
from core.diffusion.prior import Prior
from core.diffusion.schedule import MAX_STEPS as MAX_DIFFUSION_STEPS, NoiseSchedule
from core.errors import ConfigError, DataError
from core.files import make_folder, read_toml
from core.motion.features import FeatureNormalizer, check_frame, feature_layout
from core.torch_cpu import denormals_flushed
from core.values import is_finite_number, is_int


@dataclass
class TrainConfig:
    dataset: str = ""             # dataset file (TOML/YAML), see core.motion.library
    out: str = ""                 # output folder; holds prior.safetensors and metrics.jsonl
    steps: int = 200_000          # total optimizer steps (a resumed run continues to this)
    batch: int = 512
    lr: float = 2e-4
    weight_decay: float = 0.01    # AdamW
    loss: str = "l1"              # "l1" (reference code) or "mse" (the paper)
    ema_decay: float = 0.995
    ema_every: int = 10           # EMA update period in steps
    ema_start: int = 5000         # before this step the EMA copies the weights
    cfg_dropout: float = 0.1      # probability of the null style label (only with styles)
    grad_clip: float = 1.0
    seed: int = 0
    eval_every: int = 1000
    checkpoint_every: int = 5000
    log_every: int = 100          # progress callback / metrics.jsonl period
    holdout: float = 0.05         # fraction of each clip's windows kept for the eval loss
    normalizer_std_min: float = FeatureNormalizer.STD_MIN  # floor of each channel's std (reference 0.2)
    width: int = 256
    layers: int = 2
    heads: int = 4
    mlp_ratio: int = 4
    diffusion_steps: int = 50
    frame: str = "heading"        # feature axes: "heading" (task priors) or "world" (single-clip, the reference's global_obs)
    threads: int = 2              # torch CPU threads (0: leave as is)
    progress_bar: bool = True

    def __post_init__(self) -> None:
        # Every field's type and range, so a typo in a config or a --set gives one line naming the key
        # instead of a torch traceback at the first step (or a run that trains nonsense).
        for k in ("dataset", "out", "loss", "frame"):
            if not isinstance(getattr(self, k), str):
                raise _field_error(k, f"{k} must be a string, got {getattr(self, k)!r}")
        if self.loss not in ("l1", "mse"):
            raise _field_error("loss", f"loss must be 'l1' or 'mse', got {self.loss!r}")
        if not isinstance(self.progress_bar, bool):
            raise _field_error("progress_bar", f"progress_bar must be true or false, got {self.progress_bar!r}")
        for k, low, high in (("steps", 1, None), ("batch", 1, MAX_BATCH), ("ema_every", 1, None),
                             ("ema_start", 0, None), ("eval_every", 1, None), ("checkpoint_every", 1, None),
                             ("log_every", 1, None), ("seed", 0, MAX_SEED), ("width", 1, MAX_WIDTH),
                             ("layers", 1, MAX_LAYERS), ("heads", 1, MAX_WIDTH), ("mlp_ratio", 1, MAX_MLP_RATIO),
                             ("diffusion_steps", 2, MAX_DIFFUSION_STEPS), ("threads", 0, MAX_THREADS)):
            _check_int(k, getattr(self, k), low, high)
        if self.width % self.heads:
            raise _field_error("heads", f"heads must divide width: width {self.width} is not a multiple of "
                                        f"heads {self.heads}")
        #           key             low   high    low included, high included
        for k, low, high, lo_in, hi_in in (("lr", 0.0, MAX_LR, False, True),
                                           ("weight_decay", 0.0, MAX_WEIGHT_DECAY, True, True),
                                           ("ema_decay", 0.0, 1.0, False, False),
                                           ("cfg_dropout", 0.0, 1.0, True, False),
                                           ("holdout", 0.0, 0.5, True, False),
                                           ("grad_clip", 0.0, None, True, False)):
            _check_number(k, getattr(self, k), low, high, lo_in, hi_in)
        if not (is_finite_number(self.normalizer_std_min) and 1e-4 <= self.normalizer_std_min <= 10.0):
            raise _field_error("normalizer_std_min", "normalizer_std_min must be a number in [1e-4, 10], "
                                                     f"got {self.normalizer_std_min!r}")
        check_frame(self.frame)


# Upper bounds far beyond any useful value: past them a typo would fill memory or hang the machine
# (batch, width, diffusion steps) or train noise (lr).
MAX_BATCH = 65_536
MAX_WIDTH = 8192
MAX_LAYERS = 64
MAX_MLP_RATIO = 16
MAX_THREADS = 1024
MAX_SEED = 2 ** 63 - 1       # torch generators take 64-bit seeds
MAX_TRAIN_STEP = 2 ** 63 - 1 # a checkpoint's step count: an int64 counter, no more
MAX_LR = 1.0                 # AdamW moves each weight by about lr per step: above 1 a step is all noise
MAX_WEIGHT_DECAY = 1.0       # AdamW shrinks weights by lr·weight_decay per step; beyond 1 it can flip them


def _field_error(key: str, message: str) -> ConfigError:
    err = ConfigError(message)
    err.field = key  # lets load_train_config say whether the bad value came from the file or an override
    return err


def _check_int(key: str, v, low: int, high: int | None) -> None:
    if not is_int(v) or v < low or (high is not None and v > high):
        want = f"an integer in {low}..{high}" if high is not None else f"an integer >= {low}"
        raise _field_error(key, f"{key} must be {want}, got {v!r}")


def _check_number(key: str, v, low: float, high: float | None, low_in: bool, high_in: bool) -> None:
    ok = is_finite_number(v) and (v >= low if low_in else v > low)
    if ok and high is not None:
        ok = v <= high if high_in else v < high
    if not ok:
        span = (f"{'[' if low_in else '('}{low:g}, {high:g}{']' if high_in else ')'}" if high is not None
                else f"{'>=' if low_in else '>'} {low:g}")
        want = f"a finite number in {span}" if high is not None else f"a finite number {span}"
        note = " (0: no clipping)" if key == "grad_clip" else ""
        raise _field_error(key, f"{key} must be {want}{note}, got {v!r}")


def load_train_config(path: str | Path, **overrides) -> TrainConfig:
    """A TrainConfig from a TOML file; ``dataset`` is relative to that file."""
    path = Path(path)
    doc = read_toml(path, "prior config")
    doc.update(overrides)
    known = {f.name for f in fields(TrainConfig)}
    bad = set(doc) - known - {"name", "description"}
    if bad:
        raise ConfigError(f"{path}: unknown field(s) {sorted(bad)}; known: {sorted(known)}")
    doc = {k: v for k, v in doc.items() if k in known}
    if doc.get("dataset") and isinstance(doc["dataset"], str) and not Path(doc["dataset"]).is_absolute():
        doc["dataset"] = str((path.parent / doc["dataset"]).resolve())
    try:
        return TrainConfig(**doc)
    except ConfigError as exc:
        where = f"{path} (with overrides)" if getattr(exc, "field", None) in overrides else str(path)
        raise ConfigError(f"{where}: {exc}") from None


@dataclass
class TrainResult:
    prior: Prior
    checkpoint: Path
    step: int
    history: list[dict] = field(default_factory=list)
    stopped: bool = False


def prepare_windows(cfg: TrainConfig, library=None):
    """Windows, style ids and the train/held-out split of a dataset."""
    from core.motion.library import load_library

    lib = library if library is not None else load_library(cfg.dataset)
    x, clip, style = lib.windows(frame=cfg.frame)
    bad = ~np.isfinite(x).all(axis=(1, 2))
    if bad.any():
        c = lib.clips[int(clip[bad.argmax()])]
        raise DataError(c.source or cfg.dataset, f"{int(bad.sum())} feature window(s) contain NaN or infinity "
                                                 "(broken frames in the clip?)")
    hold = np.zeros(len(x), dtype=bool)
    gap = np.zeros(len(x), dtype=bool)
    if cfg.holdout > 0:
        W = x.shape[1]
        for i in range(len(lib.clips)):
            idx = np.flatnonzero(clip == i)
            k = int(round(len(idx) * cfg.holdout))
            if k and len(idx) - k - (W - 1) >= 1:
                hold[idx[-k:]] = True
                gap[idx[-k - (W - 1):-k]] = True  # windows overlapping the held-out ones
    train = ~hold & ~gap
    return lib, x, style, train, hold


def _ema_update(ema: Denoiser, model: Denoiser, decay: float | None) -> None:
    with torch.no_grad():
        for e, m in zip(ema.state_dict().values(), model.state_dict().values()):
            if decay is None or not e.dtype.is_floating_point:
                e.copy_(m)
            else:
                e.mul_(decay).add_(m, alpha=1.0 - decay)


def _loss(kind: str, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return F.l1_loss(pred, target) if kind == "l1" else F.mse_loss(pred, target)


@torch.no_grad()
def eval_loss(net: Denoiser, schedule: NoiseSchedule, x0: torch.Tensor, styles: torch.Tensor | None,
              kind: str, seed: int = 1234, max_windows: int = 4096) -> float:
    """Loss on fixed noise and timesteps (comparable across evals)."""
    g = torch.Generator().manual_seed(seed)
    x0 = x0[:max_windows]
    t = torch.randint(0, schedule.num_steps, (len(x0),), generator=g)
    eps = torch.randn(x0.shape, generator=g)
    s = styles[:max_windows] if styles is not None else None
    was = net.training
    net.eval()
    out = _loss(kind, net(schedule.q_sample(x0, t, eps), t, s), eps).item()
    net.train(was)
    return out


@denormals_flushed()
def train_prior(cfg: TrainConfig, progress: Callable[[dict], bool | None] | None = None,
                library=None) -> TrainResult:
    """Train (or resume) the prior in ``cfg.out``; one process per output folder at a time."""
    from core.files import folder_lock

    if not cfg.out:
        raise ConfigError("TrainConfig.out (the output folder) is required")
    with folder_lock(cfg.out, "prior training"):
        return _train_prior(cfg, progress, library)


def _train_prior(cfg: TrainConfig, progress, library) -> TrainResult:
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    ckpt = out / FILE_NAME
    lib, x, style, train_m, hold_m = prepare_windows(cfg, library)
    if train_m.sum() == 0:
        raise DataError(cfg.dataset, "no training windows left after the held-out split")
    styles = lib.styles
    layout = feature_layout(lib.spec, frame=cfg.frame)
    schedule = NoiseSchedule(cfg.diffusion_steps)
    dcfg = DenoiserConfig(width=cfg.width, layers=cfg.layers, heads=cfg.heads, mlp_ratio=cfg.mlp_ratio,
                          num_styles=len(styles), window=x.shape[1], channels=x.shape[2])
    with torch.random.fork_rng(devices=[]):  # the seed picks the first weights; the caller's generator is left alone
        torch.manual_seed(cfg.seed)
        model = Denoiser(dcfg)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    step = 0
    normalizer = FeatureNormalizer.fit(x[train_m], std_min=cfg.normalizer_std_min)
    if ckpt.exists():
        header, tensors = read_checkpoint(ckpt)
        if header.get("exported"):
            raise DataError(ckpt, "an exported prior holds only its EMA weights and cannot be trained "
                                  "further; train into another output folder")
        for k in ("denoiser", "schedule", "train_config", "layout", "data"):
            if header.get(k) is not None and not isinstance(header[k], dict):
                raise DataError(ckpt, f"the checkpoint header's '{k}' must be a table, got {header[k]!r:.60}")
        if header["denoiser"] != dcfg.to_dict():
            raise ConfigError(f"{ckpt} holds a denoiser {header['denoiser']}, but this config builds "
                              f"{dcfg.to_dict()}; use another output folder to start afresh")
        try:
            saved_schedule = NoiseSchedule.from_dict(header["schedule"])
        except ConfigError as exc:
            raise DataError(ckpt, f"bad schedule in the checkpoint ({exc})") from None
        if saved_schedule.to_dict() != schedule.to_dict():
            raise ConfigError(f"{ckpt} was trained with {saved_schedule.num_steps} diffusion steps, but this config "
                              f"asks for diffusion_steps = {cfg.diffusion_steps}; use another output folder to "
                              "start afresh")
        saved_floor = (header.get("train_config") or {}).get("normalizer_std_min", FeatureNormalizer.STD_MIN)
        if saved_floor != cfg.normalizer_std_min:
            raise ConfigError(f"{ckpt} was trained with normalizer_std_min = {saved_floor}, but this config asks "
                              f"for {cfg.normalizer_std_min}; use another output folder to start afresh")
        saved_frame = (header.get("layout") or {}).get("frame", "heading")
        if saved_frame != cfg.frame:
            raise ConfigError(f"{ckpt} holds a prior of '{saved_frame}'-frame features, but this config asks for "
                              f"frame = '{cfg.frame}'; use another output folder to start afresh")
        if (header.get("data") or {}).get("sources") != lib.summary()["sources"]:
            warnings.warn(f"{ckpt} was trained on other clips; continuing on {cfg.dataset}")
        step = header["step"]
        if not is_int(step) or not 0 <= step <= MAX_TRAIN_STEP:
            raise DataError(ckpt, f"the checkpoint header's 'step' must be an integer in 0..{MAX_TRAIN_STEP} "
                                  f"(the steps trained so far), got {step!r:.60}")
        # The optimizer and RNG states are checked before torch takes them: it would take a damaged one and
        # fail at the first step (or train on NaN). The file is only read, never rewritten.
        model = build_denoiser(ckpt, header, _subdict(tensors, "model"), "training weights")
        ema = build_denoiser(ckpt, header, _subdict(tensors, "ema"), "EMA weights")
        normalizer = check_normalizer(ckpt, tensors, x.shape[2])
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        st = optimizer_state(ckpt, header, tensors, opt, [n for n, _ in model.named_parameters()])
        rng = rng_state(ckpt, tensors, gen)
        if st is not None:
            try:
                opt.load_state_dict(st)
            except (ValueError, KeyError, TypeError, RuntimeError) as exc:
                raise DataError(ckpt, f"the optimizer state does not fit the model ({exc})") from None
            for group in opt.param_groups:  # the saved groups carry the old rates: go on at the config's
                group["lr"], group["weight_decay"] = cfg.lr, cfg.weight_decay
        if rng is not None:
            gen.set_state(rng)
    else:
        ema = copy.deepcopy(model)
    for p in ema.parameters():
        p.requires_grad_(False)

    xn = torch.as_tensor(normalizer.normalize(x), dtype=torch.float32)
    null = len(styles)
    sid = torch.as_tensor(np.where(style < 0, null, style), dtype=torch.long) if styles else None
    tr_idx = torch.as_tensor(np.flatnonzero(train_m))
    ho_idx = torch.as_tensor(np.flatnonzero(hold_m))
    x_tr, s_tr = xn[tr_idx], (sid[tr_idx] if sid is not None else None)
    x_ho, s_ho = xn[ho_idx], (sid[ho_idx] if sid is not None else None)
    summary = lib.summary() | {"windows_train": int(len(tr_idx)), "windows_heldout": int(len(ho_idx))}

    def save() -> Path:
        return save_prior(ckpt, model=model, ema=ema, normalizer=normalizer, layout=layout, schedule=schedule,
                          styles=styles, data_summary=summary, step=step, train_config=asdict(cfg),
                          optimizer=opt, rng_state=gen.get_state())

    history: list[dict] = []
    metrics = out / "metrics.jsonl"
    make_folder(out)
    stopped = False
    bar = None
    if cfg.progress_bar:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=step, desc="prior", unit="step", dynamic_ncols=True)
    model.train()
    run_loss, run_n, t0 = 0.0, 0, time.perf_counter()
    while step < cfg.steps:
        i = torch.randint(0, len(x_tr), (cfg.batch,), generator=gen)
        x0 = x_tr[i]
        t = torch.randint(0, schedule.num_steps, (cfg.batch,), generator=gen)
        eps = torch.randn(x0.shape, generator=gen)
        s = None
        if s_tr is not None:
            s = s_tr[i].clone()
            s[torch.rand(cfg.batch, generator=gen) < cfg.cfg_dropout] = null
        loss = _loss(cfg.loss, model(schedule.q_sample(x0, t, eps), t, s), eps)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        step += 1
        if step % cfg.ema_every == 0:
            _ema_update(ema, model, None if step < cfg.ema_start else cfg.ema_decay)
        run_loss, run_n = run_loss + loss.item(), run_n + 1
        if bar is not None:
            bar.update(1)
        rec = None
        if step % cfg.log_every == 0 or step % cfg.eval_every == 0 or step == cfg.steps:
            now = time.perf_counter()
            rec = {"step": step, "loss": run_loss / max(run_n, 1), "steps_per_s": run_n / max(now - t0, 1e-9)}
            run_loss, run_n, t0 = 0.0, 0, now
        if rec is not None and (step % cfg.eval_every == 0 or step == cfg.steps) and len(x_ho):
            rec["eval_loss"] = eval_loss(ema, schedule, x_ho, s_ho, cfg.loss)
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            save()
        if rec is not None:
            history.append(rec)
            with open(metrics, "a", encoding="utf-8") as f:
                f.write(json.dumps(rec) + "\n")
            if bar is not None:
                bar.set_postfix(loss=f"{rec['loss']:.4f}", **({"eval": f"{rec['eval_loss']:.4f}"} if "eval_loss" in rec else {}))
            if progress is not None and progress(rec) is False:
                stopped = True
                save()
                break
    if bar is not None:
        bar.close()
    if not ckpt.exists():
        save()
    return TrainResult(load_prior(ckpt), ckpt, step, history, stopped)
