"""The dialog that describes a training job or a sweep (styles x seeds) for the queue."""
from __future__ import annotations

from PySide6.QtWidgets import (QCheckBox, QComboBox, QDialog, QDialogButtonBox, QDoubleSpinBox, QFileDialog,
                               QFormLayout, QHBoxLayout, QLineEdit, QPlainTextEdit, QPushButton, QSpinBox,
                               QWidget)

from core.errors import ConfigError, SMPError
from core.jobs.experiments import describe_settings, list_experiments, spec_from_experiment
from core.jobs.queue import JobSpec
from core.tasks.registry import task_names


def parse_seeds(text: str) -> list[int]:
    """Non-negative seeds: "0,1,2", "0-4" (inclusive) or a mix: "0-2, 7"; a range must count up."""
    seeds: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            lo, hi = (int(v) for v in part.split("-", 1)) if "-" in part else (int(part), int(part))
        except ValueError:
            raise ConfigError(f"seeds: {part!r} is not a number or a range like 0-4") from None
        if hi < lo:
            raise ConfigError(f"seeds: the range {part!r} counts down; write it low to high, like {hi}-{lo}")
        seeds += list(range(lo, hi + 1))
    return seeds


def _path_row(edit: QLineEdit, title: str, pattern: str) -> QWidget:
    w = QWidget()
    row = QHBoxLayout(w)
    row.setContentsMargins(0, 0, 0, 0)
    row.addWidget(edit, 1)
    browse = QPushButton("…")
    browse.setFixedWidth(28)
    row.addWidget(browse)

    def choose():
        path, _ = QFileDialog.getOpenFileName(w, title, "", pattern)
        if path:
            edit.setText(path)

    browse.clicked.connect(choose)
    return w


