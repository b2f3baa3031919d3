"""Task markers (``core.tasks.markers.Marker``: targets, the dodgeball, the carried box) as scene geoms.

The studio shows the character on a model without the task's objects, so during policy
playback the ball and the box exist in the picture only as these markers. ``add_markers`` is
meant to be called from a ``MujocoView`` overlay: it appends decor geoms to an ``MjvScene``
after the model's own geoms, and stops quietly when the scene is full.
"""
from __future__ import annotations

from typing import Iterable

import mujoco
import numpy as np

from core.tasks.markers import Marker

DISC_HALF_HEIGHT = 0.006  # a disc is a flat cylinder lying on the floor or at a target height
ARROW_WIDTH = 0.035
KINDS = ("sphere", "box", "arrow", "disc")


def _geom_size(m: Marker) -> np.ndarray:
    """The marker's size as ``mjv_initGeom`` reads it: MJCF geom sizes (a cylinder: radius, half height)."""
    s = [float(v) for v in m.size] or [0.1]
    if m.kind == "box":
        return np.array((s * 3)[:3] if len(s) < 3 else s[:3])
    if m.kind == "disc":
        return np.array([s[0], DISC_HALF_HEIGHT, 0.0])
    return np.array([s[0], 0.0, 0.0])


def add_markers(scn: mujoco.MjvScene, markers: Iterable[Marker]) -> int:
    """Append one geom per marker to ``scn``; returns how many were added.

    Raises ``ValueError`` naming the marker for a kind this viewer cannot draw, so a new task's
    markers fail loudly in tests rather than silently disappearing.
    """
    added = 0
    eye = np.eye(3).reshape(-1)
    for m in markers:
        if m.kind not in KINDS:
            raise ValueError(f"marker {m.label or m!r}: kind {m.kind!r} is not one of {', '.join(KINDS)}")
        if scn.ngeom >= scn.maxgeom:
            break
        g = scn.geoms[scn.ngeom]
        rgba = np.asarray(m.colour, dtype=np.float32)
        pos = np.asarray(m.position, dtype=float)
        if m.kind == "arrow":
            d = np.asarray(m.direction if m.direction is not None else (1.0, 0.0, 0.0), dtype=float)
            n = float(np.linalg.norm(d))
            length = float(m.size[0]) if m.size else 0.5
            if n < 1e-9 or length <= 0:
                continue  # no direction (e.g. a zero target speed): nothing to point at
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), eye, rgba)
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, ARROW_WIDTH, pos, pos + d / n * length)
        else:
            kind = {"sphere": mujoco.mjtGeom.mjGEOM_SPHERE, "box": mujoco.mjtGeom.mjGEOM_BOX,
                    "disc": mujoco.mjtGeom.mjGEOM_CYLINDER}[m.kind]
            mujoco.mjv_initGeom(g, kind, _geom_size(m), pos, eye, rgba)
        g.category = mujoco.mjtCatBit.mjCAT_DECOR
        if m.label:
            g.label = m.label[:99]
        scn.ngeom += 1
        added += 1
    return added
