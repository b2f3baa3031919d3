"""How processes share one queue file: whose turn it is to change it, and which one runs its jobs.

Both are ``flock`` locks on small files beside the queue's, so the kernel drops them when their
holder dies, even by ``kill -9``: no stale lock outlives a crash.

- ``FileTurn``: a short, reentrant, exclusive turn at the file for one read-change-save
  (``queue.json.lock``). Waiting is bounded: a holder stopped mid-edit (Ctrl+Z) is an error
  naming the lock file, never a hang.
- ``RunnerClaim``: held for as long as one process starts and finishes the queue's jobs
  (``queue.json.runner``); it notes that process's id and command for the others' messages.
"""
from __future__ import annotations

import fcntl
import json
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

from core.files import SaveError


class FileTurn:
    """This process's turn at ``path`` (None: a queue without a file, nothing to lock)."""

    def __init__(self, path: Path | None, on_end: Callable[[], None] = lambda: None):
        self.path = path
        self.depth = 0  # nesting: an edit inside an edit is the same turn
        self.on_end = on_end  # called when the outermost turn ends (and its lock is released), also on an error

    @contextmanager
    def held(self, wait_s: float, what: Path | None = None):
        """The turn, waited for at most ``wait_s``; ``what`` names the shared file in the error."""
        if self.path is None or self.depth:
            self.depth += 1
            try:
                yield
            finally:
                self.depth -= 1
                if not self.depth:
                    self.on_end()
            return
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            f = open(self.path, "a+b")
        except OSError as exc:
            raise SaveError(f"{self.path}: cannot open the queue's lock file ({exc})") from None
        try:
            end = time.monotonic() + wait_s
            while True:
                try:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() > end:
                        raise SaveError(f"{what or self.path}: another process has held the queue's lock for "
                                        f"{wait_s:.0f} s ({self.path}); is one stopped (Ctrl+Z)? "
                                        f"Nothing was changed") from None
                    time.sleep(0.01)
            self.depth = 1
            try:
                yield
            finally:
                self.depth = 0
                fcntl.flock(f, fcntl.LOCK_UN)
        finally:
            f.close()
            self.on_end()


class RunnerClaim:
    """The claim on running a queue's jobs, for one process at a time (None path: always held)."""

    def __init__(self, path: Path | None):
        self.path = path
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self.path is None or self._fd is not None

    def take(self) -> bool:
        """Hold the claim if no other process does; True if this one holds it now."""
        if self.held:
            return True
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        note = (json.dumps({"pid": os.getpid(), "command": " ".join(sys.argv)[:300]}) + "\n").encode()
        try:  # who holds it, for the others' messages; the lock is the claim, so a full disk does not stop it
            os.pwrite(fd, note, 0)
            os.ftruncate(fd, len(note))  # after the write: a reader never finds it empty
        except OSError:
            pass
        self._fd = fd
        return True

    def holder(self) -> str:
        """Which process holds the claim when this one cannot take it (for a message), else ""."""
        if self.take():
            return ""
        try:
            who = json.loads(self.path.read_text(encoding="utf-8"))
            return f"process {int(who['pid'])} ({who.get('command') or 'unknown command'})"
        except (OSError, ValueError, KeyError, TypeError):
            return "another process"

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None
