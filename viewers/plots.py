"""Plot widgets (pyqtgraph): a streaming plot of live samples and a plot of training curves.

Architecture: both widgets are handed plain numbers and arrays and own only what drawing needs.
``StreamPlot`` keeps a fixed-size ring buffer per named series (snapshots: old samples fall
off the end) and redraws at most every ``redraw_ms``. Redrawing is GUI-thread time: a scrolling
plot cost 10-30 ms a redraw on this machine, mostly pyqtgraph re-painting its axis labels, so the
x range moves in half-window jumps and the y range changes only when the samples leave it or
fill less than half of it (the axes change only then), the axes are cached as pixmaps,
live plots redraw 5 times a second, and plots fed together take turns (about 1-2 ms a redraw); ``CurvesPlot`` is handed whole curves
(one per run) and draws them smoothed, with the raw curve faint behind. Neither knows where
the numbers come from (a policy being played, ``metrics.jsonl`` of a run).
"""
from __future__ import annotations

import math
import time
from typing import Iterable, Mapping, Sequence

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QGraphicsItem

PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))


def colour(i: int) -> tuple[int, int, int]:
    return PALETTE[i % len(PALETTE)]


def ema(y: Sequence[float], weight: float) -> np.ndarray:
    """TensorBoard-style exponential smoothing (``weight`` in [0, 1), 0 = none); NaNs are skipped."""
    y = np.asarray(y, dtype=float)
    if weight <= 0 or len(y) == 0:
        return y.copy()
    out = np.empty_like(y)
    last, n = 0.0, 0
    for i, v in enumerate(y):
        if not math.isfinite(v):
            out[i] = np.nan
            continue
        last = last * weight + (1 - weight) * v
        n += 1
        out[i] = last / (1 - weight ** n)  # debiased, so the start is not pulled to 0
    return out


