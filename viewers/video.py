"""MP4 files from raw RGB frames, written by an ffmpeg subprocess, atomically.

Architecture: ``VideoWriter`` starts ``ffmpeg`` reading raw ``rgb24`` frames on its stdin and
writing H.264 (yuv420p, so every player opens it) to a hidden temporary file next to the
target. A thread feeds the pipe, so a caller on the GUI thread hands a frame over and goes
on while ffmpeg encodes. ``finish()`` closes the pipe, waits, and renames the temporary file
onto the target only when ffmpeg succeeded; ``abort()`` or any failure deletes it, so a
crash, a full disk or a killed ffmpeg never leaves a half-written file under the final name.

Finding ffmpeg: ``$SMP_FFMPEG`` if set, else ``ffmpeg`` on PATH, else the binary bundled by
the ``imageio-ffmpeg`` package (a dependency, though its wheel has no binary on every
platform). When none is found the error says what to install.
"""
from __future__ import annotations

import os
import queue
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import numpy as np

from core.errors import SMPError

INSTALL_HINT = ("install ffmpeg (Debian/Ubuntu: sudo apt install ffmpeg; macOS: brew install ffmpeg; "
                "Windows: winget install ffmpeg) or pip install imageio-ffmpeg, or point SMP_FFMPEG at an ffmpeg binary")
_ENCODERS = ("libx264", "libopenh264", "mpeg4")  # in order of preference; mpeg4 is in every build
_encoder_cache: dict[str, str] = {}


def find_ffmpeg() -> str:
    """Path of the ffmpeg binary to use; ``SMPError`` naming what is missing when there is none."""
    env = os.environ.get("SMP_FFMPEG", "").strip()
    if env:
        if os.path.isfile(env) and os.access(env, os.X_OK):
            return env
        raise SMPError(f"SMP_FFMPEG={env} is not an executable file; unset it or {INSTALL_HINT}")
    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        import imageio_ffmpeg

        bundled = imageio_ffmpeg.get_ffmpeg_exe()
        if bundled and os.path.isfile(bundled):
            return bundled
    except Exception:  # not installed, or no binary for this platform: fall through to the message
        pass
    raise SMPError(f"MP4 recording needs ffmpeg, which was not found (not on PATH, no imageio-ffmpeg binary); "
                   f"{INSTALL_HINT}")


def _encoder(ffmpeg: str) -> str:
    """The best H.264-or-fallback encoder this ffmpeg build has (asked once per binary)."""
    if ffmpeg not in _encoder_cache:
        try:
            out = subprocess.run([ffmpeg, "-hide_banner", "-encoders"], capture_output=True, text=True,
                                 timeout=20).stdout
        except (OSError, subprocess.SubprocessError) as exc:
            raise SMPError(f"cannot run {ffmpeg}: {exc}") from None
        names = {line.split()[1] for line in out.splitlines() if len(line.split()) > 1 and line.startswith(" V")}
        _encoder_cache[ffmpeg] = next((e for e in _ENCODERS if e in names), "mpeg4")
    return _encoder_cache[ffmpeg]


