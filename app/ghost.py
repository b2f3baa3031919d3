"""What the viewer's ghost shows over time: a reference clip or a row of generated prior samples.

Architecture: no Qt. A ``GhostTrack`` holds one or more clips and turns a playback time (the
clip player's time, or the policy's time in its episode) into a ``qpos`` on the studio's
model; the window hands the result to ``MujocoView.set_ghost`` each frame. Builders make a
track from a clip (``clip_track``), from a clip of a run's motion dataset (``dataset_entries``
lists them without loading, ``dataset_clip`` loads one) or by sampling a prior (``sample_track``).

Placement: clips live in their own coordinates, which rarely match where the simulated
character is. When a segment (a clip's play-through, or one generated sample) begins, or the
ghost is first shown, it is shifted horizontally so that its root is above the character's
root at that moment; from there both move on their own. Heading is left as the clip has it,
so the comparison shows the clip's own direction.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from core.character.humanoid import CharacterSpec
from core.character.mujoco_pose import pose_to_qpos
from core.errors import SMPError
from core.motion.motion import Motion

HOLD_SECONDS = 0.5  # a clip that does not loop holds its last frame this long before it restarts
SAMPLES = 6  # prior samples per track
SAMPLE_STEPS = 20  # DDIM steps: previews need a glance, not the training sampler's full chain


@dataclass
class GhostTrack:
    """Clips played one after another (then again), each re-anchored at the character when it starts."""

    label: str
    motions: list[Motion]
    spec: CharacterSpec
    nq: int
    _segment: int = field(default=-1, init=False)
    _offset: np.ndarray = field(default_factory=lambda: np.zeros(2), init=False)

    def __post_init__(self) -> None:
        if not self.motions:
            raise SMPError(f"ghost {self.label!r}: no clips to show")

    @property
    def endless(self) -> bool:
        """One looping clip: it walks on (MuJoCo-style cycles carry the root forward), never restarts."""
        return len(self.motions) == 1 and self.motions[0].loop == "wrap"

    def _periods(self) -> np.ndarray:
        return np.array([m.duration + HOLD_SECONDS for m in self.motions])

    def locate(self, t: float) -> tuple[int, int, float]:
        """(segment number, clip index, time in that clip) of playback time ``t``."""
        t = max(0.0, float(t))
        if self.endless:
            return 0, 0, t
        periods = self._periods()
        total = float(periods.sum())
        rounds = int(t // total)
        r = t - rounds * total
        k = int(np.searchsorted(np.cumsum(periods), r, side="right"))
        k = min(k, len(self.motions) - 1)
        start = float(periods[:k].sum())
        return rounds * len(self.motions) + k, k, min(r - start, self.motions[k].duration)

    def restart(self) -> None:
        """Anchor afresh at the next ``qpos`` call (a new episode, a new clip in the player)."""
        self._segment = -1

    def qpos(self, t: float, anchor_xy) -> np.ndarray:
        """The ghost's pose at playback time ``t``; ``anchor_xy`` is the character's root now."""
        seg, k, local = self.locate(t)
        pos, rot, jrot = self.motions[k].sample(np.array([local]))
        if seg != self._segment:
            self._segment = seg
            self._offset = np.asarray(anchor_xy, dtype=float)[:2] - pos[0, :2]
        pos = pos.copy()
        pos[:, :2] += self._offset
        return pose_to_qpos(self.spec, pos, rot, jrot, self.nq)[0]


def clip_track(motion: Motion, spec: CharacterSpec, nq: int, label: str | None = None) -> GhostTrack:
    return GhostTrack(label or (motion.name or "clip"), [motion], spec, nq)


@dataclass(frozen=True)
class DatasetEntry:
    """One clip of a motion dataset, listed without loading it."""

    label: str
    index: int  # the clip's place in the library load_library builds (mirrored copies follow their clip)


def dataset_entries(dataset: str | Path) -> list[DatasetEntry]:
    """The clips a motion dataset (TOML) lists, cheaply (the file is parsed, no clip is loaded)."""
    from core.motion.library import load_dataset_file

    path = Path(dataset)
    if not path.is_file():
        raise SMPError(f"the run's motion dataset {path} does not exist (moved or deleted?)")
    out, index = [], 0
    for c in load_dataset_file(path)["clips"]:
        out.append(DatasetEntry(c.get("name") or Path(c["file"]).stem, index))
        index += 2 if c.get("mirror", False) else 1
    return out


_library_cache: dict[tuple[str, float], object] = {}


def dataset_clip(dataset: str | Path, entry: DatasetEntry, spec: CharacterSpec) -> Motion:
    """One listed clip, loaded (and retargeted) as training saw it; the library is kept for the next pick."""
    from core.motion.library import load_library

    path = Path(dataset)
    key = (str(path.resolve()), path.stat().st_mtime)
    if key not in _library_cache:
        _library_cache.clear()  # one dataset at a time: a library holds every clip in memory
        _library_cache[key] = load_library(path, spec)
    m = _library_cache[key].clips[entry.index].motion
    return m if m.name == entry.label else replace(m, name=entry.label)


def sample_track(prior, eps_fn, spec: CharacterSpec, nq: int, n: int = SAMPLES, seed: int = 0,
                 label: str = "prior samples") -> GhostTrack:
    """``n`` windows sampled from ``eps_fn`` (a recipe's or a style's ε on ``prior``), played in turn."""
    import torch

    from core.diffusion.sampling import ddim_sample
    from core.motion.feature_inverse import window_to_motion

    if prior.character_id != spec.character_id:
        raise SMPError(f"the prior is for character {prior.character_id!r}, the viewer shows {spec.character_id!r}")
    g = torch.Generator().manual_seed(int(seed))
    with torch.no_grad():
        x = ddim_sample(eps_fn, prior.schedule, (int(n), prior.window, prior.channels),
                        steps=min(SAMPLE_STEPS, prior.schedule.num_steps), generator=g)
        windows = prior.denormalize(x).numpy()
    if not np.isfinite(windows).all():
        raise SMPError("the prior's samples are not finite (an untrained or diverged prior?)")
    motions = [window_to_motion(spec, prior.layout, w, name=f"sample {i + 1}") for i, w in enumerate(windows)]
    return GhostTrack(label, motions, spec, nq)
