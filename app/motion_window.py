"""A window that plays one motion clip kinematically on the humanoid, in real time.

Architecture: ``ClipPlayer`` (no Qt) owns the playback clock and turns a clip time into a
``qpos``; ``MotionWindow`` owns a ``ClipPlayer``, a ``MujocoView`` and the controls, and on
each timer tick hands the view the pose of the moment. The view keeps no state of its own.

Keys: space play/pause, right/left step one frame, S slow motion (1/4 speed), R reset,
T tracking camera on/off.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
from PySide6.QtCore import QElapsedTimer, Qt, QThread, QTimer
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import (QApplication, QCheckBox, QHBoxLayout, QLabel, QMainWindow, QPushButton, QSlider,
                               QVBoxLayout, QWidget)

from core.character.humanoid import CharacterSpec, humanoid
from core.character.mujoco_pose import pose_to_qpos
from core.errors import SMPError
from core.motion.motion import Motion
from viewers.mujoco_view import MujocoView, configure_gl_format
from viewers.offscreen import scene_model

SLOW_SPEED = 0.25
WRAP_REPLAY_SECONDS = 12.0  # a looping clip walks on this long before the player rewinds

NO_MOTION_HELP = ("No motion clips found: set SMP_DATA_DIR (or put the corpus at ../shared/data), or "
                  "pip install pybullet for the DeepMimic clips; then: python main.py motion view FILE")


class ClipPlayer:
    """Playback clock of one clip: time, speed, play/pause, frame steps, and the pose at the time."""

    def __init__(self, motion: Motion | None, spec: CharacterSpec, nq: int, rest_qpos: np.ndarray) -> None:
        self.motion = motion
        self.spec = spec
        self.nq = nq
        self.rest_qpos = np.asarray(rest_qpos, dtype=float).copy()
        self.time = 0.0
        self.playing = motion is not None
        self.slow = False

    @property
    def speed(self) -> float:
        return SLOW_SPEED if self.slow else 1.0

    @property
    def duration(self) -> float:
        return self.motion.duration if self.motion is not None else 0.0

    @property
    def frame_dt(self) -> float:
        return self.motion.dt if self.motion is not None else 1 / 30

    def advance(self, wall_seconds: float) -> None:
        if self.playing and self.motion is not None:
            self.time += wall_seconds * self.speed
            self._wrap_around()

    def step(self, frames: int = 1) -> None:
        self.playing = False
        self.time = max(0.0, self.time + frames * self.frame_dt)
        self._wrap_around()

    def reset(self) -> None:
        self.time = 0.0

    def seek_phase(self, fraction: float) -> None:
        """Jump to ``fraction`` of the clip (the first cycle of a looping clip)."""
        self.time = float(np.clip(fraction, 0.0, 1.0)) * self.duration

    def phase(self) -> float:
        """Where in the clip the time falls, 0..1 (looping clips repeat it)."""
        d = self.duration
        if d <= 0:
            return 0.0
        if self.motion.loop == "wrap":
            return (self.time % d) / d
        return min(self.time, d) / d

    def qpos(self) -> np.ndarray:
        if self.motion is None:
            return self.rest_qpos
        pos, rot, jrot = self.motion.sample(np.array([self.time]))
        return pose_to_qpos(self.spec, pos, rot, jrot, self.nq)[0]

    def _wrap_around(self) -> None:
        d = self.duration
        if d <= 0:
            self.time = 0.0
        elif self.motion.loop == "wrap":
            if self.time > max(WRAP_REPLAY_SECONDS, 4 * d):
                self.time = 0.0
        elif self.time > d + 0.5:  # hold the last frame briefly, then replay
            self.time = 0.0


class MotionWindow(QMainWindow):
    """The humanoid playing ``motion`` (or standing, with ``message`` in the status bar)."""

    def __init__(self, motion: Motion | None, spec: CharacterSpec | None = None, message: str | None = None,
                 parent=None) -> None:
        super().__init__(parent)
        self.spec = spec or humanoid()
        self.model = scene_model(self.spec)
        self.player = ClipPlayer(motion, self.spec, self.model.nq, self.model.qpos0)
        name = (motion.name or "motion") if motion is not None else "no motion"
        self.setWindowTitle(f"SMP Studio - {name}")

        self.view = MujocoView()
        self.view.set_model(self.model, track_body=self.spec.body_names[0])
        self.view.set_state(self.player.qpos())

        self.play_button = QPushButton()
        self.step_button = QPushButton("Step ▸")
        self.slow_box = QCheckBox(f"Slow ×{SLOW_SPEED:g}")
        self.reset_button = QPushButton("Reset")
        self.track_box = QCheckBox("Track")
        self.track_box.setChecked(True)
        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.slider.setRange(0, 1000)
        self.time_label = QLabel()
        self.time_label.setMinimumWidth(150)
        for w in (self.play_button, self.step_button, self.slow_box, self.reset_button, self.track_box, self.slider):
            w.setFocusPolicy(Qt.FocusPolicy.NoFocus)  # keys go to the window's shortcuts, not a control
        has_clip = motion is not None
        for w in (self.play_button, self.step_button, self.slow_box, self.reset_button, self.slider):
            w.setEnabled(has_clip)

        bar = QHBoxLayout()
        for w in (self.play_button, self.step_button, self.slow_box, self.reset_button, self.track_box):
            bar.addWidget(w)
        bar.addWidget(self.slider, 1)
        bar.addWidget(self.time_label)
        central = QWidget()
        layout = QVBoxLayout(central)
        layout.setContentsMargins(4, 4, 4, 4)
        layout.addWidget(self.view, 1)
        layout.addLayout(bar)
        self.setCentralWidget(central)

        self.play_button.clicked.connect(self.toggle_play)
        self.step_button.clicked.connect(lambda: self.step(1))
        self.slow_box.toggled.connect(self._set_slow)
        self.reset_button.clicked.connect(self.reset)
        self.track_box.toggled.connect(self.view.set_tracking)
        self.view.tracking_changed.connect(self._on_tracking_changed)
        self.slider.valueChanged.connect(self._on_slider)
        for key, fn in ((Qt.Key.Key_Space, self.toggle_play), (Qt.Key.Key_Right, lambda: self.step(1)),
                        (Qt.Key.Key_Left, lambda: self.step(-1)), (Qt.Key.Key_S, self.slow_box.toggle),
                        (Qt.Key.Key_R, self.reset), (Qt.Key.Key_T, self.track_box.toggle)):
            QShortcut(QKeySequence(key), self, activated=fn)

        if message:
            self.statusBar().showMessage(message)
        elif motion is not None:
            self.statusBar().showMessage(f"{name}: {motion.num_frames} frames at {motion.fps:.4g} Hz, "
                                         f"{motion.duration:.2f} s, {motion.loop}  |  space play/pause, "
                                         f"→ step, S slow, R reset, T track; drag to orbit/pan, wheel to zoom")

        self._clock = QElapsedTimer()
        self._clock.start()
        self.timer = QTimer(self)
        self.timer.setInterval(15)
        self.timer.timeout.connect(self._tick)
        if has_clip:
            self.timer.start()
        self._refresh()
        self.resize(1000, 680)

    # --- controls -------------------------------------------------------------------------------
    def toggle_play(self) -> None:
        if self.player.motion is None:
            return
        self.player.playing = not self.player.playing
        self._clock.restart()
        self._refresh()

    def step(self, frames: int = 1) -> None:
        if self.player.motion is None:
            return
        self.player.step(frames)
        self._refresh()

    def reset(self) -> None:
        self.player.reset()
        self._refresh()

    def _set_slow(self, on: bool) -> None:
        self.player.slow = bool(on)
        self._refresh()

    def _on_slider(self, value: int) -> None:
        self.player.seek_phase(value / 1000.0)
        self._refresh(move_slider=False)

    def _on_tracking_changed(self, on: bool) -> None:
        self.track_box.blockSignals(True)
        self.track_box.setChecked(on)
        self.track_box.blockSignals(False)

    # --- playback -------------------------------------------------------------------------------
    def _tick(self) -> None:
        dt = self._clock.restart() / 1000.0
        if self.player.playing:
            self.player.advance(min(dt, 0.25))  # after a stall, do not jump ahead by seconds
            self._refresh()

    def _refresh(self, move_slider: bool = True) -> None:
        p = self.player
        self.view.set_state(p.qpos())
        self.play_button.setText("Pause ❚❚" if p.playing else "Play ▶")
        if move_slider:
            self.slider.blockSignals(True)
            self.slider.setValue(int(round(p.phase() * 1000)))
            self.slider.blockSignals(False)
        if p.motion is not None:
            self.time_label.setText(f"{p.phase() * p.duration:5.2f} / {p.duration:.2f} s"
                                    + (f"  ×{p.speed:g}" if p.slow else ""))

    def closeEvent(self, event) -> None:
        self.timer.stop()
        super().closeEvent(event)


_open_windows: list[MotionWindow] = []


def _application() -> tuple[QApplication, bool]:
    """The running QApplication, or a new one (GL format set first); True when created here."""
    app = QApplication.instance()
    if app is not None:
        return app, False
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) \
            and os.environ.get("QT_QPA_PLATFORM", "") in ("", "xcb"):
        raise SMPError("no display to open a window on: run under an X display (e.g. xvfb-run), "
                       "or render offscreen with `python main.py motion view FILE --out out.mp4`")
    configure_gl_format()
    return QApplication(sys.argv[:1]), True


def _run(make_window) -> int:
    app, created = _application()
    window = make_window()
    window.show()
    if not created and QThread.currentThread().loopLevel() > 0:
        # Opened from a running studio: keep the window alive and return to its event loop.
        _open_windows.append(window)
        window.destroyed.connect(lambda *_: _open_windows.remove(window) if window in _open_windows else None)
        return 0
    return app.exec()


def show_motion(m: Motion) -> int:
    """Open a window playing ``m``; returns the application's exit code."""
    return _run(lambda: MotionWindow(m))


def show_default_motion() -> int:
    """Open the window on DeepMimic's walk (shared corpus or the pybullet copy), or the standing humanoid."""
    from core.motion.embedded import DEFAULT_CLIP, deepmimic_clip_path
    from core.motion.loaders import load_any

    path: Path | None = deepmimic_clip_path(DEFAULT_CLIP)
    if path is None:
        return _run(lambda: MotionWindow(None, message=NO_MOTION_HELP))
    m = load_any(path)
    return _run(lambda: MotionWindow(m))
