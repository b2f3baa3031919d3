"""Two checkpoints side by side: two viewers playing two policies in lockstep from one initial state.

Architecture: ``CompareWindow`` is handed two loaded ``PolicyPlayer``s (the main window loads
them, so a bad checkpoint is reported there) and owns them from then on: each ``PolicySide``
steps its player on a ``app.policy_stepper.PolicyStepper`` thread (env, SMP reward: two of them
on the GUI thread were a stall of tens of ms per control step) and shows its pose, its task
markers and a reward readout (this step's r_task, r_smp and total, and the episode's return so
far). One timer asks both for a step when one is due and both have delivered the last, so they
stay in lockstep. Pause, single steps and restart wait for the steps in flight first. Restart
puts both back at the same initial state (``PolicyPlayer.start_like``). Closing the window
stops the steppers and closes the players.
"""
from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QElapsedTimer, Qt, QTimer, Signal
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import QHBoxLayout, QLabel, QPushButton, QVBoxLayout, QWidget

from app.policy_player import PlaybackSample, PolicyPlayer
from app.policy_stepper import PolicyStepper
from viewers.markers import add_markers
from viewers.mujoco_view import MujocoView

CONTROL_HZ = 30.0


def checkpoint_title(path: str | Path) -> str:
    """``run/iter_000006`` for ``run/checkpoints/iter_000006.safetensors``."""
    p = Path(path)
    run = p.parent.parent.name if p.parent.name == "checkpoints" else p.parent.name
    return f"{run}/{p.stem}"


class PolicySide(QWidget):
    """One policy: its viewer, a title and a readout of its rewards."""

    def __init__(self, player: PolicyPlayer, model, spec, parent=None) -> None:
        super().__init__(parent)
        self.player = player
        self.stepper = PolicyStepper(player)
        self.model = model
        self.last: PlaybackSample | None = None
        self.episode_return = 0.0
        self.episodes = 1
        self.view = MujocoView()
        self.view.set_model(model, track_body=spec.body_names[0])
        self.view.set_state(player.qpos()[:model.nq])
        self._markers = player.markers()
        self.view.add_overlay(lambda scn: add_markers(scn, self._markers))
        self.title = QLabel(f"<b>{checkpoint_title(player.path)}</b> &nbsp; task {player.task}")
        self.title.setToolTip(str(player.path))
        self.readout = QLabel()
        self.readout.setTextFormat(Qt.TextFormat.PlainText)
        self.readout.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        lay.addWidget(self.title)
        lay.addWidget(self.view, 1)
        lay.addWidget(self.readout)
        self._show_readout()

    def restarted(self) -> None:
        self.last = None
        self.episode_return = 0.0
        self.episodes = 1
        self._markers = self.player.markers()
        self.view.set_state(self.player.qpos()[:self.model.nq])
        self._show_readout()

    def show(self, s: PlaybackSample) -> None:
        """A finished step (from the stepper) on screen."""
        self.last = s
        self.episode_return += s.total
        self._markers = s.markers
        self.view.set_state(s.qpos[:self.model.nq])
        self._show_readout()
        if s.done:  # the env has already started the next episode
            self.episodes += 1
            self.episode_return = 0.0

    def _show_readout(self) -> None:
        s = self.last
        if s is None:
            self.readout.setText("step 0 — press Play")
            return
        smp = "–" if s.r_smp is None else f"{s.r_smp:.3f}"
        self.readout.setText(f"step {s.step}    r_task {s.r_task:.3f}    r_smp {smp}    total {s.total:.3f}    |    "
                             f"return {self.episode_return:.2f} (episode {self.episodes})"
                             + ("    episode ended" if s.done else ""))


