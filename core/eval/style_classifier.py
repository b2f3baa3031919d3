"""A style classifier over feature windows: the judge of "does this sample look *sad*?".

Architecture: an MLP over a whole normalized feature window (W x C flattened), trained with
cross-entropy on the real windows of a style-labelled dataset (e.g. styles_bandai.toml).
The ``FeatureNormalizer`` is fitted on the training windows only and travels with the
weights. The train/validation split is **by time within each clip**: the last ``holdout``
fraction of each clip's windows is held out, and the W-1 windows before it (which share
frames with held-out windows) are dropped, so no held-out frame is ever seen in training.
(Splitting by clip is not meaningful for the Bandai set: each style has one clip per
content, so a held-out clip would test content transfer, not style recognition.)

The saved file is one safetensors file (weights, normalizer) whose metadata holds a JSON
header (config, styles, window shape, validation metrics): no pickle anywhere.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from core.errors import ConfigError, DataError
from core.files import atomic_write_bytes, check_replaceable
from core.motion.features import FeatureNormalizer, check_frame
from core.torch_cpu import denormals_flushed

FORMAT = "smp-style-classifier"
FORMAT_VERSION = 1


@dataclass
class ClassifierConfig:
    hidden: int = 256          # width of each hidden layer
    layers: int = 2            # hidden layers
    dropout: float = 0.2
    epochs: int = 25
    batch: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-2  # AdamW
    noise: float = 0.1         # Gaussian augmentation, in normalizer std units (robustness to samples)
    holdout: float = 0.2       # fraction of each clip's windows (its time tail) kept for validation
    seed: int = 0
    threads: int = 2           # torch CPU threads (0: leave as is)

    def __post_init__(self) -> None:
        if self.hidden < 1 or self.layers < 1 or self.epochs < 1 or self.batch < 1:
            raise ConfigError("hidden, layers, epochs and batch must be positive integers")
        if not 0.0 <= self.holdout < 0.5:
            raise ConfigError(f"holdout must be in [0, 0.5), got {self.holdout}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"dropout must be in [0, 1), got {self.dropout}")


def _mlp(inp: int, cfg: ClassifierConfig, classes: int) -> torch.nn.Sequential:
    mods: list[torch.nn.Module] = []
    d = inp
    for _ in range(cfg.layers):
        mods += [torch.nn.Linear(d, cfg.hidden), torch.nn.LayerNorm(cfg.hidden), torch.nn.GELU(),
                 torch.nn.Dropout(cfg.dropout)]
        d = cfg.hidden
    mods.append(torch.nn.Linear(d, classes))
    return torch.nn.Sequential(*mods)


def split_by_time(clip_ids: np.ndarray, holdout: float, window: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, val) masks: each clip's last ``holdout`` of windows is val, the W-1 before it a gap."""
    train = np.ones(len(clip_ids), dtype=bool)
    val = np.zeros(len(clip_ids), dtype=bool)
    for c in np.unique(clip_ids):
        idx = np.flatnonzero(clip_ids == c)
        k = int(round(len(idx) * holdout))
        if k == 0 or len(idx) - k - (window - 1) < 1:
            continue  # too short to split: all of it trains
        val[idx[-k:]] = True
        train[idx[-k - (window - 1):]] = False
    return train, val


