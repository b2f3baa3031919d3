"""A motion library: the clips of a dataset file, with weights and labels, on one character.

A dataset file (TOML, or YAML with the same fields) lists clips:

    name = "locomotion"

    [augment]                 # optional, for the whole file: extra copies of every clip (and mirror),
    joint_offset_deg = 6.0    # each ball joint turned by a constant random rotation (per-axis std, degrees)
    copies = 2                # copies per clip (and per mirror image)
    seed = 0
    speeds = [0.8, 1.25]      # and a copy of every clip (mirrors and offset copies too) played at each
                              # speed: at most 8 distinct speeds in [0.5, 2], none of them 1

    [[clips]]
    file = "data:motions/deepmimic/motions/humanoid3d_walk.txt"   # data: = the shared corpus
    weight = 1.0
    style = "normal"          # optional labels
    content = "walk"
    mirror = false            # also add the left/right mirror image
    map = "bandai_namco"      # retarget map for BVH clips (resources/retarget/<map>.toml)

An offset copy is the clip as another capture session's calibration would have recorded it
(each long walk in the corpus holds its feet at its own angle); a prior trained with them
scores an unseen clip closer to the clips it saw (bench.bench_heldout: a lower held-out loss;
it does not teach the prior to see a held pose). A speed copy is the clip played faster or slower,
its velocities scaled with it: the same poses at other speeds, so that a prior cannot read a
window's speed off its poses alone and has to match it to how far the body moves.

Relative paths are relative to the dataset file; ``data:`` paths to ``$SMP_DATA_DIR``;
``embedded:`` paths to the clips shipped inside the pybullet wheel.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from core.character.humanoid import CharacterSpec, humanoid
from core.errors import DataError
from core.files import read_text, read_toml
from core.geom import quat
from core.motion.features import FEATURE_FPS, WINDOW, motion_windows
from core.motion.motion import Motion
from core.values import is_int

_CLIP_KEYS = {"file", "weight", "style", "content", "mirror", "map", "name", "start", "end"}
_TOP_KEYS = {"name", "description", "clips", "fps", "augment"}
_AUGMENT_KEYS = {"joint_offset_deg", "copies", "seed", "speeds"}
SPEED_RANGE = (0.5, 2.0)


@dataclass(frozen=True)
class ClipEntry:
    motion: Motion
    weight: float
    style: str | None = None
    content: str | None = None
    source: str = ""


@dataclass
class MotionLibrary:
    """Clips resampled to the feature rate, with normalized sampling weights."""

    name: str
    clips: list[ClipEntry]
    spec: CharacterSpec = field(repr=False)
    fps: float = FEATURE_FPS

    @property
    def weights(self) -> np.ndarray:
        w = np.array([c.weight for c in self.clips], dtype=float)
        w = w / w.max()  # first, so that huge weights cannot overflow the sum
        return w / w.sum()

    @property
    def styles(self) -> list[str]:
        return sorted({c.style for c in self.clips if c.style})

    @property
    def total_seconds(self) -> float:
        return float(sum(c.motion.duration for c in self.clips))

    def windows(self, window: int = WINDOW, stride: int = 1,
                frame: str = "heading") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every feature window of every clip (in the feature ``frame``): ``(N, window, C)``, clip index
        and style index (-1: none)."""
        styles = self.styles
        xs, clip_ids, style_ids = [], [], []
        for i, c in enumerate(self.clips):
            w = motion_windows(c.motion, self.spec, window=window, fps=self.fps, stride=stride, frame=frame)
            xs.append(w)
            clip_ids.append(np.full(len(w), i))
            style_ids.append(np.full(len(w), styles.index(c.style) if c.style else -1))
        return np.concatenate(xs), np.concatenate(clip_ids), np.concatenate(style_ids)

    def sample(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Random (clip index, start time) pairs: clips by weight, times uniform on each clip."""
        idx = rng.choice(len(self.clips), size=n, p=self.weights)
        dur = np.array([self.clips[i].motion.duration for i in idx])
        return idx, rng.random(n) * dur

    def summary(self) -> dict:
        return {"name": self.name, "clips": len(self.clips), "seconds": round(self.total_seconds, 2),
                "styles": self.styles, "sources": [c.source for c in self.clips]}


def resolve_clip_path(raw: str, base: Path) -> Path:
    from core.motion.embedded import embedded_motion_dir
    from core.paths import data_dir

    if raw.startswith("data:"):
        root = data_dir()
        if root is None:
            raise DataError(raw, "the shared motion corpus is not available; set SMP_DATA_DIR to its folder")
        return root / raw[len("data:"):]
    if raw.startswith("embedded:"):
        root = embedded_motion_dir()
        if root is None:
            raise DataError(raw, "the embedded clips (pybullet_data) are not installed; run the setup script")
        return root / raw[len("embedded:"):]
    p = Path(raw).expanduser()
    return p if p.is_absolute() else base / p


def load_dataset_file(path: str | Path) -> dict:
    path = Path(path)
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        text = read_text(path, "dataset file")
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise DataError(path, f"not valid YAML: {exc}") from None
        except RecursionError:
            raise DataError(path, "not a dataset file: the YAML is nested too deeply") from None
    else:
        doc = read_toml(path, "dataset file")
    if not isinstance(doc, dict):
        raise DataError(path, "expected a table with a 'clips' list")
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise DataError(path, f"unknown field(s) {sorted(map(str, unknown))}; allowed: {sorted(_TOP_KEYS)}")
    if not isinstance(doc.get("name", ""), str):
        raise DataError(path, "'name' must be a string", where="field 'name'")
    clips = doc.get("clips")
    if not isinstance(clips, list) or not clips:
        raise DataError(path, "'clips' must be a non-empty list of clip tables", where="field 'clips'")
    for i, c in enumerate(clips):
        where = f"clip {i + 1}"
        if not isinstance(c, dict):
            raise DataError(path, "each clip must be a table with at least 'file'", where=where)
        bad = set(c) - _CLIP_KEYS
        if bad:
            raise DataError(path, f"unknown field(s) {sorted(map(str, bad))}; allowed: {sorted(_CLIP_KEYS)}",
                            where=where)
        for k in ("style", "content", "map", "name"):
            if c.get(k) is not None and not isinstance(c[k], str):
                raise DataError(path, f"'{k}' must be a string, got {c[k]!r}", where=where)
        if not isinstance(c.get("mirror", False), bool):
            raise DataError(path, f"'mirror' must be true or false, got {c['mirror']!r}", where=where)
        for k in ("start", "end"):
            v = c.get(k)
            if v is not None and (not is_int(v) or v < 0):
                raise DataError(path, f"'{k}' must be a frame number >= 0, got {v!r}", where=where)
        if not isinstance(c.get("file"), str):
            raise DataError(path, "'file' must be a path string", where=where)
        w = c.get("weight", 1.0)
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0 < w <= 1e300:
            raise DataError(path, f"'weight' must be a positive number, got {w!r}", where=where)
    _check_augment(path, doc.get("augment"))
    return doc


def _check_augment(path: Path, aug) -> None:
    if aug is None:
        return
    if not isinstance(aug, dict):
        raise DataError(path, "'augment' must be a table", where="field 'augment'")
    bad = set(aug) - _AUGMENT_KEYS
    if bad:
        raise DataError(path, f"unknown field(s) {sorted(map(str, bad))}; allowed: {sorted(_AUGMENT_KEYS)}",
                        where="table 'augment'")
    deg = aug.get("joint_offset_deg", 0.0)
    if isinstance(deg, bool) or not isinstance(deg, (int, float)) or not 0.0 <= deg <= 45.0:
        raise DataError(path, f"'joint_offset_deg' must be a number of degrees in [0, 45], got {deg!r}",
                        where="table 'augment'")
    if deg == 0 and ("copies" in aug or "seed" in aug):
        raise DataError(path, "'copies' and 'seed' make offset copies only with 'joint_offset_deg' > 0",
                        where="table 'augment'")
    speeds = aug.get("speeds", [])
    lo, hi = SPEED_RANGE
    ok = isinstance(speeds, list) and len(speeds) <= 8 and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and lo <= v <= hi and v != 1 for v in speeds)
    if not ok or len({float(v) for v in speeds}) < len(speeds):
        raise DataError(path, f"'speeds' must be a list of at most 8 distinct playback speeds in [{lo:g}, {hi:g}], "
                        f"none of them 1, got {speeds!r}", where="table 'augment'")
    for k, lo, hi in (("copies", 1, 16), ("seed", 0, 2**32 - 1)):
        v = aug.get(k, lo)
        if not is_int(v) or not lo <= v <= hi:
            raise DataError(path, f"'{k}' must be an integer in [{lo}, {hi}], got {v!r}", where="table 'augment'")


def offset_copies(entries: list[ClipEntry], spec: CharacterSpec, deg: float, copies: int,
                  seed: int = 0) -> list[ClipEntry]:
    """``copies`` versions of every entry, each ball joint turned by its own constant random
    rotation (axis-angle with ``deg`` degrees std per axis), raised or lowered so that its planted
    feet stand where the original's do (a turned ankle moves the sole). Each copy keeps the
    entry's weight and labels, as a mirror image does."""
    rng = np.random.default_rng(seed)
    ball = np.array([j.kind == "ball" for j in spec.joints])
    out = []
    for e in entries:
        floor = e.motion.floor_height(spec)
        for k in range(copies):
            axis_angle = rng.normal(size=(spec.num_joints, 3)) * np.deg2rad(deg)
            axis_angle[~ball] = 0.0  # a hinge (knee, elbow) turns about its axis only; an offset off it is not a pose
            m = e.motion.with_joint_offsets(quat.from_expmap(axis_angle))
            m = m.raised(floor - m.floor_height(spec))  # the original's floor, not a new one
            out.append(replace(e, motion=m, source=f"{e.source}#offset{k + 1}"))
    return out


def speed_copies(entries: list[ClipEntry], speeds, fps: float = FEATURE_FPS) -> list[ClipEntry]:
    """A copy of every entry played at each of ``speeds`` (1.25: a quarter faster), resampled to
    ``fps``. Root velocities are finite differences of the poses, so they scale with the speed."""
    out = []
    for e in entries:
        for s in speeds:
            m = replace(e.motion, fps=e.motion.fps * float(s)).resampled(fps)
            out.append(replace(e, motion=m, source=f"{e.source}#speed{float(s):g}"))
    return out


def load_library(path: str | Path, spec: CharacterSpec | None = None, fps: float = FEATURE_FPS) -> MotionLibrary:
    """Build a library from a dataset file, loading (and retargeting) every clip."""
    from core.motion.loaders import load_any

    path = Path(path)
    spec = spec or humanoid()
    doc = load_dataset_file(path)
    entries: list[ClipEntry] = []
    for i, c in enumerate(doc["clips"]):
        file = resolve_clip_path(c["file"], path.parent)
        m = load_any(file, spec, c.get("map"))
        if "start" in c or "end" in c:
            m = m.sliced(int(c.get("start") or 0), c.get("end"))
            if m.num_frames < 1:
                raise DataError(path, f"'start'/'end' leave no frames of {file.name}", where=f"clip {i + 1}")
        m = m.resampled(fps)
        w = float(c.get("weight", 1.0))
        label = dict(style=c.get("style"), content=c.get("content"), source=str(file))
        entries.append(ClipEntry(m, w, **label))
        if c.get("mirror", False):
            entries.append(ClipEntry(m.mirrored(spec), w, **label))
    aug = doc.get("augment")
    if aug and aug.get("joint_offset_deg", 0.0) > 0:
        entries += offset_copies(entries, spec, float(aug["joint_offset_deg"]), int(aug.get("copies", 1)),
                                 int(aug.get("seed", 0)))
    if aug and aug.get("speeds"):
        copies = speed_copies(entries, aug["speeds"], fps)
        short = next((c for c in copies if c.motion.num_frames < WINDOW), None)
        if short is not None:
            raise DataError(path, f"speed {short.source.rsplit('#speed', 1)[1]} leaves {short.motion.num_frames} "
                            f"frames of {Path(short.source.split('#')[0]).name}, fewer than one window of {WINDOW}; "
                            "drop that speed or lengthen the clip", where="table 'augment'")
        entries += copies
    return MotionLibrary(name=str(doc.get("name", path.stem)), clips=entries, spec=spec, fps=fps)
