"""How large to render the viewer's frames while the picture moves, to keep to a frame-time budget.

Software GL (llvmpipe) spends its time filling pixels: a 960x540 frame of the character scene costs
20-30 ms on an idle 2-core machine and several times that when training runs share the cores, so
60 frames/s at full size is out of reach there. While frames follow each other (playback, camera
drags) the viewer renders a smaller image and scales it up; once the picture holds still it draws
one frame at full size, so paused views, screenshots and recordings are always sharp.

``RenderScale`` keeps a running estimate of what a full-size frame costs (render time / scale^2:
cost follows the pixel count) and answers the linear scale that fits the budget, in steps of
1/16 so the image size does not flicker from frame to frame. On a fast GPU the estimate stays
below the budget and the scale stays 1.
"""
from __future__ import annotations

import math

STEP = 1.0 / 16.0


class RenderScale:
    def __init__(self, budget_ms: float = 1000.0 / 60.0, min_scale: float = 0.5, smoothing: float = 0.3) -> None:
        if not 0.0 < min_scale <= 1.0:
            raise ValueError(f"min_scale must be in (0, 1], got {min_scale}")
        self.budget_ms = float(budget_ms)
        self.min_scale = float(min_scale)
        self.smoothing = float(smoothing)
        self.full_ms: float | None = None  # estimated milliseconds of one full-size frame

    def observe(self, scale: float, render_ms: float) -> None:
        """A frame drawn at linear ``scale`` took ``render_ms``."""
        if render_ms <= 0 or scale <= 0:
            return
        full = render_ms / (scale * scale)
        self.full_ms = full if self.full_ms is None else (1 - self.smoothing) * self.full_ms + self.smoothing * full

    def scale(self) -> float:
        """The linear scale for the next moving frame (1 until a frame was measured)."""
        if self.full_ms is None or self.full_ms <= self.budget_ms:
            return 1.0
        s = math.sqrt(self.budget_ms / self.full_ms)
        s = math.floor(s / STEP) * STEP
        return max(self.min_scale, min(1.0, s))
