"""Recording the viewer to MP4 on playback time, not wall-clock time.

Architecture: no Qt. A ``Recording`` owns a ``viewers.video.VideoWriter`` and a clock of
*content* time: the window advances it by 1/30 s per policy step and by the clip time that
played, and the recording writes one frame per 1/fps of that time (grabbing the viewer through
the callable it was given). So a policy that runs slower than real time on a loaded machine,
or a clip in slow motion, still gives a video at the content's own speed; paused playback adds
no frames.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np

from viewers.video import VideoWriter

MAX_REPEATS = 8  # at most this many copies of one grabbed frame when playback jumped ahead


class Recording:
    def __init__(self, path: str | Path, grab: Callable[[], np.ndarray], fps: float = 30.0) -> None:
        self.writer = VideoWriter(path, fps=fps)
        self.grab = grab
        self.fps = float(fps)
        self.seconds = 0.0
        self.writer.write(grab())  # the frame on screen when recording starts is frame 0

    @property
    def path(self) -> Path:
        return self.writer.path

    @property
    def frames(self) -> int:
        return self.writer.frames

    def advance(self, seconds: float) -> int:
        """Playback moved on by ``seconds``; write the frames now due. Returns how many were written."""
        if seconds <= 0:
            return 0
        self.seconds += float(seconds)
        due = math.floor(self.seconds * self.fps + 1e-6) + 1
        n = min(due - self.writer.frames, MAX_REPEATS)
        if n <= 0:
            return 0
        frame = self.grab()
        for _ in range(n):
            self.writer.write(frame)
        if due - self.writer.frames > 0:  # more than MAX_REPEATS behind: drop the gap, keep the clock honest
            self.seconds = (self.writer.frames - 1) / self.fps
        return n

    def finish(self) -> Path:
        return self.writer.finish()

    def abort(self) -> None:
        self.writer.abort()