class RingBuffer:
    """The last ``capacity`` samples of named series, sharing one x axis."""

    def __init__(self, capacity: int = 600):
        self.capacity = int(capacity)
        self.x = np.full(self.capacity, np.nan)
        self.series: dict[str, np.ndarray] = {}
        self.count = 0

    def append(self, x: float, values: Mapping[str, float]) -> None:
        i = self.count % self.capacity
        self.x[i] = x
        for k in values:
            if k not in self.series:
                self.series[k] = np.full(self.capacity, np.nan)
        for k, arr in self.series.items():
            v = values.get(k)
            arr[i] = np.nan if v is None else float(v)
        self.count += 1

    def __len__(self) -> int:
        return min(self.count, self.capacity)

    def _order(self) -> np.ndarray:
        n = len(self)
        start = self.count % self.capacity if self.count > self.capacity else 0
        return (np.arange(n) + start) % self.capacity

    def get(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        idx = self._order()
        return self.x[idx], self.series[name][idx]

    def clear(self) -> None:
        self.x[:] = np.nan
        self.series.clear()
        self.count = 0


class StreamPlot(pg.PlotWidget):
    """Live samples of a few named series (one curve each) over the last ``capacity`` steps."""

    _made = 0  # instances so far: each starts its redraw clock half a period after the one before

    def __init__(self, title: str = "", capacity: int = 600, y_label: str = "", redraw_ms: float = 200.0,
                 dashed: tuple[str, ...] = (), parent=None):
        """``dashed``: series drawn dashed, so a series they coincide with still shows beneath them (the
        total reward equals r_smp when the task's weight is 0)."""
        super().__init__(parent=parent)
        self.setBackground("w")
        self.buffer = RingBuffer(capacity)
        self.redraw_ms = redraw_ms
        self.dashed = tuple(dashed)
        self._curves: dict[str, pg.PlotDataItem] = {}
        # Two plots fed by the same sample would otherwise redraw in the same pass of the event loop,
        # and their repaints would add up into one longer stall.
        self._last_draw = time.monotonic() * 1000 - (StreamPlot._made % 2) * 0.5 * redraw_ms
        StreamPlot._made += 1
        self._step = 0
        item = self.getPlotItem()
        item.setTitle(title, color="#333", size="10pt")
        item.showGrid(x=True, y=True, alpha=0.25)
        item.setLabel("bottom", "step")
        if y_label:
            item.setLabel("left", y_label)
        self.legend = item.addLegend(offset=(-10, 10), labelTextColor="#333")
        for side in ("left", "bottom"):  # repainted from a pixmap until their ticks change
            item.getAxis(side).setCacheMode(QGraphicsItem.CacheMode.DeviceCoordinateCache)
            item.getAxis(side).enableAutoSIPrefix(False)  # a reward of 0.6 reads 0.6, not "600 (x0.001)"
        item.enableAutoRange(x=False, y=False)
        self._x0: float | None = None  # left end of the shown x window (capacity steps wide)
        self._y: tuple[float, float] | None = None  # the shown y range
        item.setXRange(0, self.buffer.capacity, padding=0)

    def append(self, step: float | None = None, **values: float | None) -> None:
        """Add one sample per named series (missing or None: a gap); ``step`` defaults to a counter."""
        self._step = self._step + 1 if step is None else step
        self.buffer.append(self._step, values)
        now = time.monotonic() * 1000
        if now - self._last_draw >= self.redraw_ms:
            self.redraw()

    def redraw(self) -> None:
        self._last_draw = time.monotonic() * 1000
        for i, name in enumerate(self.buffer.series):
            curve = self._curves.get(name)
            if curve is None:
                dash = Qt.PenStyle.DashLine if name in self.dashed else Qt.PenStyle.SolidLine
                curve = self.plot([], [], name=name, pen=pg.mkPen(colour(len(self._curves)), width=2, style=dash))
                self._curves[name] = curve
            x, y = self.buffer.get(name)
            curve.setData(x, y, connect="finite")
        self._page_x()
        self._fit_y()

    def _fit_y(self) -> None:
        """Show all samples, changing the y range only when they leave it or use less than half of it."""
        finite = [v[np.isfinite(v)] for v in self.buffer.series.values()]
        finite = [v for v in finite if len(v)]
        if not finite:
            return
        lo, hi = min(float(v.min()) for v in finite), max(float(v.max()) for v in finite)
        span = max(hi - lo, 1e-6 * max(1.0, abs(hi)), 1e-9)
        y = self._y
        if y is None or lo < y[0] or hi > y[1] or span < 0.5 * (y[1] - y[0]):
            self._y = (lo - 0.1 * span, hi + 0.1 * span)
            self.getPlotItem().setYRange(*self._y, padding=0)

    def _page_x(self) -> None:
        """Keep the newest sample in view, moving the window by half its width when it runs out."""
        n = len(self.buffer)
        if not n:
            return
        xs = self.buffer.x[self.buffer._order()]
        first, last, width = float(np.nanmin(xs)), float(np.nanmax(xs)), float(self.buffer.capacity)
        x0 = self._x0
        if x0 is None or last < x0:  # the first samples (or a counter that started over)
            x0 = first
        elif last > x0 + width:  # ran past the right end: jump so the newest sample is mid-window
            x0 = last - 0.5 * width
        if x0 != self._x0:
            self._x0 = x0
            self.getPlotItem().setXRange(x0, x0 + width, padding=0)

    def clear_samples(self) -> None:
        self.buffer.clear()
        for c in self._curves.values():
            self.removeItem(c)
        self.legend.clear()
        self._curves.clear()
        self._step = 0
        self._x0 = self._y = None
        self.getPlotItem().setXRange(0, self.buffer.capacity, padding=0)

    def curve_names(self) -> list[str]:
        return list(self._curves)


class CurvesPlot(pg.PlotWidget):
    """Whole curves (e.g. one training metric of several runs), smoothed, raw curve faint behind."""

    def __init__(self, title: str = "", x_label: str = "iteration", parent=None):
        super().__init__(parent=parent)
        self.setBackground("w")
        item = self.getPlotItem()
        item.setTitle(title, color="#333", size="10pt")
        item.showGrid(x=True, y=True, alpha=0.25)
        item.setLabel("bottom", x_label)
        self.legend = item.addLegend(offset=(-10, 10), labelTextColor="#333")
        self.smoothing = 0.6
        self._series: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def set_title(self, title: str) -> None:
        self.getPlotItem().setTitle(title, color="#333", size="10pt")

    def set_smoothing(self, weight: float) -> None:
        self.smoothing = float(min(max(weight, 0.0), 0.99))
        self._draw()

    def set_curves(self, curves: Mapping[str, tuple[Iterable[float], Iterable[float]]]) -> None:
        """Replace all curves: ``{name: (x, y)}``."""
        self._series = {k: (np.asarray(list(x), float), np.asarray(list(y), float)) for k, (x, y) in curves.items()}
        self._draw()

    def curve_names(self) -> list[str]:
        return list(self._series)

    def smoothed(self, name: str) -> np.ndarray:
        return ema(self._series[name][1], self.smoothing)

    def _draw(self) -> None:
        self.clear()
        self.legend.clear()
        for i, (name, (x, y)) in enumerate(self._series.items()):
            c = colour(i)
            if self.smoothing > 0:
                self.plot(x, y, pen=pg.mkPen((*c, 60), width=1), connect="finite")
            self.plot(x, ema(y, self.smoothing), pen=pg.mkPen(c, width=2), name=name, connect="finite")
