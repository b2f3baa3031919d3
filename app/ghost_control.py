"""The studio's ghost: its actions (toggle, what it shows) and the track it plays.

Architecture: ``GhostControl`` belongs to the ``StudioWindow`` and reads what it needs from it
(the loaded clip, the playing policy, the prior editor's recipe); the window calls
``update(t, qpos)`` whenever the character moves, with the playback time (the clip's time, or
the policy's time in its episode) and the character's pose, and ``restart()`` when an episode
or a clip starts over. The ghost's pose goes to ``MujocoView.set_ghost``. Tracks that take time
to make (prior samples: a DDIM chain of the prior; a reference clip: its dataset's library, loaded
and retargeted on first use) are made by an ``app.background.BackgroundWork`` and shown when
ready, one at a time, so the GUI thread never waits for them.
"""
from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QObject, Qt
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import QMenu

from app.background import BackgroundWork
from app.ghost import DatasetEntry, GhostTrack, clip_track, dataset_clip, dataset_entries, sample_track
from core.errors import SMPError
from core.motion.motion import Motion

MAX_MENU_CLIPS = 40


class GhostControl(QObject):
    def __init__(self, window) -> None:
        super().__init__(window)
        self.window = window
        self.track: GhostTrack | None = None
        self.dataset = ""  # the playing run's motion dataset, if it has one
        self.reference_entries: list[DatasetEntry] = []
        self._draws = 0
        self._hide_when_made = False  # the ghost was turned off while its track was being made
        self.work = BackgroundWork(self)
        self.work.done.connect(self._track_made)
        self.work.failed.connect(lambda _label, reason: self.window.show_error(reason))
        self.toggle_action = QAction("Ghost", window)
        self.toggle_action.setCheckable(True)
        self.toggle_action.setShortcut(QKeySequence(Qt.Key.Key_G))
        self.toggle_action.setToolTip("A translucent second character on the same playback time: a pinned clip, "
                                      "a clip of the run's motion dataset, or samples of the prior "
                                      "(View ▸ Ghost shows)")
        self.toggle_action.toggled.connect(self._set_shown)
        self.pin_action = QAction("This clip", window)
        self.pin_action.setToolTip("Keep the clip now loaded as the ghost; load another clip or play a policy "
                                   "to compare against it")
        self.pin_action.triggered.connect(self.pin_clip)
        self.sample_action = QAction("Prior samples (new draw)", window)
        self.sample_action.setToolTip("Sample windows of the playing policy's prior and recipe (or of the prior "
                                      "editor's recipe) and play them in turn beside the character")
        self.sample_action.triggered.connect(self.sample)
        for a in (self.toggle_action, self.pin_action, self.sample_action):
            window.addAction(a)  # shortcuts work with the menu bar hidden, too
        self.menu = QMenu("Ghost shows", window)
        self.menu.addAction(self.pin_action)
        self.reference_menu = self.menu.addMenu("Reference clip of the run")
        self.menu.addAction(self.sample_action)
        self._fill_reference_menu()

    # --- what the ghost shows --------------------------------------------------------------------
    def set_track(self, track: GhostTrack | None) -> None:
        """Show ``track`` (None: no ghost) from the current playback time."""
        self.track = track
        if track is not None:
            track.restart()
            self.window.statusBar().showMessage(f"Ghost: {track.label}", 8000)
        self.toggle_action.blockSignals(True)
        self.toggle_action.setChecked(track is not None)
        self.toggle_action.blockSignals(False)
        self.window.refresh_ghost()

    def shown(self) -> bool:
        return self.track is not None and self.toggle_action.isChecked()

    def _set_shown(self, on: bool) -> None:
        if self.work.busy:  # the track being made shows when ready only if the ghost is still on then
            self._hide_when_made = not on
            if on and self.track is None:
                return
        if on and self.track is None:
            if not self._make_default_track():
                self.toggle_action.blockSignals(True)
                self.toggle_action.setChecked(False)
                self.toggle_action.blockSignals(False)
                if not self.work.busy:  # (busy: the status bar says what is being prepared)
                    self.window.show_error("No ghost to show: load a clip in the Motions panel, play a run with a "
                                           "motion dataset, or choose a prior in the Prior editor (View ▸ Ghost shows).")
            return
        self.window.refresh_ghost()

    def _make_default_track(self) -> bool:
        """Start on the run's first reference clip, else samples of the run's prior, else show the
        loaded clip; False when there is none of them."""
        w = self.window
        if w.policy is not None and self.reference_entries:
            return self.show_reference(self.reference_entries[0])
        if w.policy is not None and w.policy.reward is not None:
            return self.sample()
        if w.player.motion is not None:
            self.set_track(self._clip(w.player.motion))
            return True
        return False

    def _clip(self, m: Motion) -> GhostTrack:
        return clip_track(m, self.window.spec, self.window.model.nq)

    def pin_clip(self) -> bool:
        if self.window.player.motion is None:
            self.window.show_error("No clip to pin as the ghost: load one in the Motions panel first.")
            return False
        self.set_track(self._clip(self.window.player.motion))
        return True

    def _make(self, what: str, fn) -> bool:
        """Make a track with ``fn`` in the background and show it when ready; False while one is being made."""
        if not self.work.start(what, fn):
            self.window.statusBar().showMessage(f"Ghost: still preparing {self.work.label}", 5000)
            return False
        self._hide_when_made = False
        self.window.statusBar().showMessage(f"Ghost: preparing {what}…")
        return True

    def _track_made(self, _label: str, track: GhostTrack) -> None:
        if self._hide_when_made:  # turned off meanwhile: keep the track for the next toggle, stay off
            self._hide_when_made = False
            self.track = track
            track.restart()
            self.window.refresh_ghost()
            return
        self.set_track(track)

    def sample(self) -> bool:
        """Start a new draw of prior samples as the ghost (shown when drawn; a failure is a message).
        False (and a message) when there is no prior to sample, or while a ghost is being prepared."""
        w = self.window
        self._draws += 1  # each draw shows new samples
        seed = self._draws
        try:
            if w.policy is not None and w.policy.reward is not None:
                r = w.policy.reward  # the ε the policy is rewarded with: its run's recipe
                label = f"samples of {Path(w.policy.path).parent.parent.name}'s prior"
                return self._make(label, lambda: self._sampled(r.prior, r.eps_fn, seed, label))
            recipe_of = getattr(w.prior_editor, "recipe", None)
            if recipe_of is None:
                raise SMPError("the prior editor is not available in this build")
            recipe = recipe_of()
        except Exception as exc:  # no recipe to sample: a message, not a crash
            w.show_error(_cannot_sample(exc))
            return False

        def draw() -> GhostTrack:
            from core.diffusion.checkpoint import load_prior
            from core.prior.recipe import compile_recipe

            prior = load_prior(recipe.prior)
            return self._sampled(prior, compile_recipe(recipe.root, prior, w.spec), seed,
                                 f"samples of {Path(recipe.prior).name}")

        return self._make(f"samples of {Path(recipe.prior).name}", draw)

    def _sampled(self, prior, eps_fn, seed: int, label: str) -> GhostTrack:
        """``sample_track`` (on the background thread), its failure worded for the user."""
        w = self.window
        try:
            return sample_track(prior, eps_fn, w.spec, w.model.nq, seed=seed, label=label)
        except Exception as exc:  # a missing or foreign prior is a message, not a crash
            raise SMPError(_cannot_sample(exc)) from exc

    # --- the run's reference clips ----------------------------------------------------------------
    def policy_started(self, player) -> None:
        """Offer the clips of ``player``'s motion dataset (listed now, loaded when chosen); start over."""
        self.dataset, self.reference_entries = "", []
        if player is not None and player.motion_dataset:
            try:
                self.reference_entries = dataset_entries(player.motion_dataset)
                self.dataset = player.motion_dataset
            except Exception as exc:  # the run still plays; only its reference ghost is unavailable
                self.window.statusBar().showMessage(f"Reference clips not available: {exc}", 10000)
        self._fill_reference_menu()
        self.restart()

    def show_reference(self, entry: DatasetEntry) -> bool:
        """Start loading ``entry`` of the run's dataset as the ghost (shown when loaded; a failure is a
        message); False while a ghost is being prepared."""
        w, dataset = self.window, self.dataset

        def load() -> GhostTrack:
            try:
                return self._clip(dataset_clip(dataset, entry, w.spec))
            except Exception as exc:  # a clip that moved or fails to retarget: a message, the run plays on
                raise SMPError(f"Cannot load the reference clip {entry.label!r} of {Path(dataset).name}: "
                               f"{exc}") from exc

        return self._make(entry.label, load)

    def _fill_reference_menu(self) -> None:
        menu = self.reference_menu
        menu.clear()
        for e in self.reference_entries[:MAX_MENU_CLIPS]:
            a = menu.addAction(e.label)
            a.triggered.connect(lambda _=False, e=e: self.show_reference(e))
        menu.setEnabled(bool(self.reference_entries))
        menu.setToolTip("" if self.reference_entries else "Play a checkpoint of a run trained with a motion dataset")

    # --- each frame ---------------------------------------------------------------------------------
    def restart(self) -> None:
        if self.track is not None:
            self.track.restart()

    def update(self, t: float, qpos) -> None:
        """Put the ghost at playback time ``t``, anchored at the character's pose ``qpos``."""
        view = self.window.view
        if self.shown():
            view.set_ghost(self.track.qpos(t, qpos[:2]))
        elif view.ghost_qpos() is not None:
            view.set_ghost(None)


def _cannot_sample(exc: BaseException) -> str:
    return (f"Cannot sample a prior for the ghost: {exc}. Choose a prior checkpoint in the Prior editor, "
            "or play a policy trained with the SMP reward.")
