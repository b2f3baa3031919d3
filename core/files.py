"""Atomic file writes: a crash or a full disk mid-save leaves the previous file intact."""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

from core.errors import SMPError


class SaveError(SMPError, OSError):
    """A file could not be written; the previous version (if any) is untouched."""


@contextmanager
def atomic_open(path: str | Path, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path``; on success fsync it and rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        _discard(tmp)
        raise SaveError(f"{path}: could not save ({exc.strerror or exc}); the previous file is kept") from exc
    except BaseException:
        _discard(tmp)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def _discard(tmp: str) -> None:
    try:
        os.unlink(tmp)
    except OSError:
        pass


class FolderBusyError(SMPError, RuntimeError):
    """Another live process is already writing into this output folder."""


@contextmanager
def folder_lock(folder: str | Path, what: str = "a job") -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` for the duration (one writer per run folder).

    Uses ``flock`` on ``folder/.lock``: the kernel drops it when the holder dies, even by
    ``kill -9``, so a crashed run never leaves a stale lock behind.
    """
    import fcntl

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    f = open(folder / ".lock", "a+")
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "unknown"
        f.close()
        raise FolderBusyError(f"{folder}: another process (pid {holder}) is already running {what} here; "
                              "wait for it or use another output folder") from None
    try:
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        _remove_stale_temps(folder)
        yield
    finally:
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        f.close()


def _remove_stale_temps(folder: Path) -> None:
    """Delete temp files that a killed writer left mid-save (``.<name>.*.tmp``, see atomic_open).

    Only called while holding the folder's lock, when no other writer can be mid-save there.
    """
    for sub in (folder, folder / "checkpoints"):
        if sub.is_dir():
            for p in sub.glob(".*.tmp"):
                try:
                    p.unlink()
                except OSError:
                    pass


# --- reading files a user (or a stranger) hands us ---------------------------------------
def read_text(path: str | Path, what: str) -> str:
    """The file's UTF-8 text; DataError naming the file when it is missing or unreadable."""
    from core.errors import DataError

    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(path, f"{what} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f"cannot read the {what} ({exc})") from None


def read_toml(path: str | Path, what: str) -> dict:
    """A parsed TOML file; every failure is a DataError naming the file and the problem."""
    import tomllib

    from core.errors import DataError

    text = read_text(path, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DataError(path, f"cannot read the {what}: not valid TOML ({exc})") from None
    except RecursionError:
        raise DataError(path, f"cannot read the {what} (nested too deeply)") from None


def read_json(path: str | Path, what: str):
    """A parsed JSON file; syntax errors name the line and column."""
    import json

    from core.errors import DataError

    text = read_text(path, what)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(path, f"not valid JSON: {exc.msg}", where=f"line {exc.lineno}, column {exc.colno}") from None
    except RecursionError:
        raise DataError(path, f"cannot read the {what} (nested too deeply)") from None


def read_safetensors(path: str | Path, what: str):
    """Tensors and string metadata of a safetensors file (no code runs); DataError otherwise."""
    import json

    from safetensors.torch import load

    from core.errors import DataError

    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DataError(path, f"{what} not found") from None
    except OSError as exc:
        raise DataError(path, f"cannot read the {what} ({exc})") from None
    try:
        tensors = load(raw)
        n = int.from_bytes(raw[:8], "little")
        meta = json.loads(raw[8:8 + n]).get("__metadata__", {}) or {}
    except Exception as exc:  # safetensors raises its own error types for corrupt files
        raise DataError(path, f"not a {what} (expected a safetensors file written by SMP Studio: {exc})") from None
    return tensors, meta