@dataclass
class StyleClassifier:
    net: torch.nn.Sequential
    normalizer: FeatureNormalizer
    styles: list[str]
    window: int
    channels: int
    config: ClassifierConfig = field(default_factory=ClassifierConfig)
    metrics: dict = field(default_factory=dict)  # validation accuracy etc., from training
    frame: str = "heading"  # the feature frame of the windows it was trained on (core.motion.features.FRAMES)

    # --- inputs --------------------------------------------------------------------------
    def _check(self, windows) -> np.ndarray:
        w = np.asarray(windows.detach().cpu().numpy() if isinstance(windows, torch.Tensor) else windows,
                       dtype=np.float64)
        if w.ndim == 2 and w.shape == (self.window, self.channels):
            w = w[None]
        if w.ndim != 3 or w.shape[1:] != (self.window, self.channels):
            raise ValueError(f"expected raw feature windows of shape (N, {self.window}, {self.channels}), "
                             f"got {tuple(w.shape)}")
        if not np.isfinite(w).all():
            raise ValueError("feature windows contain NaN or infinity")
        return w

    def style_index(self, style: str | int) -> int:
        if isinstance(style, str):
            if style not in self.styles:
                raise ConfigError(f"unknown style {style!r}; this classifier knows: {', '.join(self.styles)}")
            return self.styles.index(style)
        i = int(style)
        if not 0 <= i < len(self.styles):
            raise ConfigError(f"style index {i} is out of range 0..{len(self.styles) - 1}")
        return i

    # --- inference -----------------------------------------------------------------------
    @torch.no_grad()
    def logits(self, windows) -> torch.Tensor:
        w = self._check(windows)
        x = torch.as_tensor(self.normalizer.normalize(w), dtype=torch.float32).flatten(1)
        self.net.eval()
        return torch.cat([self.net(x[i:i + 4096]) for i in range(0, len(x), 4096)]) if len(x) else \
            torch.zeros(0, len(self.styles))

    def classify(self, windows) -> tuple[list[str], np.ndarray]:
        """Predicted style name of each raw window and the ``(N, S)`` class probabilities."""
        p = torch.softmax(self.logits(windows), dim=-1).numpy()
        return [self.styles[i] for i in p.argmax(axis=1)], p

    def accuracy(self, windows, expected) -> float:
        """Fraction of windows classified as ``expected`` (one style for all, or one per window)."""
        w = self._check(windows)
        if isinstance(expected, (str, int, np.integer)):
            want = np.full(len(w), self.style_index(expected))
        else:
            want = np.array([self.style_index(s) for s in expected])
            if len(want) != len(w):
                raise ValueError(f"{len(w)} windows but {len(want)} expected labels")
        _, p = self.classify(w)
        return float((p.argmax(axis=1) == want).mean()) if len(w) else float("nan")

    def style_report(self, windows, expected: str) -> dict:
        """How a set of windows (e.g. a policy's motion) reads as ``expected``: the fraction classified
        as it (``style_accuracy``), the fraction classified as each style and the number of windows."""
        want = self.style_index(expected)
        w = self._check(windows)
        if len(w) == 0:
            raise ValueError("no windows to classify")
        _, p = self.classify(w)
        counts = np.bincount(p.argmax(axis=1), minlength=len(self.styles)) / len(w)
        return {"style": self.styles[want], "style_accuracy": float(counts[want]),
                "style_distribution": {s: float(c) for s, c in zip(self.styles, counts)}, "style_windows": len(w)}

    # --- files ---------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the classifier (atomically); SaveError, and the file kept, when ``path`` holds another kind of file."""
        path = Path(path)
        check_replaceable(path, FORMAT, "style classifier")
        tensors = {f"net.{k}": v.detach().cpu().contiguous() for k, v in self.net.state_dict().items()}
        tensors["normalizer.mean"] = torch.as_tensor(self.normalizer.mean, dtype=torch.float64)
        tensors["normalizer.std"] = torch.as_tensor(self.normalizer.std, dtype=torch.float64)
        header = {"styles": self.styles, "window": self.window, "channels": self.channels,
                  "config": asdict(self.config), "metrics": self.metrics, "frame": self.frame}
        meta = {"format": FORMAT, "format_version": str(FORMAT_VERSION), "header": json.dumps(header)}
        atomic_write_bytes(path, st_save(tensors, metadata=meta))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "StyleClassifier":
        path = Path(path)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise DataError(path, "style classifier file not found") from None
        except OSError as exc:  # a folder, no permission
            raise DataError(path, f"cannot read the style classifier file ({exc.strerror or type(exc).__name__})") \
                from None
        try:
            n = int.from_bytes(data[:8], "little")
            meta = json.loads(data[8:8 + n]).get("__metadata__", {}) if 0 < n < len(data) else {}
            tensors = st_load(data)
        except Exception as exc:
            raise DataError(path, f"not a safetensors file ({type(exc).__name__})") from None
        if meta.get("format") != FORMAT:
            raise DataError(path, f"format is {meta.get('format')!r}, expected {FORMAT!r} (a style classifier)")
        try:
            h = json.loads(meta["header"])
            known = {f.name for f in fields(ClassifierConfig)}
            cfg = ClassifierConfig(**{k: v for k, v in h["config"].items() if k in known})
            net = _mlp(int(h["window"]) * int(h["channels"]), cfg, len(h["styles"]))
            net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
            norm = FeatureNormalizer(tensors["normalizer.mean"].numpy(), tensors["normalizer.std"].numpy())
            frame = check_frame(h.get("frame", "heading"))  # written before frames existed: heading
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # a damaged or hand-edited file
            raise DataError(path, f"the style classifier's header or weights are incomplete ({type(exc).__name__}: "
                            f"{str(exc)[:120]})") from None
        net.eval()
        return cls(net, norm, list(h["styles"]), int(h["window"]), int(h["channels"]), cfg, h.get("metrics", {}),
                   frame)


