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
from core.files import SaveError, atomic_open, check_replaceable, make_folder, read_safetensors
from core.motion.features import FeatureLayout, FeatureNormalizer
from core.values import is_finite_number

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
    if not isinstance(header, dict):
        raise DataError(file, f"the checkpoint header must be a JSON object, got {type(header).__name__}")
    missing = [k for k in ("denoiser", "schedule", "layout", "styles", "step") if k not in header]
    if missing:
        raise DataError(file, f"the checkpoint header lacks {missing}")
    return header, tensors


def _subdict(tensors: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    p = prefix + "."
    return {k[len(p):]: v for k, v in tensors.items() if k.startswith(p)}


def check_normalizer(file: Path, tensors: dict[str, torch.Tensor], channels: int) -> FeatureNormalizer:
    """The stored normalizer, refused unless mean and std are finite vectors of ``channels`` values, std > 0
    (a short or NaN one would otherwise surface as a shape error or NaN motion far from the file)."""
    arrays = {}
    for k in ("mean", "std"):
        name = f"normalizer.{k}"
        t = tensors.get(name)
        if t is None:
            raise DataError(file, f"the checkpoint has no normalizer (tensor '{name}' is missing)")
        if not t.dtype.is_floating_point or tuple(t.shape) != (channels,):
            raise DataError(file, f"'{name}' must be a float vector of {channels} values (one per feature channel), "
                                  f"got {str(t.dtype).replace('torch.', '')} of shape {tuple(t.shape)}")
        a = t.to(torch.float64).numpy()
        if not np.isfinite(a).all():
            raise DataError(file, f"'{name}' holds NaN or infinity at {int((~np.isfinite(a)).sum())} channel(s); "
                                  "every value must be finite")
        arrays[k] = a
    if (arrays["std"] <= 0).any():
        raise DataError(file, f"'normalizer.std' must be > 0 in every channel; {int((arrays['std'] <= 0).sum())} "
                              "channel(s) are not")
    return FeatureNormalizer(mean=arrays["mean"], std=arrays["std"])


def check_weights(file: Path, state: dict[str, torch.Tensor], what: str) -> None:
    """Every tensor of ``state`` floating point and finite: NaN weights make NaN motion and a reward of 0."""
    for k, v in state.items():
        if not v.dtype.is_floating_point:
            raise DataError(file, f"the {what} '{k}' must be floating point, got {str(v.dtype).replace('torch.', '')}")
        if not bool(torch.isfinite(v).all()):
            raise DataError(file, f"the {what} '{k}' hold NaN or infinity; every weight must be finite")


def build_denoiser(file: Path, header: dict, state: dict[str, torch.Tensor], what: str = "weights") -> Denoiser:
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
        raise DataError(file, f"the {what} do not fit the stored denoiser config (missing, extra or "
                              "differently shaped tensors)")
    check_weights(file, state, what)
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
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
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
    what = "EMA weights" if weights == "ema" else "training weights"
    net = build_denoiser(file, header, _subdict(tensors, weights), what).eval()
    for p in net.parameters():
        p.requires_grad_(False)
    if net.cfg.channels != layout.per_frame or net.cfg.window != layout.window:
        raise DataError(file, f"denoiser shape ({net.cfg.window}, {net.cfg.channels}) disagrees with its layout "
                              f"({layout.window}, {layout.per_frame})")
    if not isinstance(header["styles"], list) or not all(isinstance(x, str) for x in header["styles"]):
        raise DataError(file, "the checkpoint's 'styles' must be a list of style names")
    if len(header["styles"]) != net.cfg.num_styles:
        raise DataError(file, f"{len(header['styles'])} style names for a denoiser with {net.cfg.num_styles} styles")
    norm = check_normalizer(file, tensors, layout.per_frame)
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
    _check_export_target(out)
    make_folder(out.parent)
    blob = st_save(keep, metadata=meta)
    with atomic_open(out, "wb") as f:
        f.write(blob)
    return out


def _check_export_target(out: Path) -> None:
    """An export may replace an earlier export, nothing else: not another kind of file, and not a training
    checkpoint, whose weights, optimizer and RNG state (what a resumed training needs) the copy lacks."""
    check_replaceable(out, FORMAT, "prior")
    if out.exists():
        header, _ = read_checkpoint(out)
        if not header.get("exported"):
            raise SaveError(f"{out}: holds a training checkpoint (step {header.get('step')}); an export over it "
                            "would lose what resuming its training needs, so it is kept: choose another output")


# The AdamW state of one parameter, as torch saves it (amsgrad adds max_exp_avg_sq).
_ADAMW_STATE = ("step", "exp_avg", "exp_avg_sq")


def _kind_of(ref) -> str:
    if isinstance(ref, bool):
        return "true or false"
    if ref is None:
        return "null, true or false"
    if isinstance(ref, (int, float)):
        return "a finite number >= 0"
    if isinstance(ref, (list, tuple)):
        return f"a list of {len(ref)} numbers in [0, 1)"
    return type(ref).__name__


def _fits(v, ref) -> bool:
    """Whether a saved optimizer hyperparameter ``v`` is usable where a fresh optimizer has ``ref``."""
    if isinstance(ref, bool):
        return isinstance(v, bool)
    if ref is None:
        return v is None or isinstance(v, bool)
    if isinstance(ref, (int, float)):
        return is_finite_number(v) and v >= 0
    if isinstance(ref, (list, tuple)):  # betas: 1 or more would divide by zero in the bias correction
        return (isinstance(v, (list, tuple)) and len(v) == len(ref)
                and all(is_finite_number(b) and 0 <= b < 1 for b in v))
    return isinstance(v, type(ref))


def optimizer_state(file: Path, header: dict, tensors: dict[str, torch.Tensor], optimizer: torch.optim.Optimizer,
                    names: list[str] | None = None) -> dict | None:
    """Rebuild ``optimizer.state_dict()`` from a checkpoint, or None when it holds none.

    ``optimizer`` is a fresh AdamW over the model's parameters (``names`` are their names, for the
    messages): the saved groups must list the same parameters, their hyperparameters must be of the
    fresh ones' kinds, and every moment must be finite and shaped like its parameter. torch itself
    checks none of this when loading and fails at the first step, or trains on NaN.
    """
    groups = header.get("optimizer_param_groups")
    optim = _subdict(tensors, "optim")
    if groups is None or groups == []:
        if optim:
            raise DataError(file, f"the checkpoint holds {len(optim)} optimizer tensor(s) but no "
                                  "'optimizer_param_groups' in its header")
        return None
    fresh = optimizer.state_dict()["param_groups"]
    params = [p for g in optimizer.param_groups for p in g["params"]]
    names = names or [str(i) for i in range(len(params))]
    if not isinstance(groups, list) or len(groups) != len(fresh) or not all(isinstance(g, dict) for g in groups):
        raise DataError(file, f"'optimizer_param_groups' in the header must be a list of {len(fresh)} parameter "
                              f"group table(s), got {json.dumps(groups)[:80]}")
    for i, (g, f) in enumerate(zip(groups, fresh)):
        ids = g.get("params")
        if not isinstance(ids, list) or [type(x) for x in ids] != [int] * len(ids) or ids != f["params"]:
            raise DataError(file, f"optimizer parameter group {i} must list the model's parameters "
                                  f"{f['params'][0]}..{f['params'][-1]}, got {json.dumps(ids)[:80]}")
        for k, ref in f.items():
            if k != "params" and k in g and not _fits(g[k], ref):  # a key older torch lacked is defaulted by torch
                raise DataError(file, f"optimizer parameter group {i}: '{k}' must be {_kind_of(ref)}, "
                                      f"got {json.dumps(g[k])[:40]}")
    want = set(_ADAMW_STATE) | ({"max_exp_avg_sq"} if any(g.get("amsgrad") for g in groups) else set())
    state: dict[int, dict] = {}
    for k, v in optim.items():
        pid, _, key = k.partition(".")
        if not pid.isdigit() or int(pid) >= len(params) or key not in want:
            raise DataError(file, f"optimizer tensor 'optim.{k}' must be named optim.<parameter 0..{len(params) - 1}>"
                                  f".<one of {sorted(want)}>")
        state.setdefault(int(pid), {})[key] = v
    for pid, st in sorted(state.items()):
        if set(st) != want:
            raise DataError(file, f"the optimizer state of parameter {pid} ({names[pid]}) has {sorted(st)}, "
                                  f"expected {sorted(want)}")
        for key, v in st.items():
            shape = () if key == "step" else tuple(params[pid].shape)
            if not v.dtype.is_floating_point or tuple(v.shape) != shape:
                raise DataError(file, f"optimizer tensor 'optim.{pid}.{key}' must be a float tensor of shape {shape} "
                                      f"(that of {names[pid]}), got {str(v.dtype).replace('torch.', '')} of shape "
                                      f"{tuple(v.shape)}")
            if not bool(torch.isfinite(v).all()) or (key != "exp_avg" and bool((v < 0).any())):
                raise DataError(file, f"optimizer tensor 'optim.{pid}.{key}' holds NaN, infinity"
                                      f"{'' if key == 'exp_avg' else ' or a negative value'}")
    return {"state": state, "param_groups": groups}


def rng_state(file: Path, tensors: dict[str, torch.Tensor], like: torch.Generator) -> torch.Tensor | None:
    """The saved data RNG state (``rng.torch``), checked to fit a generator like ``like``; None when absent."""
    t = tensors.get("rng.torch")
    if t is None:
        return None
    want = tuple(like.get_state().shape)
    if t.dtype != torch.uint8 or tuple(t.shape) != want:
        raise DataError(file, f"'rng.torch' must be a uint8 vector of {want[0]} bytes (a torch CPU generator's "
                              f"state), got {str(t.dtype).replace('torch.', '')} of shape {tuple(t.shape)}")
    try:
        torch.Generator().set_state(t)
    except RuntimeError as exc:
        raise DataError(file, f"'rng.torch' is not a valid generator state ({exc})") from None
    return t
