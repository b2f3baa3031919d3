"""Recording the viewer to MP4 on playback time, not wall-clock time, without drawing on the GUI thread.

Architecture: no Qt. A ``Recording`` owns a ``viewers.video.VideoWriter``, a clock of *content*
time and a thread of its own. The window advances the clock by 1/30 s per policy step and by the
clip time that played, and the recording writes one frame per 1/fps of that time. So a policy
that runs slower than real time on a loaded machine, or a clip in slow motion, still gives a
video at the content's own speed; paused playback adds no frames.

When frames fall due, ``advance`` (on the caller's thread, the GUI's) only takes ``snapshot()``
of what is on screen, a cheap copy of the state, and queues it with how many frames it stands
for; the recording's thread draws it with ``grab(snapshot)`` (the viewer's renderer, which waits
for its render thread: 20-60 ms a full-size frame on software GL, which used to stall the GUI
for every recorded frame) and writes it. While MAX_PENDING snapshots wait to be drawn, newly due
frames repeat the last one queued instead (a moment held in the video, never a stalled GUI).
A drawing or writing error ends the recording; ``advance`` or ``finish`` raise it as ``SMPError``.
"""
from __future__ import annotations

import math
import threading
from collections import deque
from pathlib import Path
from typing import Callable

import numpy as np

from core.errors import SMPError
from viewers.video import VideoWriter

MAX_REPEATS = 8  # at most this many copies of one grabbed frame when playback jumped ahead
MAX_PENDING = 4  # snapshots waiting to be drawn before newly due frames repeat the last one


class Recording:
    def __init__(self, path: str | Path, grab: Callable[[object], np.ndarray], fps: float = 30.0,
                 snapshot: Callable[[], object] = lambda: None) -> None:
        self.writer = VideoWriter(path, fps=fps)
        self.grab = grab
        self.snapshot = snapshot
        self.fps = float(fps)
        self.seconds = 0.0
        self.frames = 0  # frames due so far; each is written once its snapshot is drawn
        try:
            self.writer.write(grab(snapshot()))  # the frame on screen when recording starts is frame 0 (waited for)
        except Exception as exc:  # no recording: delete the temporary file the writer made, say why
            self.writer.abort()
            if isinstance(exc, SMPError):
                raise
            raise SMPError(f"{type(exc).__name__}: {exc}") from exc
        self.frames = 1
        self._cv = threading.Condition()
        self._pending: deque[list] = deque()  # [snapshot, copies] not yet drawn, oldest first
        self._closing = False
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="recording", daemon=True)
        self._thread.start()

    @property
    def path(self) -> Path:
        return self.writer.path

    def advance(self, seconds: float) -> int:
        """Playback moved on by ``seconds``; queue the frames now due. Returns how many fell due."""
        if self._error is not None:  # the recording's thread failed: nothing more will be written
            self.abort()
            self._raise_error()
        if seconds <= 0:
            return 0
        self.seconds += float(seconds)
        due = math.floor(self.seconds * self.fps + 1e-6) + 1
        n = min(due - self.frames, MAX_REPEATS)
        if n <= 0:
            return 0
        with self._cv:
            if len(self._pending) >= MAX_PENDING:
                self._pending[-1][1] += n  # the renderer is behind: hold the last queued moment longer
            else:
                self._pending.append([self.snapshot(), n])
                self._cv.notify()
        self.frames += n
        if due - self.frames > 0:  # more than MAX_REPEATS behind: drop the gap, keep the clock honest
            self.seconds = (self.frames - 1) / self.fps
        return n

    def finish(self) -> Path:
        """Draw and write what is queued, then finish the MP4 (waits for both)."""
        self._close(drain=True)
        if self._error is not None:
            self.writer.abort()
            self._raise_error()
        return self.writer.finish()

    def abort(self) -> None:
        self._close(drain=False)
        self.writer.abort()

    def _close(self, drain: bool) -> None:
        with self._cv:
            self._closing = True
            if not drain:
                self._pending.clear()
            self._cv.notify()
        self._thread.join()

    def _raise_error(self) -> None:
        err = self._error
        if err is not None:
            raise err if isinstance(err, SMPError) else SMPError(f"{type(err).__name__}: {err}")

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._pending or self._closing)
                if not self._pending:
                    return  # closing, and everything queued was written
                snapshot, copies = self._pending.popleft()  # later frames now queue behind, or onto, the next
            try:
                image = self.grab(snapshot)
                for _ in range(copies):
                    self.writer.write(image)
            except Exception as exc:  # ffmpeg died, the viewer could not draw: the caller reports it
                with self._cv:
                    self._error = exc
                    self._pending.clear()
                return
