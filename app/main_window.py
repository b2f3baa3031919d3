"""The studio window: the MuJoCo viewer in the middle, dockable panels around it.

Architecture: ``StudioWindow`` composes; it owns the view, one playback clock and the docks,
and wires panel signals to each other. The viewer shows one *source* at a time: a clip
(``ClipPlayer`` from the Motions panel) or a policy (``PolicyPlayer`` from the Checkpoints
panel), driven by one timer; a policy's per-step losses and rewards go to the Plots panel.
Over the source the view draws a ghost (``app.ghost_control``: a pinned clip, a clip of the
run's motion dataset or prior samples, on the same playback time) and, while a policy plays,
the task's markers; ``app.recording_control`` records the view to MP4. Two checkpoints chosen
together in the browser play side by side in an ``app.compare_window.CompareWindow``.
Nothing slow runs on the GUI thread while something plays: the view renders on its own thread
(``viewers.mujoco_view``), and a policy's steps (env, SMP reward, per-body heat) run on a
``app.policy_stepper.PolicyStepper`` thread; the timer only asks for a step when one is due and
shows each finished sample on a later tick. Pausing, single steps and stopping wait for the step
in flight, so the player's env is then in the state on screen. A checkpoint (or two to compare)
chosen in the browser loads in the background (``app.checkpoint_loading``) and plays once loaded;
recordings draw their frames on their own thread and the ghost makes its tracks in the background.
The training queue's model and runner are handed in (so tests can point them at a temp folder),
and window geometry, dock layout and panel settings live in the ``QSettings`` handed in.
"""
from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QElapsedTimer, QSettings, Qt, QTimer
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (QDockWidget, QFileDialog, QFrame, QLabel, QMainWindow, QMessageBox, QScrollArea, QSlider,
                               QWidget)

from app.checkpoint_loading import CheckpointLoading
from app.ghost_control import GhostControl
from app.motion_window import ClipPlayer
from app.panels.checkpoints import CheckpointsPanel
from app.panels.motions import MotionsPanel
from app.panels.plots import PlotsPanel
from app.panels.queue import QueuePanel
from app.recording_control import RecordingControl
from core.character.humanoid import humanoid
from core.errors import SMPError
from core.jobs.local_runner import LocalRunner
from core.jobs.queue import JobQueue
from core.motion.motion import Motion
from viewers.markers import add_markers
from viewers.mujoco_view import MujocoView
from viewers.offscreen import scene_model

LAYOUT_VERSION = 1
HIGH_QUALITY_KEY = "viewer/high_quality"
CONTROL_HZ = 30.0
ABOUT = ("<b>SMP Studio</b><br>Score-matching motion priors for physics-based character control: "
         "browse and retarget motion, compose priors, queue PPO training in worker processes, "
         "and play back checkpoints with their rewards.<br><br>"
         "Keys: Space play/pause, →/← step, S slow motion, R reset, T tracking camera, "
         "G ghost, M task markers, H heat, Ctrl+R record MP4 (again to stop), Ctrl+Shift+S screenshot, "
         "Ctrl+O open motion, Ctrl+Shift+O open run folder, Ctrl+Q quit.")


STATUS_CHARS = 140  # of an error shown in the status bar; the message box shows the whole text


