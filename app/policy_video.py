"""A policy checkpoint played headless into an MP4: the studio's recording without a window.

Architecture: a ``PolicyPlayer`` steps the policy; ``viewers.offscreen.ClipRenderer`` (MuJoCo's
offscreen renderer, EGL when there is no display) draws each step with the task's markers from
a camera that follows the character the way the viewer's tracking camera does; a
``viewers.video.VideoWriter`` makes the file appear only when it is complete. The ghost is a
studio feature (it is drawn by moderngl in the viewer's context) and is not drawn here.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

CONTROL_HZ = 30.0
FOLLOW = 0.15  # how quickly the camera's target catches up with the character per frame


def render_policy(checkpoint: str | Path, out: str | Path, seconds: float = 5.0, width: int = 640, height: int = 480,
                  seed: int = 0, markers: bool = True) -> Path:
    """Play ``checkpoint`` for ``seconds`` from its env's initial state and write ``out`` (.mp4) at 30 fps."""
    from app.policy_player import PolicyPlayer
    from core.errors import SMPError
    from viewers.markers import add_markers
    from viewers.offscreen import TRACK, ClipRenderer
    from viewers.video import VideoWriter

    if not seconds > 0:
        raise SMPError(f"seconds must be positive, got {seconds!r}")
    player = PolicyPlayer(checkpoint, seed=seed, with_prior=False)
    try:
        with ClipRenderer(width, height) as r, VideoWriter(out, fps=CONTROL_HZ) as video:
            nq = r.model.nq
            lookat = np.array(player.qpos()[:3], dtype=float)
            shown = [player.markers()]  # the latest step's markers, read by the overlay
            overlay = (lambda scn: add_markers(scn, shown[0])) if markers else None
            for _ in range(max(1, int(round(seconds * CONTROL_HZ)))):
                s = player.step()
                shown[0] = s.markers
                lookat += FOLLOW * (s.qpos[:3] - lookat)
                cam = TRACK.camera((lookat[0], lookat[1], max(0.3, lookat[2] - 0.1)))
                video.write(r.render_qpos(s.qpos[:nq], cam, overlay))
        return Path(out)
    finally:
        player.close()
