"""Heat colouring: per-body values (e.g. the prior's SDS residual) as per-geom colours."""
from __future__ import annotations

import numpy as np

# Blue (as expected) through yellow to red (the prior finds this body's motion unnatural).
_STOPS = np.array([[0.0, 0.20, 0.45, 0.95], [0.5, 0.95, 0.85, 0.20], [1.0, 0.90, 0.10, 0.10]])


def colormap(v: np.ndarray) -> np.ndarray:
    """Values in [0, 1] to RGB."""
    v = np.clip(np.asarray(v, dtype=float), 0.0, 1.0)
    return np.stack([np.interp(v, _STOPS[:, 0], _STOPS[:, c]) for c in (1, 2, 3)], axis=-1)


def heat_rgba(geom_bodyid: np.ndarray, body_heat: np.ndarray, low: float = 1.0, high: float = 4.0) -> np.ndarray:
    """``(ngeom, 4)`` colours: character geoms (model bodies 1..B) coloured by their body's heat,
    mapped linearly from ``low`` (blue) to ``high`` (red); other geoms NaN (keep their colour)."""
    body_heat = np.asarray(body_heat, dtype=float)
    out = np.full((len(geom_bodyid), 4), np.nan, dtype=np.float32)
    b = np.asarray(geom_bodyid) - 1
    mine = (b >= 0) & (b < len(body_heat))
    v = (body_heat[b[mine]] - low) / max(high - low, 1e-9)
    out[mine, :3] = colormap(v)
    out[mine, 3] = 1.0
    return out
