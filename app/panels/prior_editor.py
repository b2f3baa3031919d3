"""Prior editor dock: compose a recipe (prior + style + CFG, or body-group masks) and save it as JSON.

Architecture: the panel edits a ``core.prior.recipe.Recipe`` through widgets and never keeps a
second copy of the truth: ``recipe()`` builds one from the widgets (validated by
``Recipe.from_dict``), ``set_recipe()`` pushes one into the widgets with signals blocked. The
prior's style vocabulary and feature layout are read from the checkpoint header (``read_checkpoint``),
without building the network, and ``checked_recipe()`` checks the recipe against them
(``core.prior.recipe.check_recipe``: styles the prior lacks, overlapping masks): the status, Save and
Preview take only what a training job would take. A loaded recipe that names a style the prior lacks
still shows that style, so the user sees what the file says and why it is refused. A saved recipe is what the training queue's jobs take. Preview and
Inspect (``app.panels.prior_preview.RecipePreview``) run the recipe the widgets describe in the
background; their results leave through ``samples_ready`` and ``inspection_ready``.
"""
from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QSettings, Qt, Signal
from PySide6.QtWidgets import (QButtonGroup, QComboBox, QDoubleSpinBox, QFileDialog, QFormLayout, QHBoxLayout, QHeaderView,
                               QLabel, QLineEdit, QPlainTextEdit, QPushButton, QRadioButton, QSlider,
                               QTableWidget, QVBoxLayout, QWidget)

from app.panels.prior_preview import RecipePreview
from core.character.humanoid import BODY_GROUPS, humanoid
from core.errors import ConfigError, SMPError
from core.prior.recipe import CFG_RANGE, Recipe, check_recipe, masked, style, uncond

UNCOND = "(unconditional)"
PRESETS: dict[str, list[str]] = {
    "upper / lower": ["upper", "lower"],
    "arms / legs / spine": ["right_arm", "left_arm", "right_leg", "left_leg", "spine"],
}
PRIOR_KEY = "prior_editor/prior"


