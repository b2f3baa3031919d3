"""Open any supported motion file by its extension."""
from __future__ import annotations

from pathlib import Path

from core.character.humanoid import CharacterSpec, humanoid
from core.errors import DataError
from core.motion.motion import Motion

SUPPORTED = {".txt": "DeepMimic JSON", ".json": "DeepMimic JSON", ".npz": "SMP motion", ".bvh": "BVH (retargeted)"}


def resolve_motion_arg(path: str | Path) -> Path:
    """A clip argument as a file path: ``embedded:`` and ``data:`` prefixes resolved, else as given."""
    raw = str(path)
    if raw.startswith(("embedded:", "data:")):
        from core.motion.library import resolve_clip_path
        return resolve_clip_path(raw, Path.cwd())
    return Path(path)


def load_any(path: str | Path, spec: CharacterSpec | None = None, retarget_map: str | Path | None = None) -> Motion:
    """Load a clip onto ``spec``; BVH files are retargeted with ``retarget_map`` (or a guess).

    ``embedded:NAME`` names a clip shipped inside the pybullet wheel (e.g.
    ``embedded:humanoid3d_walk.txt``) and ``data:PATH`` one in the shared corpus, as in dataset files.
    """
    path = resolve_motion_arg(path)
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
