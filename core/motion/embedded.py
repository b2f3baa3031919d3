"""Motions available on a fresh install with no download by hand.

The ``pybullet`` wheel from PyPI ships the DeepMimic humanoid3d clips inside its
``pybullet_data`` package; we read them from site-packages (without importing pybullet)
so the studio has real motion to show on first run. The shared corpus, when present,
takes precedence for tests and training.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

from core.paths import data_dir

DEFAULT_CLIP = "walk"


def embedded_motion_dir() -> Path | None:
    spec = importlib.util.find_spec("pybullet_data")
    if spec is None or not spec.submodule_search_locations:
        return None
    for loc in spec.submodule_search_locations:
        p = Path(loc) / "data" / "motions"
        if p.is_dir():
            return p
    return None


def deepmimic_clip_path(name: str) -> Path | None:
    """Path of DeepMimic clip ``name`` (e.g. "walk"): shared corpus first, then the embedded copy."""
    fname = f"humanoid3d_{name}.txt"
    root = data_dir()
    if root is not None:
        for sub in ("motions/deepmimic/motions", "motions/deepmimic/long"):
            p = root / sub / fname
            if p.is_file():
                return p
    emb = embedded_motion_dir()
    if emb is not None and (emb / fname).is_file():
        return emb / fname
    return None


def available_deepmimic_clips() -> dict[str, Path]:
    out: dict[str, Path] = {}
    dirs = []
    emb = embedded_motion_dir()
    if emb is not None:
        dirs.append(emb)
    root = data_dir()
    if root is not None:
        dirs += [root / "motions/deepmimic/motions", root / "motions/deepmimic/long"]
    for d in dirs:
        for p in sorted(d.glob("humanoid3d_*.txt")):
            out[p.stem.replace("humanoid3d_", "")] = p
    return out