def prior_vocabulary(path: str | Path):
    """(styles, feature layout) of a prior checkpoint, from its header: what a recipe on it is checked against."""
    from core.diffusion.checkpoint import read_checkpoint
    from core.motion.features import FeatureLayout
    from core.paths import resolve_project_path

    header, _ = read_checkpoint(resolve_project_path(path))  # found as the trainer finds it, from any folder
    try:
        layout = FeatureLayout.from_dict(header["layout"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: the prior's feature layout is unreadable ({exc})") from None
    return list(header.get("styles", [])), layout


def _part(style_name: str, cfg: float) -> dict:
    return uncond() if style_name in ("", UNCOND) else style(style_name, round(float(cfg), 3))


class PriorEditorPanel(QWidget):
    error = Signal(str)
    recipe_saved = Signal(str)
    samples_ready = Signal(object, str)  # (list of Motion, description): Preview's samples
    inspection_ready = Signal(str, object)  # (label, inspection result): Inspect's curves

    def __init__(self, settings: QSettings | None = None, parent=None):
        super().__init__(parent)
        self.settings = settings
        self.spec = humanoid()
        self.styles: list[str] = []  # the style combos' items: the prior's styles, then any a loaded recipe names
        # What the prior path was last read as (its styles and layout, or why it could not be read): the
        # recipe is checked against it, so the status and Save agree with what a training job will accept.
        self._read_path: str | None = None
        self._vocab: list[str] = []
        self._layout = None
        self._prior_error = ""
        self.name_edit = QLineEdit()
        self.prior_edit = QLineEdit()
        self.prior_edit.setPlaceholderText("prior checkpoint (.safetensors or its folder)")
        browse = QPushButton("…")
        browse.setFixedWidth(28)
        prow = QHBoxLayout()
        prow.addWidget(self.prior_edit, 1)
        prow.addWidget(browse)

        self.mode_uncond = QRadioButton("Unconditional")
        self.mode_style = QRadioButton("Style")
        self.mode_masked = QRadioButton("Masked by body group")
        self.modes = QButtonGroup(self)
        for b in (self.mode_uncond, self.mode_style, self.mode_masked):
            self.modes.addButton(b)
        self.mode_style.setChecked(True)
        self.style_box = QComboBox()
        self.cfg_slider = QSlider(Qt.Orientation.Horizontal)
        self.cfg_slider.setRange(int(CFG_RANGE[0] * 10), int(CFG_RANGE[1] * 10))
        self.cfg_slider.setValue(10)
        self.cfg_label = QLabel("CFG 1.0")
        srow = QHBoxLayout()
        srow.addWidget(self.cfg_slider, 1)
        srow.addWidget(self.cfg_label)

        self.preset_box = QComboBox()
        self.preset_box.addItems(list(PRESETS))
        self.parts = QTableWidget(0, 3)
        self.parts.setHorizontalHeaderLabels(["Body group", "Style", "CFG"])
        hdr = self.parts.horizontalHeader()
        hdr.setSectionResizeMode(0, QHeaderView.ResizeMode.Stretch)
        hdr.setSectionResizeMode(1, QHeaderView.ResizeMode.Stretch)
        hdr.setSectionResizeMode(2, QHeaderView.ResizeMode.ResizeToContents)
        self.parts.verticalHeader().setVisible(False)
        self.rest_box = QComboBox()

        self.preview = QPlainTextEdit()
        self.preview.setReadOnly(True)
        self.status = QLabel()
        self.status.setWordWrap(True)
        load_b, save_b = QPushButton("Load…"), QPushButton("Save…")
        brow = QHBoxLayout()
        brow.addWidget(load_b)
        brow.addWidget(save_b)

        form = QFormLayout()
        form.addRow("Name", self.name_edit)
        form.addRow("Prior", prow)
        form.addRow(self.mode_uncond)
        form.addRow(self.mode_style)
        form.addRow("Style", self.style_box)
        form.addRow("Guidance", srow)
        form.addRow(self.mode_masked)
        form.addRow("Preset", self.preset_box)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.addLayout(form)
        lay.addWidget(self.parts, 1)
        self.add_part_button, self.remove_part_button = QPushButton("Add part"), QPushButton("Remove part")
        self.add_part_button.setToolTip("Another body group with its own style and weight (groups must not overlap)")
        self.remove_part_button.setToolTip("Remove the selected part (its channels go to the rest)")
        part_row = QHBoxLayout()
        part_row.addWidget(self.add_part_button)
        part_row.addWidget(self.remove_part_button)
        part_row.addStretch(1)
        lay.addLayout(part_row)
        rest = QFormLayout()
        rest.addRow("Rest (root, unclaimed)", self.rest_box)
        lay.addLayout(rest)
        lay.addWidget(QLabel("Recipe JSON"))
        lay.addWidget(self.preview, 1)
        lay.addLayout(brow)
        lay.addWidget(self.status)
        self.previewer = RecipePreview(self.checked_recipe, self.spec)
        self.previewer.samples_ready.connect(self.samples_ready)
        self.previewer.inspection_ready.connect(self.inspection_ready)
        lay.addWidget(self.previewer)

        browse.clicked.connect(self._choose_prior)
        self.prior_edit.editingFinished.connect(lambda: self.set_prior(self.prior_edit.text()))
        load_b.clicked.connect(self._choose_load)
        save_b.clicked.connect(self._choose_save)
        self.cfg_slider.valueChanged.connect(self._on_cfg)
        self.preset_box.currentTextChanged.connect(self.apply_preset)
        self.add_part_button.clicked.connect(self.add_part)
        self.remove_part_button.clicked.connect(self.remove_part)
        for w in (self.style_box, self.rest_box):
            w.currentIndexChanged.connect(self._changed)
        self.name_edit.textChanged.connect(self._changed)
        self.modes.buttonToggled.connect(lambda *_: self._changed())
        self._set_style_items([])
        self.apply_preset(self.preset_box.currentText())
        saved = settings.value(PRIOR_KEY, "") if settings is not None else ""
        if saved and Path(str(saved)).exists():
            self.set_prior(str(saved))
        self._changed()

    # --- prior and styles ---------------------------------------------------------------
    def set_prior(self, path: str) -> bool:
        """Read a prior's styles for the combos; False (and the reason in the status) if it is not a prior."""
        self.prior_edit.setText(path)
        ok = self._read_prior(path)
        if ok:
            self._set_style_items(self._vocab)
            if self.settings is not None:
                self.settings.setValue(PRIOR_KEY, path)
        elif path:
            self.error.emit(f"Cannot read the prior: {self._prior_error}")
        else:
            self._set_style_items([])
        self._changed()
        return ok

    def _read_prior(self, path: str) -> bool:
        self._read_path, self._vocab, self._layout, self._prior_error = path, [], None, ""
        if not path:
            return False
        try:
            self._vocab, self._layout = prior_vocabulary(path)
        except (SMPError, OSError) as exc:
            self._prior_error = str(exc)
            return False
        return True

    def _set_style_items(self, styles: list[str]) -> None:
        self.styles = list(styles)
        boxes = [self.style_box, self.rest_box] + [self.parts.cellWidget(r, 1) for r in range(self.parts.rowCount())]
        for box in boxes:
            cur = box.currentText()
            box.blockSignals(True)
            box.clear()
            box.addItems([UNCOND] + self.styles)
            if cur in self.styles:
                box.setCurrentText(cur)
            box.blockSignals(False)
        self.mode_style.setEnabled(bool(self.styles))
        if not self.styles and self.mode_style.isChecked():
            self.mode_uncond.setChecked(True)

    def _start_folder(self) -> str:
        """Where the file dialogs open: the current prior's folder, else the project's runs/priors."""
        from core.paths import resolve_project_path

        current = self.prior_edit.text().strip()
        if current and resolve_project_path(current).parent.is_dir():
            return str(resolve_project_path(current).parent)
        from core.paths import PROJECT_ROOT

        priors = PROJECT_ROOT / "runs" / "priors"
        return str(priors) if priors.is_dir() else ""

    def _choose_prior(self) -> None:
        p, _ = QFileDialog.getOpenFileName(self, "Choose a prior checkpoint", self._start_folder(),
                                           "Priors (*.safetensors)")
        if p:
            self.set_prior(p)

    # --- masked parts -------------------------------------------------------------------
    def apply_preset(self, name: str) -> None:
        self.set_parts([(g, UNCOND, 1.0) for g in PRESETS.get(name, [])])

    def set_parts(self, parts: list[tuple[str, str, float]]) -> None:
        self.parts.setRowCount(0)
        for group, st, cfg in parts:
            r = self.parts.rowCount()
            self.parts.insertRow(r)
            gbox = QComboBox()
            gbox.addItems(list(BODY_GROUPS))
            gbox.setCurrentText(group)
            sbox = QComboBox()
            sbox.addItems([UNCOND] + self.styles)
            sbox.setCurrentText(st if st in self.styles else UNCOND)
            wbox = QDoubleSpinBox()
            wbox.setRange(*CFG_RANGE)
            wbox.setSingleStep(0.1)
            wbox.setValue(cfg)
            for w, sig in ((gbox, gbox.currentIndexChanged), (sbox, sbox.currentIndexChanged),
                           (wbox, wbox.valueChanged)):
                sig.connect(self._changed)
            self.parts.setCellWidget(r, 0, gbox)
            self.parts.setCellWidget(r, 1, sbox)
            self.parts.setCellWidget(r, 2, wbox)
        self._changed()

    def add_part(self) -> None:
        """One more part: the first body group no part names yet (else the first group), unconditional."""
        rows = self.part_rows()
        used = {g for g, _, _ in rows}
        group = next((g for g in BODY_GROUPS if g not in used), next(iter(BODY_GROUPS)))
        self.set_parts(rows + [(group, UNCOND, 1.0)])

    def remove_part(self) -> None:
        """Remove the selected part (the last one when none is selected); its channels fall to the rest."""
        rows = self.part_rows()
        if len(rows) <= 1:  # a masked recipe needs a part: the last one stays
            return
        r = self.parts.currentRow()
        del rows[r if 0 <= r < len(rows) else -1]
        self.set_parts(rows)

    def part_rows(self) -> list[tuple[str, str, float]]:
        return [(self.parts.cellWidget(r, 0).currentText(), self.parts.cellWidget(r, 1).currentText(),
                 self.parts.cellWidget(r, 2).value()) for r in range(self.parts.rowCount())]

    # --- the recipe ---------------------------------------------------------------------
    def cfg_weight(self) -> float:
        return self.cfg_slider.value() / 10.0

    def _on_cfg(self, _v: int) -> None:
        self._changed()

    def root(self) -> dict:
        if self.mode_uncond.isChecked():
            return uncond()
        if self.mode_style.isChecked():
            return _part(self.style_box.currentText(), self.cfg_weight())
        parts = [([g], _part(s, w)) for g, s, w in self.part_rows()]
        return masked(parts, rest=_part(self.rest_box.currentText(), self.cfg_weight()))

    def recipe(self) -> Recipe:
        """The recipe the widgets describe, checked on its own; DataError says what is missing or wrong."""
        d = Recipe(prior=self.prior_edit.text().strip(), root=self.root(), name=self.name_edit.text().strip())
        return Recipe.from_dict(d.to_dict(), "<prior editor>")

    def checked_recipe(self) -> Recipe:
        """``recipe()`` checked against its prior as a training job checks it: the prior must be a prior
        and have the styles the recipe names, and the masks must not overlap (SMPError says which)."""
        r = self.recipe()
        if r.prior != self._read_path:  # typed, not yet confirmed with Enter
            self._read_prior(r.prior)
        if self._prior_error:
            raise ConfigError(f"cannot read the prior: {self._prior_error}")
        check_recipe(r.root, self._vocab, self._layout, self.spec)
        return r

    def set_recipe(self, r: Recipe) -> None:
        widgets = [self.name_edit, self.style_box, self.rest_box, self.cfg_slider, self.modes]
        for w in widgets:
            w.blockSignals(True)
        try:
            self.name_edit.setText(r.name)
            self.set_prior(r.prior)
            root = r.root
            if root["kind"] == "uncond":
                self.mode_uncond.setChecked(True)
            elif root["kind"] == "style":
                self.mode_style.setChecked(True)
                self._ensure_style(root["style"])
                self.style_box.setCurrentText(root["style"])
                self.cfg_slider.setValue(int(round(10 * float(root.get("cfg_weight", 1.0)))))
            else:
                self.mode_masked.setChecked(True)
                rows = []
                for q in root["parts"]:
                    sub = q["recipe"]
                    st = sub.get("style", UNCOND) if sub["kind"] == "style" else UNCOND
                    self._ensure_style(st)
                    for g in q["groups"]:
                        rows.append((g, st, float(sub.get("cfg_weight", 1.0))))
                rest = root.get("rest", uncond())
                rest_style = rest.get("style", UNCOND) if rest.get("kind") == "style" else UNCOND
                self._ensure_style(rest_style)
                self.rest_box.setCurrentText(rest_style)
                self.cfg_slider.setValue(int(round(10 * float(rest.get("cfg_weight", 1.0)))))  # Guidance is the rest's
                self.set_parts(rows)
        finally:
            for w in widgets:
                w.blockSignals(False)
        self._changed()

    def _ensure_style(self, name: str) -> None:
        if name and name != UNCOND and name not in self.styles:
            self._set_style_items(self.styles + [name])

    def _changed(self, *_args) -> None:
        masked_mode = self.mode_masked.isChecked()
        self.parts.setEnabled(masked_mode)
        self.preset_box.setEnabled(masked_mode)
        self.add_part_button.setEnabled(masked_mode)
        self.remove_part_button.setEnabled(masked_mode and self.parts.rowCount() > 1)
        self.rest_box.setEnabled(masked_mode)
        self.style_box.setEnabled(self.mode_style.isChecked())
        self.cfg_slider.setEnabled(not self.mode_uncond.isChecked())
        # In masked mode each part has its own weight in the table; the slider weights the rest's style.
        self.cfg_label.setText(f"CFG {self.cfg_weight():.1f}" + (" (rest)" if masked_mode else ""))
        if hasattr(self, "previewer"):  # not yet while the widgets are built
            self.previewer.recipe_changed()
        try:
            r = self.checked_recipe()
        except SMPError as exc:
            self.preview.setPlainText(Recipe(prior=self.prior_edit.text(), root=self.root(),
                                             name=self.name_edit.text()).to_json())
            self.status.setText("Choose a prior checkpoint to make a valid recipe"
                                if not self.prior_edit.text().strip() else f"Not valid yet: {exc}")
            return
        self.preview.setPlainText(r.to_json())
        self.status.setText(f"Recipe {r.content_hash()}")

    # --- files --------------------------------------------------------------------------
    def load(self, path: str | Path) -> bool:
        try:
            r = Recipe.load(path)
        except SMPError as exc:
            self.status.setText(str(exc))
            self.error.emit(str(exc))
            return False
        self.set_recipe(r)
        return True

    def save(self, path: str | Path) -> bool:
        try:
            self.checked_recipe().save(path)
        except SMPError as exc:
            self.status.setText(str(exc))
            self.error.emit(f"Recipe not saved: {exc}")
            return False
        self.status.setText(f"Saved {path}")
        self.recipe_saved.emit(str(path))
        return True

    def _choose_load(self) -> None:
        p, _ = QFileDialog.getOpenFileName(self, "Load a recipe", self._start_folder(), "Recipes (*.json)")
        if p:
            self.load(p)

    def _choose_save(self) -> None:
        p, _ = QFileDialog.getSaveFileName(self, "Save the recipe", self._start_folder(), "Recipes (*.json)")
        if p:
            self.save(p if p.endswith(".json") else p + ".json")
