"""Loading policy checkpoints for the studio: one to play, or two to compare side by side.

Architecture: ``CheckpointLoading`` belongs to the ``StudioWindow``. A click in the browser loads
on its ``BackgroundWork`` (``load``, ``load_comparison``): a checkpoint's env, the reward's prior
and the first episode's start state take seconds on a busy machine (1.9 s for the demo, 2 s more
for torch's first import), which on the GUI thread froze the window. One load runs at a time; a
second click while it runs is refused with a note. When the players are loaded they go to the
window (``window.play_player``, ``window.compare_players``), or are closed if the window has closed
or a clip was chosen after the click (``clip_chosen``: the later choice wins). ``play_now`` and
``compare_now`` load on the calling thread, for scripts and tests that wait. A checkpoint that
cannot be loaded is a message in the window, never an exception out of the studio.
"""
from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QObject, Qt

from app.background import BackgroundWork
from core.errors import SMPError


class CheckpointLoading(QObject):
    def __init__(self, window) -> None:
        super().__init__(window)
        self.window = window
        self.work = BackgroundWork(self)
        self.work.done.connect(self._loaded)
        self.work.failed.connect(self._failed)
        # ("play", path) or ("compare", a, b) while the work runs; ("superseded", path) once a clip
        # was chosen after the click, so the loaded checkpoint is closed instead of played
        self._loading: tuple | None = None

    def load(self, path: str) -> bool:
        """Load a checkpoint off the GUI thread and play it once loaded. False, with a note, while
        another load is running."""
        from app.policy_player import PolicyPlayer

        return self._start(("play", path), lambda: PolicyPlayer(path))

    def load_comparison(self, path_a: str, path_b: str) -> bool:
        """``compare_now`` with the loading off the GUI thread."""
        return self._start(("compare", path_a, path_b), lambda: load_players(path_a, path_b))

    def clip_chosen(self) -> None:
        """A clip was chosen to play: a checkpoint still loading to play will not replace it."""
        if self._loading is not None and self._loading[0] == "play":
            self._loading = ("superseded",) + self._loading[1:]

    def play_now(self, path: str) -> bool:
        """Load a checkpoint now (the caller waits) and play it; False (and a message) if it cannot be loaded."""
        from app.policy_player import PolicyPlayer

        w = self.window
        w.setCursor(Qt.CursorShape.WaitCursor)
        try:
            player = PolicyPlayer(path)
        except Exception as exc:  # a bad or foreign checkpoint must not take the studio down
            w.show_error(f"Cannot play {Path(path).name}: {type(exc).__name__}: {exc}")
            return False
        finally:
            w.unsetCursor()
        w.play_player(path, player)
        return True

    def compare_now(self, path_a: str, path_b: str) -> bool:
        """Load two checkpoints now (the caller waits) and play them side by side from the same initial
        state; False (and a message) on failure."""
        w = self.window
        w.setCursor(Qt.CursorShape.WaitCursor)
        try:
            players = load_players(path_a, path_b)
        except SMPError as exc:
            w.show_error(f"Cannot compare {exc}")
            return False
        finally:
            w.unsetCursor()
        w.compare_players(players)
        return True

    def _start(self, what: tuple, fn) -> bool:
        status = self.window.statusBar()
        if not self.work.start(repr(what), fn):
            status.showMessage("Still loading the last checkpoint chosen; try again when it plays", 5000)
            return False
        self._loading = what
        status.showMessage(f"Loading {', '.join(Path(p).name for p in what[1:])}…")
        return True

    def _loaded(self, _label: str, result) -> None:
        what, self._loading = self._loading, None
        players = result if isinstance(result, tuple) else (result,)
        if not self.window.isVisible() or what[0] == "superseded":  # closed, or a clip was chosen meanwhile
            for p in players:
                p.close()
        elif what[0] == "play":
            self.window.play_player(what[1], players[0])
        else:
            self.window.compare_players(players)
            self.window.statusBar().showMessage(f"Comparing {', '.join(Path(p).name for p in what[1:])}", 8000)

    def _failed(self, _label: str, reason: str) -> None:
        what, self._loading = self._loading, None
        if what[0] in ("play", "superseded"):
            self.window.show_error(f"Cannot play {Path(what[1]).name}: {reason}")
        else:  # the reason names the checkpoint that failed
            self.window.show_error(f"Cannot compare {reason}")


def load_players(path_a: str, path_b: str) -> tuple:
    """Two ``PolicyPlayer``s, or an ``SMPError`` that begins with the name of the file that failed
    (a first one loaded is closed again)."""
    from app.policy_player import PolicyPlayer

    players = []
    try:
        for path in (path_a, path_b):
            players.append(PolicyPlayer(path))
    except Exception as exc:  # a bad or foreign checkpoint must not take the studio down
        for pl in players:
            pl.close()
        raise SMPError(f"{Path(path).name}: {type(exc).__name__}: {exc}") from exc
    return tuple(players)
