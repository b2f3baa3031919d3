"""What a task wants drawn: plain frozen records a viewer turns into geometry (no Qt, no GL)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Marker:
    """``kind``: "sphere", "box", "arrow" or "disc"; world-frame position in metres."""

    kind: str
    position: tuple[float, float, float]
    size: tuple[float, ...] = (0.1,)  # sphere/disc radius, box half extents, arrow length
    direction: tuple[float, float, float] | None = None  # arrows only
    colour: tuple[float, float, float, float] = (1.0, 0.3, 0.2, 1.0)
    label: str = ""
