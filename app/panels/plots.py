"""Plots dock: live SDS losses and rewards of the env being viewed, and training curves of runs.

Architecture: the panel owns two tabs. "Live" is fed by whoever drives the viewer (the policy
player) through ``append_live`` with plain numbers. "Training" reads ``metrics.jsonl`` of the
run folders it is given (``add_run``) through ``core.jobs.run_dir.RunDir``, re-reading a file
only when it changed, so it follows a running job and shows a finished one the same way.
"Inspection" (``app.panels.inspection.InspectionTab``) shows the prior editor's SDS-vs-noise
curves, handed in whole through ``add_inspection``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

from PySide6.QtCore import Qt, QTimer
from PySide6.QtWidgets import (QComboBox, QHBoxLayout, QLabel, QListWidget, QListWidgetItem, QPushButton,
                               QSlider, QSplitter, QTabWidget, QVBoxLayout, QWidget, QFileDialog)

from app.panels.inspection import InspectionTab
from core.jobs.run_dir import RunDir
from viewers.plots import CurvesPlot, StreamPlot

PREFERRED_METRICS = ("reward_total_mean", "reward_task_mean", "reward_prior_mean", "mean_return",
                     "episode_length", "sds_loss_normalized", "return_mean", "kl", "clip_frac")
REFRESH_MS = 2000


class PlotsPanel(QWidget):
    def __init__(self, parent=None):
        super().__init__(parent)
        self.tabs = QTabWidget()
        lay = QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        lay.addWidget(self.tabs)

        # --- live ----------------------------------------------------------------------
        live = QWidget()
        ll = QHBoxLayout(live)
        ll.setContentsMargins(0, 0, 0, 0)
        self.loss_plot = StreamPlot("SDS loss per noise level", y_label="loss")
        self.reward_plot = StreamPlot("Rewards", y_label="reward", dashed=("total",))
        ll.addWidget(self.loss_plot)
        ll.addWidget(self.reward_plot)
        self.tabs.addTab(live, "Live")
        self._levels: list[str] = []

        # --- training curves ----------------------------------------------------------
        train = QWidget()
        tl = QHBoxLayout(train)
        tl.setContentsMargins(0, 0, 0, 0)
        side = QWidget()
        sl = QVBoxLayout(side)
        sl.setContentsMargins(0, 0, 0, 0)
        self.run_list = QListWidget()
        self.run_list.setToolTip("Checked runs are drawn; runs are compared on one plot")
        self.metric_box = QComboBox()
        self.smooth_slider = QSlider(Qt.Orientation.Horizontal)
        self.smooth_slider.setRange(0, 99)
        self.smooth_slider.setValue(60)
        self.smooth_label = QLabel()
        add = QPushButton("Add run…")
        remove = QPushButton("Remove")
        buttons = QHBoxLayout()
        buttons.addWidget(add)
        buttons.addWidget(remove)
        sl.addWidget(QLabel("Runs"))
        sl.addWidget(self.run_list, 1)
        sl.addLayout(buttons)
        sl.addWidget(QLabel("Metric"))
        sl.addWidget(self.metric_box)
        sl.addWidget(self.smooth_label)
        sl.addWidget(self.smooth_slider)
        self.curves = CurvesPlot("Training")
        split = QSplitter()
        split.addWidget(side)
        split.addWidget(self.curves)
        split.setStretchFactor(1, 1)
        split.setSizes([220, 600])
        tl.addWidget(split)
        self.tabs.addTab(train, "Training")

        # --- prior inspection ---------------------------------------------------------
        self.inspection = InspectionTab()
        self.tabs.addTab(self.inspection, "Inspection")

        self._cache: dict[str, tuple[float, list[dict]]] = {}
        add.clicked.connect(self._choose_run)
        remove.clicked.connect(self._remove_selected)
        self.run_list.itemChanged.connect(lambda *_: self.refresh())
        self.metric_box.currentTextChanged.connect(lambda *_: self._draw())
        self.smooth_slider.valueChanged.connect(self._on_smoothing)
        self._on_smoothing(self.smooth_slider.value())
        self.timer = QTimer(self)
        self.timer.setInterval(REFRESH_MS)
        self.timer.timeout.connect(self.refresh)
        self.timer.start()

    # --- live ------------------------------------------------------------------------------
    def set_noise_levels(self, timesteps: Sequence[int]) -> None:
        """Name the loss curves after the ensemble's diffusion timesteps; clears the live plots."""
        self._levels = [f"L(t={t})" for t in timesteps]
        self.clear_live()

    def clear_live(self) -> None:
        self.loss_plot.clear_samples()
        self.reward_plot.clear_samples()

    def append_live(self, losses: Sequence[float] | None, r_smp: float | None, r_task: float | None,
                    total: float | None, step: float | None = None) -> None:
        """One step of the viewed env: per-level SDS losses, r_smp, r_task and the total reward."""
        if losses is not None:
            names = self._levels if len(self._levels) == len(losses) else [f"L{k}" for k in range(len(losses))]
            self.loss_plot.append(step, **{n: float(v) for n, v in zip(names, losses)})
        self.reward_plot.append(step, r_smp=r_smp, r_task=r_task, total=total)

    # --- prior inspection -----------------------------------------------------------------
    def add_inspection(self, label: str, result: dict) -> None:
        """Draw an inspection result (``core.eval.inspect_prior.inspect``) beside earlier ones and show the tab."""
        self.inspection.add_result(label, result)
        self.tabs.setCurrentWidget(self.inspection)

    # --- training curves ------------------------------------------------------------------
    def add_run(self, path: str | Path, checked: bool = True) -> None:
        path = str(Path(path))
        for i in range(self.run_list.count()):
            if self.run_list.item(i).data(Qt.ItemDataRole.UserRole) == path:
                self.run_list.item(i).setCheckState(Qt.CheckState.Checked if checked else Qt.CheckState.Unchecked)
                return
        item = QListWidgetItem(Path(path).name)
        item.setData(Qt.ItemDataRole.UserRole, path)
        item.setToolTip(path)
        item.setFlags(item.flags() | Qt.ItemFlag.ItemIsUserCheckable)
        self.run_list.blockSignals(True)
        item.setCheckState(Qt.CheckState.Checked if checked else Qt.CheckState.Unchecked)
        self.run_list.addItem(item)
        self.run_list.blockSignals(False)
        self.refresh()
        self.tabs.setCurrentIndex(1)

    def runs(self) -> list[str]:
        return [self.run_list.item(i).data(Qt.ItemDataRole.UserRole) for i in range(self.run_list.count())]

    def checked_runs(self) -> list[str]:
        return [self.run_list.item(i).data(Qt.ItemDataRole.UserRole) for i in range(self.run_list.count())
                if self.run_list.item(i).checkState() == Qt.CheckState.Checked]

    def _choose_run(self) -> None:
        d = QFileDialog.getExistingDirectory(self, "Add a run folder")
        if d:
            self.add_run(d)

    def _remove_selected(self) -> None:
        for item in self.run_list.selectedItems():
            self.run_list.takeItem(self.run_list.row(item))
        self.refresh()

    def _on_smoothing(self, v: int) -> None:
        self.smooth_label.setText(f"Smoothing {v / 100:.2f}")
        self.curves.set_smoothing(v / 100)

    def _rows(self, run: str) -> list[dict]:
        rd = RunDir(run)
        try:
            mtime = rd.metrics_file.stat().st_mtime
        except OSError:
            return []
        cached = self._cache.get(run)
        if cached is None or cached[0] != mtime:
            cached = (mtime, rd.metrics())
            self._cache[run] = cached
        return cached[1]

    def refresh(self) -> None:
        """Re-read changed metrics files and update the metric list and the plot."""
        keys: set[str] = set()
        for run in self.checked_runs():
            for row in self._rows(run)[-5:]:
                keys |= {k for k, v in row.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
        keys.discard("iteration")
        ordered = [k for k in PREFERRED_METRICS if k in keys] + sorted(keys - set(PREFERRED_METRICS))
        current = self.metric_box.currentText()
        if ordered != [self.metric_box.itemText(i) for i in range(self.metric_box.count())]:
            self.metric_box.blockSignals(True)
            self.metric_box.clear()
            self.metric_box.addItems(ordered)
            if current in ordered:
                self.metric_box.setCurrentText(current)
            self.metric_box.blockSignals(False)
        self._draw()

    def _draw(self) -> None:
        metric = self.metric_box.currentText()
        curves = {}
        if metric:
            for run in self.checked_runs():
                rows = [r for r in self._rows(run) if "iteration" in r]
                curves[Path(run).name] = ([r["iteration"] for r in rows],
                                          [r.get(metric) if r.get(metric) is not None else float("nan") for r in rows])
        if metric:
            title = metric
        elif self.run_list.count():  # runs are listed, none has written a metrics line yet
            title = "Training (no metrics yet: the first line comes after the first iteration)"
        else:
            title = "Training (add a run folder)"
        self.curves.set_title(title)
        self.curves.set_curves(curves)
