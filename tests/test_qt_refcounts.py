"""The Qt binding must not leak references to None/True: PySide6 6.12.0 dropped one per signal
emit and per Python slot or override call, and Python 3.11 aborts (``none_dealloc``) once the
count runs out, a minute or two into playback. This pins the behaviour, not the version."""
from __future__ import annotations

import sys

from PySide6.QtCore import QObject, QTimer, Signal
from PySide6.QtGui import QPainter
from PySide6.QtWidgets import QWidget


class _Emitter(QObject):
    fired = Signal(float)


class _Painted(QWidget):
    def paintEvent(self, event):  # a Python override Qt calls back into
        QPainter(self).end()


def test_signals_slots_and_overrides_keep_none_and_true_alive(qtbot):
    e = _Emitter()
    got = []
    e.fired.connect(got.append)
    w = _Painted()
    qtbot.addWidget(w)
    w.resize(64, 64)
    w.show()
    qtbot.waitExposed(w)
    ticks = []
    t = QTimer()
    t.setInterval(0)
    t.timeout.connect(lambda: ticks.append(1))
    none0, true0 = sys.getrefcount(None), sys.getrefcount(True)
    for _ in range(2000):
        e.fired.emit(1.0)
    for _ in range(200):
        w.repaint()
    t.start()
    qtbot.waitUntil(lambda: len(ticks) >= 200, timeout=10000)
    t.stop()
    assert len(got) == 2000
    # A healthy binding leaves both counts where they were (a few either way from unrelated code);
    # 6.12.0 loses about one None per call here, thousands in all.
    assert sys.getrefcount(None) - none0 > -200, sys.getrefcount(None) - none0
    assert sys.getrefcount(True) - true0 > -200, sys.getrefcount(True) - true0