class CompareWindow(QWidget):
    closed = Signal()

    def __init__(self, a: PolicyPlayer, b: PolicyPlayer, model, spec, parent=None) -> None:
        super().__init__(parent, Qt.WindowType.Window)
        self.setWindowTitle(f"SMP Studio - {checkpoint_title(a.path)} vs {checkpoint_title(b.path)}")
        self.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        for p in (a, b):
            p.heat = False  # no heat colouring here; it would only cost time
        self.sides = (PolicySide(a, model, spec), PolicySide(b, model, spec))
        self.playing = True
        self.same_start = False
        self.failed = ""  # why stepping stopped, once a step raised
        self.play_button = QPushButton("Pause")
        self.step_button = QPushButton("Step ▸")
        self.restart_button = QPushButton("Restart both")
        self.start_note = QLabel()
        for w in (self.play_button, self.step_button, self.restart_button):
            w.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        bar = QHBoxLayout()
        for w in (self.play_button, self.step_button, self.restart_button):
            bar.addWidget(w)
        bar.addWidget(self.start_note, 1)
        views = QHBoxLayout()
        for s in self.sides:
            views.addWidget(s, 1)
        lay = QVBoxLayout(self)
        lay.addLayout(views, 1)
        lay.addLayout(bar)
        self.play_button.clicked.connect(self.toggle_play)
        self.step_button.clicked.connect(self.step)
        self.restart_button.clicked.connect(self.restart)
        QShortcut(QKeySequence(Qt.Key.Key_Space), self, self.toggle_play)
        QShortcut(QKeySequence(Qt.Key.Key_Right), self, self.step)
        QShortcut(QKeySequence(Qt.Key.Key_R), self, self.restart)
        self.restart()
        self._clock = QElapsedTimer()
        self._clock.start()
        self._due = 0.0
        self.timer = QTimer(self)
        self.timer.setInterval(15)
        self.timer.timeout.connect(self._tick)
        self.timer.start()

    @property
    def players(self) -> tuple[PolicyPlayer, PolicyPlayer]:
        return self.sides[0].player, self.sides[1].player

    def restart(self) -> None:
        """Both policies from the same initial state (the first one's)."""
        self._finish_steps()
        if self.failed:
            return
        a, b = self.players
        a.restart()
        self.same_start = b.start_like(a)
        for s in self.sides:
            s.restarted()
        self.start_note.setText("both from the same initial state" if self.same_start else
                                "the characters differ: each starts from its own initial state")

    def toggle_play(self) -> None:
        if self.failed:
            return
        self.playing = not self.playing
        self.play_button.setText("Pause" if self.playing else "Play")
        if not self.playing:
            self._finish_steps()  # both stop in the states on screen
        self._clock.restart()
        self._due = 0.0

    def step(self) -> None:
        """One control step of both (pauses)."""
        if self.failed:  # one side's stepper has ended: stepping the other alone would break lockstep
            return
        if self.playing:
            self.toggle_play()
        self._show_each(lambda s: s.stepper.step_now())

    def _finish_steps(self) -> None:
        """Wait for the steps in flight and show them (the players' envs are then in the states shown)."""
        self._show_each(lambda s: s.stepper.finish())

    def _show_each(self, fetch) -> None:
        """Show ``fetch(side)`` of each side; a step that raised pauses both and says why."""
        for s in self.sides:
            try:
                sample = fetch(s)
            except Exception as exc:  # e.g. the simulation blew up: the window stays, both stop
                self.failed = f"{checkpoint_title(s.player.path)} stopped: {type(exc).__name__}: {exc}"
                self.start_note.setText(self.failed)
                self.playing = False
                self.play_button.setText("Play")
                for b in (self.play_button, self.step_button, self.restart_button):
                    b.setEnabled(False)  # its stepper has ended: nothing more to step
                continue
            if sample is not None:
                s.show(sample)

    def _tick(self) -> None:
        dt = min(self._clock.restart() / 1000.0, 0.25)
        if not self.playing:
            return
        self._due = min(self._due + dt, 4.0 / CONTROL_HZ)  # slower than real time: no catch-up burst
        # Lockstep: a side's finished step waits, unshown, until the other side's is finished too.
        if all(s.stepper.busy for s in self.sides) and all(s.stepper.ready for s in self.sides):
            self._show_each(lambda s: s.stepper.poll())
        if self.playing and self._due >= 1.0 / CONTROL_HZ and not any(s.stepper.busy for s in self.sides):
            self._due -= 1.0 / CONTROL_HZ
            for s in self.sides:
                s.stepper.request()

    def closeEvent(self, event) -> None:
        self.timer.stop()
        for s in self.sides:
            s.stepper.stop()
            s.player.close()
        self.closed.emit()
        super().closeEvent(event)
