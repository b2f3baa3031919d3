"""Open any supported motion file by its extension."""
from __future__ import annotations

from pathlib import Path

from core.character.humanoid import CharacterSpec, humanoid
from core.errors import DataError
from core.motion.motion import Motion

SUPPORTED = {".txt": "DeepMimic JSON", ".json": "DeepMimic JSON", ".npz": "SMP motion", ".bvh": "BVH (retargeted)"}


def load_any(path: str | Path, spec: CharacterSpec | None = None, retarget_map: str | Path | None = None) -> Motion:
    """Load a clip onto ``spec``; BVH files are retargeted with ``retarget_map`` (or a guess)."""
    path = Path(path)
    spec = spec or humanoid()
    ext = path.suffix.lower()
    if ext in (".txt", ".json"):
        from core.motion.deepmimic import load_deepmimic
        return load_deepmimic(path, spec)
    if ext == ".npz":
        from core.motion.storage import load_motion_npz
        m = load_motion_npz(path)
        if m.character_id != spec.character_id:
            raise DataError(path, f"clip is for character {m.character_id!r}, not {spec.character_id!r}")
        return m
    if ext == ".bvh":
        from core.motion.retarget import retarget_file
        return retarget_file(path, spec, retarget_map)
    raise DataError(path, f"unknown motion file type {ext!r}; supported: "
                          + ", ".join(f"{k} ({v})" for k, v in SUPPORTED.items()))
