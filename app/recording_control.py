"""The studio's MP4 recording and screenshot actions.

Architecture: ``RecordingControl`` belongs to the ``StudioWindow``; it owns the actions
(Record MP4… / Stop recording on Ctrl+R, Save screenshot… on Ctrl+Shift+S) and the running
``app.recording.Recording``. The window calls ``advance(seconds)`` with the playback time that
passed (1/30 s per policy step, the clip time that played), so videos run at the content's speed.
Every failure (no ffmpeg, an unwritable folder, ffmpeg dying) is a message in the window.
"""
from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QObject
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import QFileDialog

from app.recording import Recording
from core.errors import SMPError

FOLDER_KEY = "recording/folder"
FPS = 30.0


class RecordingControl(QObject):
    def __init__(self, window) -> None:
        super().__init__(window)
        self.window = window
        self.recording: Recording | None = None
        self.record_action = QAction("Record MP4…", window)
        self.record_action.setShortcut(QKeySequence("Ctrl+R"))
        self.record_action.setToolTip("Record the viewer to an MP4 file (needs ffmpeg); Ctrl+R again stops")
        self.record_action.triggered.connect(self.toggle)
        self.screenshot_action = QAction("Save screenshot…", window)
        self.screenshot_action.setShortcut(QKeySequence("Ctrl+Shift+S"))
        self.screenshot_action.triggered.connect(self._choose_screenshot)
        for a in (self.record_action, self.screenshot_action):
            window.addAction(a)

    def _ask(self, title: str, name: str, filt: str) -> str:
        folder = Path(str(self.window.settings.value(FOLDER_KEY, str(Path.home()))))
        path, _ = QFileDialog.getSaveFileName(self.window, title, str(folder / name), filt)
        if path:
            self.window.settings.setValue(FOLDER_KEY, str(Path(path).parent))
        return path

    # --- MP4 ----------------------------------------------------------------------------------
    def toggle(self) -> None:
        if self.recording is not None:
            self.stop()
            return
        path = self._ask("Record the viewer to MP4", "smp_studio.mp4", "MP4 video (*.mp4)")
        if path:
            self.start(path if path.lower().endswith(".mp4") else path + ".mp4")

    def start(self, path: str | Path) -> bool:
        """Record what the viewer shows, at 30 frames per second of playback time, until ``stop``."""
        if self.recording is not None:
            self.stop()
        view = self.window.view
        size = tuple(view.grab_rgb().shape[1::-1])  # the view's size now is the video's, even if it is resized
        try:
            # Frames are drawn on the recording's thread from snapshots taken here (app.recording).
            self.recording = Recording(path, lambda request: view.render_rgb(request, size), fps=FPS,
                                       snapshot=view.snapshot)
        except SMPError as exc:
            self.window.show_error(f"Cannot record {Path(path).name}: {exc}")
            return False
        self.record_action.setText("Stop recording")
        self.window.statusBar().showMessage(f"Recording to {path} (Ctrl+R stops)")
        return True

    def stop(self) -> Path | None:
        """Finish the MP4; its path, or None (and a message) when it could not be written."""
        rec, self.recording = self.recording, None
        self.record_action.setText("Record MP4…")
        if rec is None:
            return None
        try:
            out = rec.finish()
        except SMPError as exc:
            self.window.show_error(f"The recording was not saved: {exc}")
            return None
        self.window.statusBar().showMessage(f"Saved {rec.frames} frames ({rec.frames / FPS:.1f} s) to {out}", 15000)
        return out

    def advance(self, seconds: float) -> None:
        if self.recording is None:
            return
        try:
            self.recording.advance(seconds)
        except SMPError as exc:  # ffmpeg died (a full disk?): the partial file is already gone
            self.recording = None
            self.record_action.setText("Record MP4…")
            self.window.show_error(f"Recording stopped, nothing was saved: {exc}")

    # --- PNG ----------------------------------------------------------------------------------
    def _choose_screenshot(self) -> None:
        path = self._ask("Save the viewer as PNG", "smp_studio.png", "PNG image (*.png)")
        if path:
            self.save_screenshot(path)

    def save_screenshot(self, path: str | Path) -> bool:
        if not self.window.view.grabFramebuffer().save(str(path)):
            self.window.show_error(f"Cannot save the screenshot to {path} (is the folder writable, the name a .png?)")
            return False
        self.window.statusBar().showMessage(f"Saved {path}", 8000)
        return True