def _fit(xn: torch.Tensor, yt: torch.Tensor, tr: np.ndarray, cfg: ClassifierConfig, n_styles: int) -> torch.nn.Module:
    """The classifier network trained on the ``tr`` windows, style-balanced."""
    g = torch.Generator().manual_seed(cfg.seed)
    net = _mlp(xn.shape[1], cfg, n_styles)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    x_tr, y_tr = xn[torch.as_tensor(np.flatnonzero(tr))], yt[torch.as_tensor(np.flatnonzero(tr))]
    # Balance styles: each sample's weight is inverse to its style's frequency.
    counts = torch.bincount(y_tr, minlength=n_styles).clamp(min=1).float()
    wts = (1.0 / counts)[y_tr]
    steps_per_epoch = max(1, len(x_tr) // cfg.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.epochs * steps_per_epoch)
    net.train()
    for _ in range(cfg.epochs * steps_per_epoch):
        i = torch.multinomial(wts, cfg.batch, replacement=True, generator=g)
        xb = x_tr[i]
        if cfg.noise > 0:
            xb = xb + cfg.noise * torch.randn(xb.shape, generator=g)
        loss = F.cross_entropy(net(xb), y_tr[i])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
    return net


@denormals_flushed()
def train_style_classifier(windows: np.ndarray, style_ids: np.ndarray, clip_ids: np.ndarray,
                           styles: list[str], cfg: ClassifierConfig | None = None) -> StyleClassifier:
    """Train on real labelled windows; ``metrics`` holds the held-out (time-tail) accuracies."""
    cfg = cfg or ClassifierConfig()
    x = np.asarray(windows, dtype=np.float64)
    if x.ndim != 3:
        raise ValueError(f"expected feature windows (N, W, C), got shape {tuple(x.shape)}")
    y = np.asarray(style_ids)
    if len(y) != len(x) or len(clip_ids) != len(x):
        raise ValueError("windows, style_ids and clip_ids must have the same length")
    if len(styles) < 2:
        raise DataError(None, f"a style classifier needs at least two styles, got {styles}")
    if (y < 0).any() or (y >= len(styles)).any():
        raise DataError(None, f"{int(((y < 0) | (y >= len(styles))).sum())} window(s) have no style label "
                              f"in 0..{len(styles) - 1}; every clip needs a 'style' for classifier training")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    tr, va = split_by_time(np.asarray(clip_ids), cfg.holdout, x.shape[1])
    norm = FeatureNormalizer.fit(x[tr])
    xn = torch.as_tensor(norm.normalize(x), dtype=torch.float32).flatten(1)
    yt = torch.as_tensor(y, dtype=torch.long)
    # Dropout draws from torch's global generator: seeded here, so the seed decides the classifier,
    # and restored after, so the caller's own draws are not moved.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        net = _fit(xn, yt, tr, cfg, len(styles))
    net.eval()
    clf = StyleClassifier(net, norm, list(styles), x.shape[1], x.shape[2], cfg)
    _, p = clf.classify(x)
    pred = p.argmax(axis=1)
    per = {s: float((pred[va & (y == k)] == k).mean()) for k, s in enumerate(styles) if (va & (y == k)).any()}
    clf.metrics = {"split": "time tail of each clip", "train_windows": int(tr.sum()), "val_windows": int(va.sum()),
                   "train_accuracy": float((pred[tr] == y[tr]).mean()),
                   "val_accuracy": float((pred[va] == y[va]).mean()) if va.any() else float("nan"),
                   "val_accuracy_per_style": per}
    return clf


def train_from_dataset(dataset: str | Path, cfg: ClassifierConfig | None = None, library=None) -> StyleClassifier:
    """Load a style-labelled dataset file (or use ``library``) and train a classifier on it."""
    from core.motion.library import load_library

    lib = library if library is not None else load_library(dataset)
    if not lib.styles:
        raise DataError(dataset, "the dataset's clips have no 'style' labels")
    unlabelled = [c.source for c in lib.clips if not c.style]
    if unlabelled:
        raise DataError(dataset, f"every clip needs a 'style' to train a style classifier; {len(unlabelled)} "
                        f"have none, the first: {unlabelled[0]}")
    if len(lib.styles) < 2:
        raise DataError(dataset, f"a style classifier needs at least two styles, the clips name only {lib.styles}")
    x, clip, style = lib.windows()
    return train_style_classifier(x, style, clip, lib.styles, cfg)
