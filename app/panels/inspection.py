"""The Plots dock's Inspection tab: SDS loss against noise level for clips and their perturbations.

Architecture: the tab is handed whole results of ``core.eval.inspect_prior.inspect`` (plain
numbers: a loss per diffusion timestep for the clip and each perturbation) with a label, and
keeps them in ``results`` in the order added; it draws all of them, one curve per
(clip, perturbation), so several clips, or one clip under several recipes, can be compared.
A perturbation keeps its colour across clips and each clip has its own dash pattern, so the
eye can compare either way; the clip's own windows ("real") are drawn thicker. The legend
names each colour once and each clip's dash once (a legend row per curve would cover the plot
with three clips). The y axis is
logarithmic as in the paper's Fig. 4 (the data stay the raw losses); thin vertical lines mark
the reward's ensemble timesteps. Adding a label again replaces its curves.
"""
from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QHBoxLayout, QLabel, QListWidget, QPushButton, QVBoxLayout, QWidget

from viewers.plots import colour

DASHES = (Qt.PenStyle.SolidLine, Qt.PenStyle.DashLine, Qt.PenStyle.DotLine, Qt.PenStyle.DashDotLine,
          Qt.PenStyle.DashDotDotLine)
REAL = "real"


class InspectionTab(QWidget):
    def __init__(self, parent=None):
        super().__init__(parent)
        self.results: dict[str, dict] = {}  # label -> inspect() result
        self._kinds: list[str] = []  # perturbation names in first-seen order: their colours
        self.plot = pg.PlotWidget()
        self.plot.setBackground("w")
        item = self.plot.getPlotItem()
        item.setTitle("SDS loss vs noise level (Prior editor ▸ Inspect clip)", color="#333", size="10pt")
        item.showGrid(x=True, y=True, alpha=0.25)
        item.setLabel("bottom", "diffusion timestep (noise level)")
        item.setLabel("left", "SDS loss (log scale)")
        item.setLogMode(x=False, y=True)
        self.legend = item.addLegend(offset=(-10, 10), labelTextColor="#333", brush=(255, 255, 255, 200))
        self.legend.setColumnCount(2)  # perturbations and clips in a dock a few hundred pixels tall
        self._items: dict[str, pg.PlotDataItem] = {}
        self._keys: list[pg.PlotDataItem] = []  # legend samples, not drawn on the plot

        self.list = QListWidget()
        self.list.setToolTip("Inspected clips, drawn together; the same perturbation has the same colour")
        self.clear_button = QPushButton("Clear")
        side = QVBoxLayout()
        side.setContentsMargins(0, 0, 0, 0)
        side.addWidget(QLabel("Inspected"))
        side.addWidget(self.list, 1)
        side.addWidget(self.clear_button)
        lay = QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addLayout(side)
        lay.addWidget(self.plot, 1)
        self.list.setMaximumWidth(240)
        self.clear_button.clicked.connect(self.clear)

    def add_result(self, label: str, result: dict) -> None:
        """Draw ``result`` (from ``inspect``) under ``label``, beside what is already shown."""
        if label not in self.results:
            self.list.addItem(label)
        self.results[label] = result
        for kind in result["curves"]:
            if kind not in self._kinds:
                self._kinds.append(kind)
        self._draw()

    def clear(self) -> None:
        self.results.clear()
        self._kinds.clear()
        self.list.clear()
        self._draw()

    def curve_name(self, label: str, kind: str) -> str:
        return f"{label}: {kind}"

    def curve_names(self) -> list[str]:
        return list(self._items)

    def curve_data(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(timesteps, losses) of a drawn curve as handed in: not log-transformed (zeros floored at 1e-12)."""
        c = self._items[name]
        return np.asarray(c.xData), np.asarray(c.yData)

    def _pen(self, kind: str, clip_index: int):
        return pg.mkPen(colour(self._kinds.index(kind)), width=3 if kind == REAL else 1.5,
                        style=DASHES[clip_index % len(DASHES)])

    def legend_labels(self) -> list[str]:
        return [label.text for _, label in self.legend.items]

    def _draw(self) -> None:
        for c in self._items.values():
            self.plot.removeItem(c)
        self._items.clear()
        self.legend.clear()
        item = self.plot.getPlotItem()
        for line in [i for i in item.items if isinstance(i, pg.InfiniteLine)]:
            item.removeItem(line)
        marks: set[int] = set()
        for k, (label, res) in enumerate(self.results.items()):
            marks |= set(res.get("ensemble_timesteps", ()))
            for kind, ys in res["curves"].items():
                # Losses are positive; a zero would break the log axis, so floor it for drawing only.
                y = np.maximum(np.asarray(ys, dtype=float), 1e-12)
                self._items[self.curve_name(label, kind)] = self.plot.plot(
                    np.asarray(res["timesteps"], dtype=float), y, pen=self._pen(kind, k))
        self._keys = [pg.PlotDataItem(pen=pg.mkPen(colour(i), width=3 if kind == REAL else 2))
                      for i, kind in enumerate(self._kinds)]
        self._keys += [pg.PlotDataItem(pen=pg.mkPen((90, 90, 90), width=1.5, style=DASHES[k % len(DASHES)]))
                       for k in range(len(self.results))]
        for key, text in zip(self._keys, self._kinds + list(self.results)):
            self.legend.addItem(key, text)
        for t in sorted(marks):
            item.addItem(pg.InfiniteLine(pos=t, angle=90, pen=pg.mkPen((170, 170, 170), width=1)))
