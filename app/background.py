"""One piece of work at a time off the GUI thread, its outcome delivered on the GUI thread.

Architecture: ``BackgroundWork`` owns a private one-thread ``QThreadPool``. ``start(label, fn)``
runs ``fn()`` there and refuses (returns False) while earlier work is still running, so a
second click cannot pile work onto a 2-core machine or race the first. The worker thread
only ever emits on a private relay; the relay is connected to a slot of ``BackgroundWork``,
which lives on the GUI thread, so Qt queues the call and the public signals ``done``,
``failed`` and ``busy_changed`` are always emitted on the GUI thread: listeners may touch
widgets, whatever kind of callable they connect. An exception in ``fn`` becomes ``failed``
with a one-line reason (an ``SMPError``'s message as is), never a traceback in the GUI.
Deleting the object waits for running work (the pool's destructor), so no thread outlives it.
"""
from __future__ import annotations

from typing import Any, Callable

from PySide6.QtCore import QObject, QThreadPool, Signal, Slot

from core.errors import SMPError


class _Relay(QObject):
    finished = Signal(object, object)  # (result, error text or None), emitted on the worker thread


def describe_error(exc: BaseException) -> str:
    """What a user reads: the project's own errors say what to do; others name their type."""
    if isinstance(exc, SMPError):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


class BackgroundWork(QObject):
    done = Signal(str, object)  # (label, result)
    failed = Signal(str, str)  # (label, reason)
    busy_changed = Signal(bool)

    def __init__(self, parent: QObject | None = None):
        super().__init__(parent)
        self.pool = QThreadPool(self)
        self.pool.setMaxThreadCount(1)
        self._relay = _Relay(self)
        self._relay.finished.connect(self._deliver)
        self.label: str | None = None  # what is running, None when idle

    @property
    def busy(self) -> bool:
        return self.label is not None

    def start(self, label: str, fn: Callable[[], Any]) -> bool:
        """Run ``fn()`` in the background; False (nothing started) while other work runs."""
        if self.busy:
            return False
        self.label = label
        relay = self._relay

        def run() -> None:
            try:
                result, error = fn(), None
            except Exception as exc:  # reported to the user as a message; the studio keeps running
                result, error = None, describe_error(exc)
            try:
                relay.finished.emit(result, error)
            except RuntimeError:  # the owner was deleted meanwhile: nobody is waiting for the result
                pass

        self.busy_changed.emit(True)
        self.pool.start(run)
        return True

    def wait(self, ms: int = -1) -> bool:
        """Block until the running work has finished (tests, closing); its signals follow in the event loop."""
        return self.pool.waitForDone(ms)

    @Slot(object, object)
    def _deliver(self, result: Any, error: str | None) -> None:
        label, self.label = self.label or "", None
        self.busy_changed.emit(False)
        if error is None:
            self.done.emit(label, result)
        else:
            self.failed.emit(label, error)
