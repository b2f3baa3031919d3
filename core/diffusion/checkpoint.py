"""The prior checkpoint: one self-contained safetensors file, no pickle anywhere.

Tensors: ``model.*`` (training weights), ``ema.*`` (the weights a Prior uses),
``normalizer.mean``/``normalizer.std``, and for resumable training checkpoints
``optim.<param>.<key>`` (AdamW moments and step) and ``rng.torch``. The file's metadata
holds ``format`` = "smp-prior", ``format_version``, and ``header``: a JSON object with the
DenoiserConfig, the schedule (N, kind), the FeatureLayout, the style vocabulary, the
character id, the training-data summary, the train step, the train config and the
optimizer's param groups. Saving writes a temporary file and renames it over the old one,
so a crash mid-save leaves the previous checkpoint loadable.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save as st_save

from core.diffusion.denoiser import Denoiser, DenoiserConfig
from core.diffusion.prior import Prior
from core.diffusion.schedule import NoiseSchedule
from core.errors import ConfigError, DataError, MismatchError
from core.files import atomic_open, read_safetensors
from core.motion.features import FeatureLayout, FeatureNormalizer

FORMAT = "smp-prior"
FORMAT_VERSION = 1
FILE_NAME = "prior.safetensors"  # the file inside a training output folder
_CHUNK = 1 << 20


def checkpoint_file(path: str | Path) -> Path:
    """A folder means its ``prior.safetensors``; anything else is the file itself."""
    p = Path(path)
    return p / FILE_NAME if p.is_dir() or not p.suffix else p


def save_prior(
    path: str | Path,
    *,
    model: Denoiser,
    ema: Denoiser,
    normalizer: FeatureNormalizer,
    layout: FeatureLayout,
    schedule: NoiseSchedule,
    styles: list[str],
    data_summary: dict,
    step: int,
    train_config: dict | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    rng_state: torch.Tensor | None = None,
) -> Path:
    """Write a checkpoint atomically; returns the file written."""
    file = checkpoint_file(path)
    tensors: dict[str, torch.Tensor] = {}
    for prefix, net in (("model", model), ("ema", ema)):
        for k, v in net.state_dict().items():
            tensors[f"{prefix}.{k}"] = v.detach().cpu().clone().contiguous()
    tensors["normalizer.mean"] = torch.as_tensor(np.asarray(normalizer.mean, dtype=np.float64))
    tensors["normalizer.std"] = torch.as_tensor(np.asarray(normalizer.std, dtype=np.float64))
    groups = None
    if optimizer is not None:
        sd = optimizer.state_dict()
        for pid, st in sd["state"].items():
            for k, v in st.items():
                tensors[f"optim.{pid}.{k}"] = torch.as_tensor(v).detach().cpu().contiguous()
        groups = sd["param_groups"]
    if rng_state is not None:
        tensors["rng.torch"] = rng_state.detach().cpu().contiguous()
    header = {
        "denoiser": model.cfg.to_dict(),
        "schedule": schedule.to_dict(),
        "layout": layout.to_dict(),
        "styles": list(styles),
        "character_id": layout.character_id,
        "data": data_summary,
        "step": int(step),
        "train_config": train_config or {},
        "optimizer_param_groups": groups,
    }
    meta = {"format": FORMAT, "format_version": str(FORMAT_VERSION), "header": json.dumps(header)}
    blob = st_save(tensors, metadata=meta)
    with atomic_open(file, "wb") as f:
        for i in range(0, len(blob), _CHUNK):
            f.write(blob[i:i + _CHUNK])
    return file


def read_checkpoint(path: str | Path) -> tuple[dict, dict[str, torch.Tensor]]:
    """The header and tensors of a checkpoint file, validated; DataError names the file."""
    file = checkpoint_file(path)
    tensors, meta = read_safetensors(file, "prior checkpoint")
    if meta.get("format") != FORMAT:
        raise DataError(file, f"not a prior checkpoint: format is {meta.get('format')!r}, expected {FORMAT!r}")
    try:
        version = int(meta.get("format_version", ""))
    except ValueError:
        raise DataError(file, f"bad format_version {meta.get('format_version')!r}") from None
    if version > FORMAT_VERSION:
        raise DataError(file, f"checkpoint format version {version} is newer than this program's {FORMAT_VERSION}; update SMP Studio")
    try:
        header = json.loads(meta["header"])
    except (KeyError, json.JSONDecodeError) as exc:
        raise DataError(file, f"the checkpoint header is missing or not JSON ({exc})") from None
    missing = [k for k in ("denoiser", "schedule", "layout", "styles", "step") if k not in header]
    if missing:
        raise DataError(file, f"the checkpoint header lacks {missing}")
    return header, tensors


def _subdict(tensors: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    p = prefix + "."
    return {k[len(p):]: v for k, v in tensors.items() if k.startswith(p)}


def build_denoiser(file: Path, header: dict, state: dict[str, torch.Tensor]) -> Denoiser:
    try:
        cfg = DenoiserConfig.from_dict(header["denoiser"])
    except (ConfigError, TypeError, ValueError, AttributeError, ArithmeticError) as exc:
        raise DataError(file, f"bad denoiser config in the checkpoint ({exc})") from None
    try:
        with torch.device("meta"):  # sizes from the header, checked against the weights before allocating
            shapes = {k: tuple(v.shape) for k, v in Denoiser(cfg).state_dict().items()}
    except (TypeError, ValueError, OverflowError, RuntimeError) as exc:
        raise DataError(file, f"bad denoiser config in the checkpoint ({exc})") from None
    if shapes != {k: tuple(v.shape) for k, v in state.items()}:
        raise DataError(file, "the weights do not fit the stored denoiser config (missing, extra or "
                              "differently shaped tensors)")
    with torch.random.fork_rng(devices=[]):  # first weights, overwritten next: not drawn from the caller's generator
        net = Denoiser(cfg)
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise DataError(file, f"the weights do not fit the stored denoiser config ({exc})") from None
    return net


def load_prior(path: str | Path, expect_layout: FeatureLayout | None = None,
               expect_character: str | None = None, weights: str = "ema") -> Prior:
    """Load a prior (EMA weights, eval mode) without the dataset; check it fits the setup."""
    file = checkpoint_file(path)
    header, tensors = read_checkpoint(file)
    try:
        layout = FeatureLayout.from_dict(header["layout"])
        schedule = NoiseSchedule.from_dict(header["schedule"])
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(file, f"bad layout or schedule in the checkpoint ({exc})") from None
    char = header.get("character_id", layout.character_id)
    if expect_character is not None and char != expect_character:
        raise MismatchError(f"{file}: the prior was built for character_id {char!r}, but this setup uses {expect_character!r}")
    if expect_layout is not None:
        try:
            layout.check_matches(expect_layout)
        except MismatchError as exc:
            raise MismatchError(f"{file}: {exc}") from None
    if weights not in ("ema", "model"):
        raise ConfigError(f"weights must be 'ema' or 'model', got {weights!r}")
    net = build_denoiser(file, header, _subdict(tensors, weights)).eval()
    for p in net.parameters():
        p.requires_grad_(False)
    if net.cfg.channels != layout.per_frame or net.cfg.window != layout.window:
        raise DataError(file, f"denoiser shape ({net.cfg.window}, {net.cfg.channels}) disagrees with its layout "
                              f"({layout.window}, {layout.per_frame})")
    if not isinstance(header["styles"], list) or not all(isinstance(x, str) for x in header["styles"]):
        raise DataError(file, "the checkpoint's 'styles' must be a list of style names")
    if len(header["styles"]) != net.cfg.num_styles:
        raise DataError(file, f"{len(header['styles'])} style names for a denoiser with {net.cfg.num_styles} styles")
    try:
        norm = FeatureNormalizer(mean=tensors["normalizer.mean"].numpy(), std=tensors["normalizer.std"].numpy())
    except KeyError:
        raise DataError(file, "the checkpoint has no normalizer") from None
    except (TypeError, ValueError, RuntimeError) as exc:
        raise DataError(file, f"the checkpoint's normalizer is unusable ({exc})") from None
    meta = {k: header.get(k) for k in ("data", "step", "train_config")}
    meta["file"] = str(file)
    return Prior(net, norm, layout, schedule, list(header["styles"]), meta)


def export_prior(src: str | Path, dst: str | Path) -> Path:
    """A frozen copy of a prior for shipping or sharing: the EMA weights, normalizer and header.

    Training weights, optimizer moments and the RNG are left out (about a quarter of the size of
    a training checkpoint); the copy loads and rewards like the original, but training cannot
    resume from it (the header says ``exported``). The source is validated by loading it first.
    """
    src_file = checkpoint_file(src)
    load_prior(src_file)  # refuse to copy something that would not load
    header, tensors = read_checkpoint(src_file)
    keep = {k: v.contiguous() for k, v in tensors.items() if k.startswith(("ema.", "normalizer."))}
    header = {**header, "optimizer_param_groups": None, "exported": True}
    meta = {"format": FORMAT, "format_version": str(FORMAT_VERSION), "header": json.dumps(header)}
    out = checkpoint_file(dst)
    if out.resolve() == src_file.resolve():
        raise ConfigError(f"export of {src_file} would overwrite it; choose another destination")
    out.parent.mkdir(parents=True, exist_ok=True)
    blob = st_save(keep, metadata=meta)
    with atomic_open(out, "wb") as f:
        f.write(blob)
    return out


def optimizer_state(header: dict, tensors: dict[str, torch.Tensor]) -> dict | None:
    """Rebuild ``optimizer.state_dict()`` from a checkpoint, or None when it holds none."""
    groups = header.get("optimizer_param_groups")
    if not groups:
        return None
    state: dict[int, dict] = {}
    for k, v in _subdict(tensors, "optim").items():
        pid, key = k.split(".", 1)
        state.setdefault(int(pid), {})[key] = v
    return {"state": state, "param_groups": groups}