class VideoWriter:
    """``write(frame)`` RGB uint8 frames of one size; ``finish()`` makes ``path`` appear whole.

    Frames are cropped to even width and height (yuv420p needs both even). The first frame
    fixes the size unless ``size`` (width, height) is given.
    """

    def __init__(self, path: str | Path, fps: float = 30.0, size: tuple[int, int] | None = None,
                 queue_frames: int = 8) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise SMPError(f"{self.path}: recordings are MP4 files; give a name ending in .mp4")
        if not fps > 0:
            raise SMPError(f"video frame rate must be positive, got {fps!r}")
        if not self.path.parent.is_dir():
            raise SMPError(f"{self.path.parent} is not a folder; choose where to save the recording")
        self.fps = float(fps)
        self.ffmpeg = find_ffmpeg()
        self.encoder = _encoder(self.ffmpeg)
        self.frames = 0
        self.size: tuple[int, int] | None = None
        self._proc: subprocess.Popen | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(queue_frames)))
        self._thread: threading.Thread | None = None
        self._pipe_error: BaseException | None = None
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.stem}.", suffix=".part.mp4")
        os.close(fd)
        self.tmp_path = Path(tmp)
        self._stderr = tempfile.TemporaryFile()
        if size is not None:
            self._start(int(size[0]), int(size[1]))

    # --- the subprocess ---------------------------------------------------------------------------
    def _start(self, width: int, height: int) -> None:
        w, h = width - width % 2, height - height % 2
        if w < 2 or h < 2:
            self._discard()
            raise SMPError(f"video frames must be at least 2x2 pixels, got {width}x{height}")
        self.size = (w, h)
        quality = ["-preset", "veryfast", "-crf", "20"] if self.encoder == "libx264" else ["-q:v", "4"]
        cmd = [self.ffmpeg, "-hide_banner", "-loglevel", "error", "-y",
               "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", f"{self.fps:g}", "-i", "-",
               "-an", "-c:v", self.encoder, *quality, "-pix_fmt", "yuv420p", "-movflags", "+faststart",
               "-f", "mp4", str(self.tmp_path)]
        try:
            self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self._stderr)
        except OSError as exc:
            self._discard()
            raise SMPError(f"cannot start {self.ffmpeg}: {exc}") from None
        self._thread = threading.Thread(target=self._feed, name="video-writer", daemon=True)
        self._thread.start()

    def _feed(self) -> None:
        stdin = self._proc.stdin
        while True:
            data = self._queue.get()
            if data is None:
                break
            try:
                stdin.write(data)
            except (OSError, ValueError) as exc:  # ffmpeg died (a full disk, a bad option): finish() reports it
                self._pipe_error = exc
                break
        try:
            stdin.close()
        except OSError:
            pass

    def _ffmpeg_message(self) -> str:
        try:
            self._stderr.seek(0)
            text = self._stderr.read().decode("utf-8", "replace").strip()
        except (OSError, ValueError):
            text = ""
        return text.splitlines()[-1] if text else ""

    # --- frames --------------------------------------------------------------------------------
    def write(self, frame: np.ndarray) -> None:
        """Queue one ``(H, W, 3)`` uint8 frame (blocks only while ffmpeg is a few frames behind)."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] < 3 or frame.dtype != np.uint8:
            raise SMPError(f"video frames must be (H, W, 3) uint8 images, got {frame.shape} {frame.dtype}")
        if self._proc is None:
            self._start(frame.shape[1], frame.shape[0])
        w, h = self.size
        if frame.shape[0] not in (h, h + 1) or frame.shape[1] not in (w, w + 1):  # +1: the odd pixel cropped
            self.abort()
            raise SMPError(f"frame {frame.shape[1]}x{frame.shape[0]} does not match the video's {w}x{h}; "
                           "scale frames to one size")
        if self._pipe_error is not None or self._proc.poll() is not None:
            msg = self._ffmpeg_message() or str(self._pipe_error or f"exit code {self._proc.returncode}")
            self.abort()
            raise SMPError(f"ffmpeg stopped while recording {self.path.name}: {msg}")
        self._queue.put(np.ascontiguousarray(frame[:h, :w, :3]).tobytes())
        self.frames += 1

    # --- the end ---------------------------------------------------------------------------------
    def finish(self) -> Path:
        """Wait for ffmpeg, then rename the finished file onto ``path``; returns ``path``."""
        if self._proc is None:
            self._discard()
            raise SMPError(f"{self.path.name}: no frames were recorded, so no video was written")
        self._queue.put(None)
        self._thread.join()
        try:
            rc = self._proc.wait(timeout=120)
        except subprocess.TimeoutExpired:
            self.abort()
            raise SMPError(f"ffmpeg did not finish {self.path.name} within 2 minutes; nothing was saved") from None
        if rc != 0 or self._pipe_error is not None or not self.tmp_path.is_file() or self.tmp_path.stat().st_size == 0:
            msg = self._ffmpeg_message() or str(self._pipe_error or f"exit code {rc}")
            self._discard()
            raise SMPError(f"ffmpeg could not write {self.path.name}: {msg}; nothing was saved")
        os.replace(self.tmp_path, self.path)
        self._stderr.close()
        return self.path

    def abort(self) -> None:
        """Stop ffmpeg and delete the partial file (the target is left as it was)."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
        if self._thread is not None:
            while True:  # unblock the feeder if it waits for room, then tell it to stop
                try:
                    self._queue.get_nowait()
                except queue.Empty:
                    break
            self._queue.put(None)
            self._thread.join(timeout=10)
        if self._proc is not None:
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        self._discard()

    def _discard(self) -> None:
        try:
            self.tmp_path.unlink()
        except FileNotFoundError:
            pass
        try:
            self._stderr.close()
        except OSError:
            pass

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.finish()
        else:
            self.abort()
