"""A short human-readable summary of a motion file (``motion info``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from core.character.humanoid import humanoid
from core.motion.loaders import load_any


def describe(path: Path, retarget_map: str | None = None) -> str:
    spec = humanoid()
    m = load_any(path, spec, retarget_map)
    feet = m.foot_heights(spec).min(axis=1)
    xy = m.root_pos[:, :2]
    path_len = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
    lines = [
        f"{path}",
        f"  name        {m.name}",
        f"  frames      {m.num_frames} at {m.fps:g} Hz ({m.duration:.2f} s), loop {m.loop}",
        f"  character   {m.character_id}",
        f"  root height {m.root_pos[:, 2].min():.3f} .. {m.root_pos[:, 2].max():.3f} m",
        f"  root path   {path_len:.2f} m, mean speed {path_len / max(m.duration, 1e-9):.2f} m/s",
        f"  lowest foot {feet.min():+.3f} .. {feet.max():+.3f} m",
    ]
    return "\n".join(lines)