class StudioWindow(QMainWindow):
    def __init__(self, settings: QSettings, queue: JobQueue, runner: LocalRunner, parent=None):
        super().__init__(parent)
        self.settings = settings
        self.setWindowTitle("SMP Studio")
        self.spec = humanoid()
        self.model = scene_model(self.spec)
        self.player = ClipPlayer(None, self.spec, self.model.nq, self.model.qpos0)
        self.policy = None  # app.policy_player.PolicyPlayer while a checkpoint plays
        self.stepper = None  # app.policy_stepper.PolicyStepper stepping self.policy off the GUI thread
        self._policy_sample = None  # the PlaybackSample on screen (None before the first step)
        self._policy_start_qpos = None  # the policy's pose before its first step
        self.last_error = ""
        self.policy_paused = False
        self.markers: tuple = ()  # the playing policy's task markers after its last step
        self.compare_window = None  # app.compare_window.CompareWindow while open

        self.view = MujocoView()
        self.view.set_model(self.model, track_body=self.spec.body_names[0])
        self.view.set_state(self.player.qpos())
        self.view.add_overlay(self._draw_markers)
        self.setCentralWidget(self.view)

        self.motions = MotionsPanel(settings)
        self.plots = PlotsPanel()
        self.queue_panel = QueuePanel(queue, runner)
        self.checkpoints = CheckpointsPanel(settings)
        self.prior_editor = self._make_prior_editor()
        self.docks: dict[str, QDockWidget] = {}
        self._dock("Motions", self.motions, Qt.DockWidgetArea.LeftDockWidgetArea)
        self._dock("Checkpoints", self.checkpoints, Qt.DockWidgetArea.LeftDockWidgetArea)
        self._dock("Prior editor", self.prior_editor, Qt.DockWidgetArea.RightDockWidgetArea, scroll=True)
        self._dock("Plots", self.plots, Qt.DockWidgetArea.BottomDockWidgetArea)
        self._dock("Training queue", self.queue_panel, Qt.DockWidgetArea.BottomDockWidgetArea)
        self.tabifyDockWidget(self.docks["Motions"], self.docks["Checkpoints"])
        self.tabifyDockWidget(self.docks["Plots"], self.docks["Training queue"])
        self.docks["Motions"].raise_()
        self.docks["Plots"].raise_()
        self.resizeDocks([self.docks["Motions"], self.docks["Prior editor"]], [300, 300], Qt.Orientation.Horizontal)
        self.resizeDocks([self.docks["Plots"]], [260], Qt.Orientation.Vertical)

        self._build_actions()
        self._build_menus()
        self.time_label = QLabel()
        self.statusBar().addPermanentWidget(self.time_label)
        self.statusBar().showMessage("Ready")

        self.motions.motion_loaded.connect(self.play_motion)
        self.motions.error.connect(self.show_error)
        self.queue_panel.error.connect(self.show_error)
        self.queue_panel.run_opened.connect(self.open_run)
        self.loading = CheckpointLoading(self)
        self.loader = self.loading.work  # busy while a checkpoint loads
        self.checkpoints.play_requested.connect(self.load_checkpoint)
        self.checkpoints.run_opened.connect(self.open_run)
        self.checkpoints.compare_requested.connect(self.load_comparison)
        self.checkpoints.branch_requested.connect(self.branch_from)
        self.checkpoints.error.connect(lambda text: self.statusBar().showMessage(text, 6000))  # a hint, not a box
        self.checkpoints.status.connect(lambda text: self.statusBar().showMessage(text, 10000))

        self.resize(1400, 900)
        self._default_state = self.saveState(LAYOUT_VERSION)
        self._restore_layout()
        self._clock = QElapsedTimer()
        self._clock.start()
        self._clock_label = QElapsedTimer()  # since the policy's status text was last set
        self._clock_label.start()
        self._policy_time = 0.0
        self.timer = QTimer(self)
        self.timer.setInterval(15)
        self.timer.timeout.connect(self._tick)
        self.timer.start()
        self._refresh_controls()

    # --- construction -------------------------------------------------------------------
    def _make_prior_editor(self) -> QWidget:
        try:
            from app.panels.prior_editor import PriorEditorPanel
        except ImportError:
            return QLabel("Prior editor: not available in this build")
        panel = PriorEditorPanel(self.settings)
        panel.error.connect(lambda text: self.show_error(text))
        # Preview's samples play from the Motions dock; Inspect judges the clip last loaded there.
        panel.samples_ready.connect(self.motions.show_samples)
        # Inspect judges the clip the user chose last; a Preview's first sample only while none was chosen.
        self.motions.clip_chosen.connect(panel.previewer.set_clip)
        self.motions.motion_loaded.connect(
            lambda m, path: panel.previewer.set_clip(m, path) if panel.previewer.clip is None else None)
        panel.inspection_ready.connect(lambda label, res: (self.plots.add_inspection(label, res),
                                                           self.docks["Plots"].raise_()))
        return panel

    def _dock(self, title: str, widget: QWidget, area, scroll: bool = False) -> QDockWidget:
        """A dock holding ``widget``; with ``scroll`` inside a scroll area, so a panel taller than the
        screen (the prior editor needs ~600 px) does not set the window's minimum height."""
        d = QDockWidget(title, self)
        d.setObjectName(title.lower().replace(" ", "_") + "_dock")
        if scroll:
            area_widget = QScrollArea()
            area_widget.setWidgetResizable(True)
            area_widget.setFrameShape(QFrame.Shape.NoFrame)
            area_widget.setWidget(widget)
            widget = area_widget
        d.setWidget(widget)
        self.addDockWidget(area, d)
        self.docks[title] = d
        return d

    def _action(self, text: str, slot, shortcut=None, checkable: bool = False) -> QAction:
        a = QAction(text, self)
        if shortcut is not None:
            a.setShortcut(QKeySequence(shortcut))
        a.setCheckable(checkable)
        (a.toggled if checkable else a.triggered).connect(slot)
        self.addAction(a)  # shortcuts work with the menu bar hidden, too
        return a

    def _build_actions(self) -> None:
        self.open_motion_action = self._action("Open motion…", self._choose_motion, QKeySequence.StandardKey.Open)
        self.open_run_action = self._action("Open run folder…", self._choose_run, "Ctrl+Shift+O")
        self.quit_action = self._action("Quit", self.close, QKeySequence.StandardKey.Quit)
        self.play_action = self._action("Play/Pause", self.toggle_play, Qt.Key.Key_Space)
        self.step_action = self._action("Step forward", lambda: self.step(1), Qt.Key.Key_Right)
        self.back_action = self._action("Step back", lambda: self.step(-1), Qt.Key.Key_Left)
        self.slow_action = self._action("Slow motion", self._set_slow, Qt.Key.Key_S, checkable=True)
        self.reset_action = self._action("Reset", self.reset, Qt.Key.Key_R)
        self.track_action = self._action("Track character", self.view.set_tracking, Qt.Key.Key_T, checkable=True)
        self.track_action.setChecked(True)
        self.view.tracking_changed.connect(self._on_tracking_changed)
        self.heat_action = self._action("SDS heat", self._set_heat, Qt.Key.Key_H, checkable=True)
        self.heat_action.setChecked(True)
        self.heat_action.setToolTip("Colour each body by how unnatural the prior finds its motion "
                                    "(SDS residual / running mean: blue as expected, red far off)")
        self.stop_policy_action = self._action("Stop policy", self.stop_policy, "Ctrl+.")
        self.ghost = GhostControl(self)
        self.markers_action = self._action("Task markers", lambda _on: self.view.update(), Qt.Key.Key_M,
                                           checkable=True)
        self.markers_action.setChecked(True)
        self.markers_action.setToolTip("Draw the task's targets, ball and box while a policy plays")
        self.quality_action = self._action("High-quality rendering", self._set_high_quality, checkable=True)
        self.quality_action.setToolTip("Shadows, reflections, multisampling and the full floor and sky. On "
                                       "software GL (no GPU) they cost 3-6x per frame (see docs/benchmarks.md), so "
                                       "they are off there by default; with a GPU they are on either way.")
        self.quality_action.setChecked(self.settings.value(HIGH_QUALITY_KEY, False, type=bool))
        self.rec = RecordingControl(self)
        self.reset_layout_action = self._action("Reset layout", self.reset_layout)
        self.about_action = self._action("About SMP Studio", self.show_about)

        bar = self.addToolBar("Playback")
        bar.setObjectName("playback_toolbar")
        for a in (self.play_action, self.back_action, self.step_action, self.slow_action, self.reset_action,
                  self.track_action, self.heat_action, self.ghost.toggle_action, self.markers_action,
                  self.rec.record_action, self.stop_policy_action):
            bar.addAction(a)
        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.slider.setRange(0, 1000)
        self.slider.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self.slider.valueChanged.connect(self._on_slider)
        bar.addWidget(self.slider)

    def _build_menus(self) -> None:
        mb = self.menuBar()
        f = mb.addMenu("&File")
        f.addAction(self.open_motion_action)
        f.addAction(self.open_run_action)
        f.addSeparator()
        f.addAction(self.rec.screenshot_action)
        f.addAction(self.rec.record_action)
        f.addSeparator()
        f.addAction(self.quit_action)
        p = mb.addMenu("&Playback")
        for a in (self.play_action, self.step_action, self.back_action, self.slow_action, self.reset_action,
                  self.track_action, self.heat_action, self.stop_policy_action):
            p.addAction(a)
        v = mb.addMenu("&View")
        for d in self.docks.values():
            v.addAction(d.toggleViewAction())
        v.addSeparator()
        v.addAction(self.ghost.toggle_action)
        v.addMenu(self.ghost.menu)
        v.addAction(self.markers_action)
        v.addAction(self.quality_action)
        v.addSeparator()
        v.addAction(self.reset_layout_action)
        h = mb.addMenu("&Help")
        h.addAction(self.about_action)

    # --- layout and settings ------------------------------------------------------------
    def _restore_layout(self) -> None:
        geo = self.settings.value("window/geometry")
        if geo is not None:
            self.restoreGeometry(geo)
        state = self.settings.value("window/state")
        if state is not None:
            self.restoreState(state, LAYOUT_VERSION)

    def save_layout(self) -> None:
        self.settings.setValue("window/geometry", self.saveGeometry())
        self.settings.setValue("window/state", self.saveState(LAYOUT_VERSION))
        self.settings.sync()

    def reset_layout(self) -> None:
        self.restoreState(self._default_state, LAYOUT_VERSION)
        for d in self.docks.values():
            d.setFloating(False)
            d.show()
        self.docks["Motions"].raise_()
        self.docks["Plots"].raise_()

    def closeEvent(self, event) -> None:
        self.save_layout()
        self.timer.stop()
        self.rec.stop()
        if self.compare_window is not None:
            self.compare_window.close()
        self.queue_panel.shutdown()
        self.queue_panel.runner.shutdown(stop_workers=False)
        self.stop_policy()
        super().closeEvent(event)

    # --- messages -----------------------------------------------------------------------
    def show_error(self, text: str) -> None:
        """Status bar plus a non-blocking message box; the studio keeps running."""
        self.last_error = text
        first = text.splitlines()[0] if text else ""
        # the status bar shares its row with the time label: a long line would run beneath it (the box has it all)
        self.statusBar().showMessage(first if len(first) <= STATUS_CHARS else first[:STATUS_CHARS - 1] + "…", 15000)
        box = QMessageBox(QMessageBox.Icon.Warning, "SMP Studio", text, QMessageBox.StandardButton.Ok, self)
        box.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        box.open()

    def show_about(self) -> None:
        QMessageBox.about(self, "About SMP Studio", ABOUT)

    # --- sources ------------------------------------------------------------------------
    def play_motion(self, motion: Motion, path: str = "") -> None:
        self.loading.clip_chosen()  # the clip, chosen later, wins over a checkpoint still loading
        self.stop_policy()
        self.player.motion = motion
        self.player.time = 0.0
        self.player.playing = True
        self._clock.restart()
        self.ghost.restart()
        self.statusBar().showMessage(f"{motion.name or Path(path).stem}: {motion.num_frames} frames at "
                                     f"{motion.fps:.4g} Hz, {motion.duration:.2f} s, {motion.loop}", 8000)
        self._refresh_controls()

    def load_checkpoint(self, path: str) -> bool:
        """Load a checkpoint in the background and play it once loaded (a click in the browser)."""
        return self.loading.load(path)

    def load_comparison(self, path_a: str, path_b: str) -> bool:
        """Load two checkpoints in the background and compare them once loaded (chosen in the browser)."""
        return self.loading.load_comparison(path_a, path_b)

    def play_checkpoint(self, path: str) -> bool:
        """Load a checkpoint now (the caller waits) and play it; False (and a message) if it cannot be loaded."""
        return self.loading.play_now(path)

    def compare_checkpoints(self, path_a: str, path_b: str) -> bool:
        """Load two checkpoints now (the caller waits) and play them side by side; False (and a message)
        on failure."""
        return self.loading.compare_now(path_a, path_b)

    def play_player(self, path: str, player) -> None:
        """Play a loaded ``PolicyPlayer`` (of checkpoint ``path``) in the viewer, instead of what played."""
        self.stop_policy()
        from app.policy_stepper import PolicyStepper

        player.heat = self.heat_action.isChecked()
        self.policy = player
        self._policy_sample = None
        self._policy_start_qpos = player.qpos()
        self.stepper = PolicyStepper(player)
        self.player.playing = False
        self._policy_time = 0.0
        self.plots.set_noise_levels(player.timesteps)
        self.markers = player.markers()
        self.ghost.policy_started(player)
        self.docks["Plots"].raise_()
        self.plots.tabs.setCurrentIndex(0)
        note = f" ({player.note})" if player.note else ""
        self.statusBar().showMessage(f"Playing {Path(path).parent.parent.name}/{Path(path).name}: task "
                                     f"{player.task}{note}", 10000)
        self._refresh_controls()

    def stop_policy(self) -> None:
        if self.policy is not None:
            stepper, self.stepper = self.stepper, None
            if stepper is not None:
                try:
                    stepper.finish()
                except Exception:  # a failing step while stopping: nothing more to show
                    pass
                stepper.stop()
            self.policy.close()
            self.policy = None
            self._policy_sample = None
            self.policy_paused = False
            self.markers = ()
            self.view.set_geom_rgba(None)
            self.ghost.policy_started(None)
            self._refresh_controls()

    def compare_players(self, players) -> None:
        """Play two loaded ``PolicyPlayer``s side by side in a ``CompareWindow``; the main view pauses."""
        from app.compare_window import CompareWindow

        if self.compare_window is not None:
            self.compare_window.close()
        if self.policy is not None:  # one thing plays at a time: the CPU goes to the comparison
            self.policy_paused = True
            self._finish_policy_step()
        self.player.playing = False
        self._refresh_controls()
        w = CompareWindow(players[0], players[1], self.model, self.spec, self)
        w.closed.connect(self._compare_closed)
        w.resize(1200, 560)
        w.show()
        self.compare_window = w

    def _compare_closed(self) -> None:
        self.compare_window = None

    def open_run(self, path: str) -> None:
        self.plots.add_run(path)
        self.docks["Plots"].raise_()

    def branch_from(self, checkpoint: str) -> None:
        """The queue's job dialog, filled with the checkpoint's run settings and starting from it."""
        from core.jobs.experiments import spec_from_checkpoint

        try:
            base = spec_from_checkpoint(checkpoint)
        except SMPError as exc:
            self.show_error(str(exc))
            return
        self.docks["Training queue"].raise_()
        self.queue_panel.open_dialog(base)

    def _choose_motion(self) -> None:
        self.motions._choose_file()

    def _choose_run(self) -> None:
        d = QFileDialog.getExistingDirectory(self, "Open a run folder")
        if d:
            self.open_run(d)

    # --- playback -----------------------------------------------------------------------
    def toggle_play(self) -> None:
        if self.policy is not None:
            self.policy_paused = not self.policy_paused
            if self.policy_paused:
                self._finish_policy_step()  # the env stops in the state on screen
        elif self.player.motion is not None:
            self.player.playing = not self.player.playing
        self._clock.restart()
        self._refresh_controls()

    def step(self, frames: int = 1) -> None:
        """Step the clip ``frames`` frames (back when negative), or a policy one control step forward (a
        simulation does not run backwards: Step back is off while a policy plays)."""
        if self.policy is not None:
            if frames > 0:
                self.policy_paused = True
                if not self._finish_policy_step():  # nothing was in flight: one step, waited for
                    self._run_policy(self.stepper.step_now)
                if self.policy is not None and self._policy_sample is not None:
                    self._show_policy_label()
        elif self.player.motion is not None:
            self.player.step(frames)
            if frames > 0:
                self.rec.advance(frames * self.player.frame_dt)
        self._refresh_controls()

    def reset(self) -> None:
        """Back to the start: of the clip, or of the policy's episode (the same start state again, from
        the player's seed, so a reset replays what was seen)."""
        if self.policy is None:
            self.player.reset()
        else:
            self._finish_policy_step()  # the step in flight lands first
            if self.policy is None:  # it failed, and the policy was stopped
                return
            self.policy.restart()
            self._policy_sample = None
            self._policy_start_qpos = self.policy.qpos()
            self.view.set_state(self._policy_start_qpos[:self.model.nq])
            self.markers = self.policy.markers()
            self.ghost.restart()
            self.ghost.update(0.0, self._policy_start_qpos)
            self.time_label.setText(f"policy: episode restarted  |  {self.view.frames_per_second():.0f} fps")
        self._refresh_controls()

    def _set_slow(self, on: bool) -> None:
        self.player.slow = bool(on)

    def _on_tracking_changed(self, on: bool) -> None:
        self.track_action.blockSignals(True)
        self.track_action.setChecked(on)
        self.track_action.blockSignals(False)

    def _on_slider(self, value: int) -> None:
        if self.policy is None and self.player.motion is not None:
            self.player.seek_phase(value / 1000.0)
            self._refresh_controls(move_slider=False)

    def _set_high_quality(self, on: bool) -> None:
        """Shadows, reflections, MSAA and the model's own floor and sky whatever the GL; off: the view
        chooses (on software GL none of them, and the lite floor and sky)."""
        self.view.set_shadows(True if on else None)
        self.view.set_msaa(int(self.model.vis.quality.offsamples) if on else None)
        self.view.set_lite_scene(False if on else None)
        self.settings.setValue(HIGH_QUALITY_KEY, bool(on))

    def _set_heat(self, on: bool) -> None:
        if self.policy is not None:
            self.policy.heat = bool(on)
        if not on:
            self.view.set_geom_rgba(None)

    def refresh_ghost(self) -> None:
        """Redraw the ghost at the current playback time (after its track or visibility changed)."""
        if self.policy is not None:
            s = self._policy_sample
            if s is None:
                self.ghost.update(0.0, self._policy_start_qpos)
            else:
                self.ghost.update(s.episode_step / CONTROL_HZ, s.qpos)
        else:
            self.ghost.update(self.player.time, self.player.qpos())

    def _draw_markers(self, scn) -> None:
        if self.policy is not None and self.markers and self.markers_action.isChecked():
            add_markers(scn, self.markers)

    def _run_policy(self, fetch) -> bool:
        """Show the sample ``fetch()`` returns (a stepper call); a failed step is a message and stops
        the policy. True when a sample was shown."""
        try:
            s = fetch()
        except Exception as exc:  # e.g. the simulation blew up: report it, keep the studio
            self.show_error(f"The policy stopped: {type(exc).__name__}: {exc}")
            self.stop_policy()
            return False
        if s is None:
            return False
        self._show_policy_sample(s)
        return True

    def _finish_policy_step(self) -> bool:
        """Wait for the step in flight, if any, and show it."""
        return self.stepper is not None and self._run_policy(self.stepper.finish)

    def _show_policy_sample(self, s) -> None:
        from viewers.heat import heat_rgba

        self._policy_sample = s
        self.view.set_state(s.qpos[:self.model.nq])
        self.markers = s.markers
        if s.done:
            self.ghost.restart()  # a new episode: the ghost starts over beside the character
        self.ghost.update(s.episode_step / CONTROL_HZ, s.qpos)
        if s.body_heat is not None and self.heat_action.isChecked():
            self.view.set_geom_rgba(heat_rgba(self.model.geom_bodyid, s.body_heat))
        self.plots.append_live(s.losses, s.r_smp, s.r_task, s.total, step=s.step)
        self.rec.advance(1.0 / CONTROL_HZ)

    def _tick(self) -> None:
        dt = min(self._clock.restart() / 1000.0, 0.25)
        if self.policy is not None:
            if self.policy_paused:
                return
            step = 1.0 / CONTROL_HZ
            self._policy_time += dt * self.player.speed
            if self._run_policy(self.stepper.poll):
                self._policy_time -= step
                if self._clock_label.elapsed() >= 250:  # a status-bar repaint per step would be GUI time for nothing
                    self._clock_label.restart()
                    self._show_policy_label()
            if self.policy is None:  # the step failed and the policy was stopped
                return
            if self._policy_time > 4 * step:
                self._policy_time = step  # too slow for real time: run as fast as we can, no catch-up burst
            if self._policy_time >= step:
                self.stepper.request()
        elif self.player.playing:
            self.player.advance(dt)
            self._refresh_controls()
            self.rec.advance(dt * self.player.speed)

    def _show_policy_label(self) -> None:
        s = self._policy_sample
        self.time_label.setText(f"policy step {s.step} (episode step {s.episode_step})  |  "
                                f"{self.view.frames_per_second():.0f} fps")

    def _refresh_controls(self, move_slider: bool = True) -> None:
        p = self.player
        if self.policy is None:
            q = p.qpos()
            self.view.set_state(q)
            self.ghost.update(p.time, q)
        playing = (not self.policy_paused) if self.policy is not None else p.playing
        self.play_action.setText("Pause" if playing else "Play")
        self.stop_policy_action.setEnabled(self.policy is not None)
        self.slider.setEnabled(self.policy is None and p.motion is not None)
        self.back_action.setEnabled(self.policy is None)
        if move_slider:
            self.slider.blockSignals(True)
            self.slider.setValue(int(round(p.phase() * 1000)))
            self.slider.blockSignals(False)
        if self.policy is None and p.motion is not None:
            self.time_label.setText(f"{p.motion.name or 'clip'}  {p.phase() * p.duration:5.2f} / {p.duration:.2f} s"
                                    + (f"  ×{p.speed:g}" if p.slow else "")
                                    + f"  |  {self.view.frames_per_second():.0f} fps")