class JobDialog(QDialog):
    def __init__(self, parent=None, base: JobSpec | None = None, runners: tuple[str, ...] = ("local",)):
        """``runners``: where jobs may run ("local", and "ray" when the studio has a Ray cluster)."""
        super().__init__(parent)
        self.setWindowTitle("Queue training")
        base = base or JobSpec()
        # What the fields below do not show: an experiment's other settings (its PPO table, the task's
        # settings, ...), kept as the job's extra so the queued job trains what the experiment does.
        self._extra = dict(base.extra)
        self._title = base.title
        self.experiment = QComboBox()
        self.experiment.addItem("none: the fields below, trainer defaults for the rest", "")
        for path in list_experiments():
            self.experiment.addItem(path.stem, str(path))
        self.experiment.setToolTip("start from an experiment config (resources/experiments): it fills the fields "
                                   "below and carries its other settings (PPO, task settings) into the job")
        # Read-only text that scrolls: an experiment's description and settings run to many lines.
        self.experiment_note = QPlainTextEdit()
        self.experiment_note.setReadOnly(True)
        self.experiment_note.setFixedHeight(7 * self.fontMetrics().lineSpacing())
        self.experiment_note.setPlaceholderText("the experiment's description and its other settings")
        self._note(describe_settings(self._extra) if self._extra else "")
        self.task = QComboBox()
        self.task.addItems(task_names())
        self.recipe = QLineEdit()
        self.recipe.setPlaceholderText("recipe JSON (prior + styles); empty: task reward only")
        self.prior = QLineEdit()
        self.prior.setPlaceholderText("or a prior checkpoint")
        self.w_prior = QDoubleSpinBox()
        self.w_task = QDoubleSpinBox()
        for box in (self.w_prior, self.w_task):
            box.setDecimals(3)
            box.setRange(0.0, 10.0)
            box.setSingleStep(0.1)
        self.envs = QSpinBox()
        self.envs.setRange(1, 8192)
        self.iterations = QSpinBox()
        self.iterations.setRange(1, 10_000_000)
        self.seed = QSpinBox()
        self.seed.setRange(0, 2**31 - 1)
        self.threads = QSpinBox()
        self.threads.setRange(1, 256)
        self.runner = QComboBox()
        self.runner.addItems(list(dict.fromkeys(("local", *runners))))
        self.runner.setCurrentText(base.runner)
        self.runner.setToolTip("local: a worker process on this machine; ray: a Ray cluster (start with --ray ADDRESS)")
        self.cpus = QDoubleSpinBox()
        self.cpus.setRange(0.0, 256.0)
        self.cpus.setValue(base.cpus)
        self.cpus.setSpecialValueText("= torch threads")
        self.cpus.setToolTip("CPUs Ray reserves for the job (0: as many as torch threads)")
        self.gpus = QDoubleSpinBox()
        self.gpus.setRange(0.0, 16.0)
        self.gpus.setSingleStep(0.25)
        self.gpus.setValue(base.gpus)
        self.gpus.setToolTip("GPUs Ray reserves for the job (fractions share a GPU)")
        self.runner.currentTextChanged.connect(self._runner_changed)
        self._runner_changed(self.runner.currentText())
        self.sweep = QCheckBox("Sweep styles × seeds")
        self.styles = QLineEdit()
        self.styles.setPlaceholderText("style, or comma-separated styles for a sweep")
        self.seeds = QLineEdit("0-2")
        self.seeds.setEnabled(False)
        self.sweep.toggled.connect(self.seeds.setEnabled)
        self.sweep.toggled.connect(lambda on: self.seed.setEnabled(not on))

        form = QFormLayout(self)
        form.addRow("Experiment", self.experiment)
        form.addRow(self.experiment_note)
        form.addRow("Task", self.task)
        form.addRow("Recipe", _path_row(self.recipe, "Choose a recipe", "Recipes (*.json)"))
        form.addRow("Prior", _path_row(self.prior, "Choose a prior checkpoint", "Priors (*.safetensors)"))
        form.addRow("Style(s)", self.styles)
        form.addRow("w_prior", self.w_prior)
        form.addRow("w_task", self.w_task)
        form.addRow("Envs", self.envs)
        form.addRow("Iterations", self.iterations)
        form.addRow("Seed", self.seed)
        form.addRow("Torch threads", self.threads)
        form.addRow("Runner", self.runner)
        form.addRow("Ray CPUs", self.cpus)
        form.addRow("Ray GPUs", self.gpus)
        form.addRow(self.sweep)
        form.addRow("Seeds", self.seeds)
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Ok | QDialogButtonBox.StandardButton.Cancel)
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        form.addRow(buttons)
        self._show(base)
        self.experiment.currentIndexChanged.connect(self._experiment_changed)

    def _show(self, spec: JobSpec) -> None:
        """The fields set from a job (the one the dialog starts from, or an experiment's)."""
        self.task.setCurrentText(spec.task)
        self.recipe.setText(spec.recipe)
        self.prior.setText(spec.prior)
        self.styles.setText(spec.style)
        self.w_prior.setValue(spec.w_prior)
        self.w_task.setValue(spec.w_task)
        self.envs.setValue(spec.num_envs)
        self.iterations.setValue(spec.iterations)
        self.seed.setValue(spec.seed)
        self.threads.setValue(spec.torch_threads)

    def _experiment_changed(self, index: int) -> None:
        path = self.experiment.itemData(index)
        if not path:
            self._extra, self._title = {}, ""
            self._note("")
            return
        try:
            spec = spec_from_experiment(path)
        except SMPError as exc:  # a broken file: say so, and keep the fields as they were
            self._extra, self._title = {}, ""
            self._note(f"Not used: {exc}", error=True)
            self.experiment.blockSignals(True)
            self.experiment.setCurrentIndex(0)
            self.experiment.blockSignals(False)
            return
        self._extra, self._title = dict(spec.extra), spec.title
        self._show(spec)
        self._note(describe_settings(self._extra))

    def accept(self) -> None:
        """Closes only on a job its worker will take: a refusal (a bad seed list, a setting the task does
        not have, GSI without the SMP prior) is shown in the note and the dialog stays open."""
        from core.jobs.worker import check_job

        try:
            axes = self.sweep_axes()
            check_job(self.job_spec(resolved=True), axes[0] if axes else None)
        except SMPError as exc:
            self._note(f"Not queued: {exc}", error=True)
            return
        super().accept()

    def _note(self, text: str, error: bool = False) -> None:
        self.experiment_note.setPlainText(text)
        self.experiment_note.setStyleSheet("QPlainTextEdit { color: #c0392b; }" if error else "")

    def base_spec(self) -> JobSpec:
        styles = [s.strip() for s in self.styles.text().split(",") if s.strip()]
        return JobSpec(task=self.task.currentText(), recipe=self.recipe.text().strip(),
                       prior=self.prior.text().strip(), style=styles[0] if len(styles) == 1 else "",
                       w_prior=self.w_prior.value(), w_task=self.w_task.value(), num_envs=self.envs.value(),
                       iterations=self.iterations.value(), seed=self.seed.value(),
                       torch_threads=self.threads.value(), runner=self.runner.currentText(),
                       cpus=self.cpus.value(), gpus=self.gpus.value(), extra=dict(self._extra), title=self._title)

    def job_spec(self, resolved: bool = False) -> JobSpec:
        """``base_spec`` with its prior and recipe paths as meant from the studio's folder: absolute
        (``resolved``, for checking here), else as the worker, which runs in the project, finds them."""
        from dataclasses import replace

        from core.paths import for_the_worker, path_as_meant

        spec = self.base_spec()
        fix = {f: path_as_meant(getattr(spec, f)) for f in ("prior", "recipe") if getattr(spec, f)}
        if not resolved:
            fix = {f: for_the_worker(v) for f, v in fix.items()}
        return replace(spec, **fix)

    def _runner_changed(self, runner: str) -> None:
        self.cpus.setEnabled(runner == "ray")
        self.gpus.setEnabled(runner == "ray")

    def sweep_axes(self) -> tuple[list[str], list[int]] | None:
        """(styles, seeds) when sweeping, else None. ConfigError for bad seeds."""
        if not self.sweep.isChecked():
            return None
        styles = [s.strip() for s in self.styles.text().split(",") if s.strip()]
        return styles, parse_seeds(self.seeds.text())
