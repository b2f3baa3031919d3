"""The prior editor's Preview and Inspect: run the recipe being edited, off the GUI thread.

Architecture: ``RecipePreview`` is handed a callable that returns the editor's current
``Recipe`` (so it never holds a stale copy) and a ``BackgroundWork`` runs one job at a time:
*Preview* samples the recipe's composed ε with DDIM (``core.prior.preview``) and emits
``samples_ready(motions, description)``; *Inspect* computes the SDS loss at every diffusion
timestep for the chosen clip and its perturbations under the same ε
(``core.eval.inspect_prior.inspect``) and emits ``inspection_ready(label, result)``. Who shows
them (the Motions dock and the viewer, the Plots dock's Inspection tab) is the window's
business. The clip to inspect is the one last loaded (``set_clip``). While a job runs an
indeterminate bar shows and both buttons are off; a request made then is refused with a
message. Every failure (no prior, a style the prior lacks, a prior for another character) is
a line in the panel.
"""
from __future__ import annotations

from typing import Callable

from PySide6.QtCore import Signal
from PySide6.QtWidgets import QFormLayout, QGroupBox, QHBoxLayout, QLabel, QProgressBar, QPushButton, QSpinBox, QVBoxLayout

from app.background import BackgroundWork
from core.character.humanoid import CharacterSpec, humanoid
from core.errors import SMPError
from core.motion.motion import Motion
from core.prior.preview import DEFAULT_SAMPLES, DEFAULT_STEPS
from core.prior.recipe import Recipe

MAX_SAMPLES = 64
ERROR_STYLE = "color: #b00020;"


def describe_recipe(recipe: Recipe) -> str:
    """A short name for legends and group labels: the recipe's name, else what its root does."""
    if recipe.name:
        return recipe.name
    root = recipe.root
    if root["kind"] == "uncond":
        return "unconditional"
    if root["kind"] == "style":
        return f"{root['style']} ×{float(root.get('cfg_weight', 1.0)):g}"
    return "masked by body group"


def _sample(recipe: Recipe, spec: CharacterSpec, n: int, steps: int, seed: int) -> list[Motion]:
    from core.prior.preview import recipe_eps, sample_motions

    prior, eps = recipe_eps(recipe, spec)
    return sample_motions(prior, eps, spec, n=n, steps=steps, seed=seed)


def _inspect(recipe: Recipe, spec: CharacterSpec, motion: Motion, seed: int) -> dict:
    from core.eval.inspect_prior import inspect
    from core.prior.preview import recipe_eps

    prior, eps = recipe_eps(recipe, spec)
    return inspect(prior, motion, eps_fn=eps, seed=seed)


class RecipePreview(QGroupBox):
    samples_ready = Signal(object, str)  # (list of Motion, description)
    inspection_ready = Signal(str, object)  # (label, core.eval.inspect_prior.inspect result)

    def __init__(self, recipe_of: Callable[[], Recipe], spec: CharacterSpec | None = None, parent=None):
        super().__init__("Preview and inspection", parent)
        self.recipe_of = recipe_of
        self.spec = spec or humanoid()
        self.clip: Motion | None = None
        self.work = BackgroundWork(self)
        self._kind = ""  # what the running job's result is: "samples" or "inspection"

        self.samples_spin = QSpinBox()
        self.samples_spin.setRange(1, MAX_SAMPLES)
        self.samples_spin.setValue(DEFAULT_SAMPLES)
        self.steps_spin = QSpinBox()
        self.steps_spin.setRange(1, 1000)  # the prior's own step count is checked when it is loaded
        self.steps_spin.setValue(DEFAULT_STEPS)
        self.steps_spin.setToolTip("DDIM steps (deterministic); more steps follow the prior more closely")
        self.seed_spin = QSpinBox()
        self.seed_spin.setRange(0, 2 ** 31 - 1)
        self.seed_spin.setToolTip("The same seed draws the same noise: change the recipe and compare")
        self.preview_button = QPushButton("Preview")
        self.preview_button.setToolTip("Sample the recipe and play the samples in the viewer "
                                       "(Motions dock ▸ Prior samples)")
        self.inspect_button = QPushButton("Inspect clip")
        self.inspect_button.setToolTip("SDS loss at every noise level for the clip last loaded and its perturbations "
                                       "(Plots dock ▸ Inspection)")
        self.clip_label = QLabel()
        self.clip_label.setWordWrap(True)
        self.busy_bar = QProgressBar()
        self.busy_bar.setRange(0, 0)  # indeterminate: the samplers do not report progress
        self.busy_bar.setMaximumHeight(10)
        self.busy_bar.setTextVisible(False)
        self.busy_bar.hide()
        self.message = QLabel()
        self.message.setWordWrap(True)

        numbers = QHBoxLayout()
        for text, spin in (("Samples", self.samples_spin), ("Steps", self.steps_spin), ("Seed", self.seed_spin)):
            numbers.addWidget(QLabel(text))
            numbers.addWidget(spin)
        buttons = QHBoxLayout()
        buttons.addWidget(self.preview_button)
        buttons.addWidget(self.inspect_button)
        form = QFormLayout()
        form.addRow(numbers)
        form.addRow(buttons)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.addLayout(form)
        lay.addWidget(self.clip_label)
        lay.addWidget(self.busy_bar)
        lay.addWidget(self.message)

        self.preview_button.clicked.connect(self.preview)
        self.inspect_button.clicked.connect(self.inspect)
        self.work.busy_changed.connect(self._on_busy)
        self.work.done.connect(self._on_done)
        self.work.failed.connect(self._on_failed)
        self.set_clip(None)

    @property
    def busy(self) -> bool:
        return self.work.busy

    def set_clip(self, motion: Motion | None, _path: str = "") -> None:
        """The clip Inspect judges (the window connects the Motions dock's loads here)."""
        self.clip = motion
        self.clip_label.setText(f"Clip to inspect: {motion.name or 'clip'} ({motion.duration:.2f} s)"
                                if motion is not None else "Clip to inspect: none (load one in the Motions dock)")
        self._on_busy(self.busy)

    # --- requests ---------------------------------------------------------------------------------
    def preview(self) -> bool:
        """Start sampling the current recipe; False (and a message) if it cannot start."""
        recipe = self._recipe()
        if recipe is None:
            return False
        n, steps, seed = self.samples_spin.value(), self.steps_spin.value(), self.seed_spin.value()
        desc, spec = f"{describe_recipe(recipe)}: {n} × DDIM {steps}, seed {seed}", self.spec
        return self._start("samples", f"Sampling {desc}", lambda: (_sample(recipe, spec, n, steps, seed), desc))

    def inspect(self) -> bool:
        """Start inspecting the chosen clip under the current recipe; False (and a message) if it cannot start."""
        if self.clip is None:
            self._say("No clip to inspect: load one in the Motions dock first.", error=True)
            return False
        recipe = self._recipe()
        if recipe is None:
            return False
        clip, seed, spec = self.clip, self.seed_spin.value(), self.spec
        label = f"{clip.name or 'clip'} · {describe_recipe(recipe)}" + (f" · seed {seed}" if seed else "")
        return self._start("inspection", f"Inspecting {label}", lambda: (label, _inspect(recipe, spec, clip, seed)))

    def _recipe(self) -> Recipe | None:
        try:
            return self.recipe_of()
        except SMPError as exc:
            self._say(f"Cannot preview: {exc}", error=True)
            return None

    def _start(self, kind: str, label: str, fn) -> bool:
        if self.busy:
            self._say(f"Busy ({self.work.label}); wait for it to finish.", error=True)
            return False
        self._kind = kind
        self.work.start(label, fn)
        self._say(f"{label}…")
        return True

    def wait(self, ms: int = -1) -> bool:
        return self.work.wait(ms)

    # --- outcomes (on the GUI thread) ------------------------------------------------------------
    def _on_busy(self, busy: bool) -> None:
        self.busy_bar.setVisible(busy)
        self.preview_button.setEnabled(not busy)
        self.inspect_button.setEnabled(not busy and self.clip is not None)

    def _on_done(self, label: str, result) -> None:
        if self._kind == "samples":
            motions, desc = result
            self._say(f"{len(motions)} samples of {desc} (Motions dock ▸ Prior samples)")
            self.samples_ready.emit(motions, desc)
        else:
            name, res = result
            self._say(f"Inspected {name} (Plots dock ▸ Inspection)")
            self.inspection_ready.emit(name, res)

    def _on_failed(self, label: str, reason: str) -> None:
        self._say(f"{label} failed: {reason}", error=True)

    def recipe_changed(self) -> None:
        """The recipe was edited: an error about the one before no longer applies (a running job's note stays)."""
        if not self.busy and self.message.styleSheet() == ERROR_STYLE:
            self._say("")

    def _say(self, text: str, error: bool = False) -> None:
        self.message.setStyleSheet(ERROR_STYLE if error else "")
        self.message.setText(text)
