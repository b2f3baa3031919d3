"""Atomic file writes: a crash or a full disk mid-save leaves the previous file intact.

A save writes ``.<name>.smp<pid>-<host>.<random>.tmp`` beside the target and renames it over
the target. A writer killed mid-save (``kill -9``) leaves that temp file; the next save of the
same target, a queue loading its folder, or the holder of a folder's lock removes it, but only
when its writer is provably gone (same host, pid not alive) or it has not been touched for
``STALE_AFTER_S`` (a writer on another host of a shared folder). Files of any other name are
never touched.
"""
from __future__ import annotations

import hashlib
import os
import re
import socket
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

from core.errors import SMPError

STALE_AFTER_S = 3600.0  # no save of ours runs an hour without writing; an untouched temp that old is dead
_HOST = hashlib.sha1(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:8]
_TEMP_RE = re.compile(r"^\.(?P<target>.+)\.smp(?P<pid>\d+)-(?P<host>[0-9a-f]{8})\.[a-z0-9_]+\.tmp$")
# mkstemp names written before the owner was part of the name: ".<target>.<8 random>.tmp"
_LEGACY_RE = re.compile(r"^\.(?P<target>.+)\.[a-z0-9_]{8}\.tmp$")


class SaveError(SMPError, OSError):
    """A file could not be written; the previous version (if any) is untouched."""


def make_folder(folder: str | Path) -> Path:
    """``folder`` and its parents, made if missing; SaveError (not a traceback) when a part of the path is
    a file or cannot be made, naming that part."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        part = next((p for p in (folder, *folder.parents) if p.exists() and not p.is_dir()), folder)
        raise SaveError(f"{folder}: cannot make this folder: {part} is a file, not a folder") from None
    except OSError as exc:  # a read-only or full file system, no permission
        raise SaveError(f"{folder}: cannot make this folder ({exc.strerror or exc})") from None
    return folder


@contextmanager
def atomic_open(path: str | Path, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path``; on success fsync it and rename it over ``path``."""
    path = Path(path)
    if path.is_dir():
        raise SaveError(f"{path}: cannot save here: it is a folder; name a file")
    make_folder(path.parent)
    sweep_stale_temps(path.parent, target=path.name)
    try:  # the writer's host and pid in the name tell a later sweep whether it is still mid-save
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.smp{os.getpid()}-{_HOST}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:  # no inode left, a name too long, a read-only folder
        raise SaveError(f"{path}: could not save ({exc.strerror or exc}); the previous file is kept") from exc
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

    folder = make_folder(folder)
    f = open(folder / ".lock", "a+")
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        pid, _, host = f.read().strip().partition(" ")
        f.close()
        holder = f"pid {pid or 'unknown'}" + (f" on {host}" if host else "")
        raise FolderBusyError(f"{folder}: another process ({holder}) is already running {what} here; "
                              "wait for it or use another output folder") from None
    try:
        f.seek(0)
        f.truncate()
        # the host too: a shared folder's lock may be another machine's
        f.write(f"{os.getpid()} {socket.gethostname()}")
        f.flush()
        _remove_stale_temps(folder)
        yield
    finally:
        f.truncate(0)  # released: no holder named (RunDir.locked tells a finished holder from a live one)
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        f.close()


def _remove_stale_temps(folder: Path) -> None:
    """Delete temp files that a killed writer left mid-save in a run folder and its checkpoints/.

    Only called while holding the folder's lock, when no other writer can be mid-save there:
    any ``.<name>.<x>.tmp`` goes, unless it names a writer still alive on this host, or one on
    another host that touched it within ``STALE_AFTER_S``.
    """
    for sub in (folder, folder / "checkpoints"):
        sweep_stale_temps(sub, locked=True)


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    try:  # a killed writer whose parent has not reaped it yet is a zombie: gone all the same
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def temp_is_stale(name: str, mtime: float, now: float | None = None, locked: bool = False) -> bool:
    """Whether a file named ``name`` is one of our save temps whose writer is gone.

    A temp that names its writer (this host, a pid) is stale once that process is gone; any
    temp of ours is stale once untouched for ``STALE_AFTER_S``. ``locked``: the caller holds the
    folder's lock, so an older temp of ours that names no writer cannot be mid-save, at any age.
    """
    age = (time.time() if now is None else now) - mtime
    m = _TEMP_RE.match(name)
    if m is not None:
        pid = int(m["pid"])
        if m["host"] == _HOST and pid != os.getpid() and not _pid_alive(pid):
            return True
        return age > STALE_AFTER_S  # a live (or recycled) pid, or a writer on another host of a shared folder
    if _LEGACY_RE.match(name) is not None or (locked and name.startswith(".") and name.count(".") >= 3):
        return locked or age > STALE_AFTER_S
    return False  # not a temp of ours


def sweep_stale_temps(folder: str | Path, target: str | None = None, locked: bool = False) -> int:
    """Remove our stale save temps in ``folder`` (only those of ``target`` when given); returns how many.

    Never raises: cleaning up is a courtesy, never a reason for a save to fail.
    """
    removed = 0
    prefix = f".{target}." if target is not None else "."
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    now = time.time()
    for e in entries:
        if not (e.name.startswith(prefix) and e.name.endswith(".tmp")):
            continue
        try:
            if not e.is_file(follow_symlinks=False):
                continue
            if temp_is_stale(e.name, e.stat(follow_symlinks=False).st_mtime, now, locked):
                os.unlink(e.path)
                removed += 1
        except OSError:
            continue
    return removed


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


def safetensors_format(path: str | Path) -> str | None:
    """The ``format`` an SMP Studio safetensors file declares in its metadata, read from the header alone;
    None for a file that is not one (or has none)."""
    import json

    try:
        with open(path, "rb") as f:
            n = int.from_bytes(f.read(8), "little")
            if not 0 < n <= 100_000_000:
                return None
            meta = json.loads(f.read(n)).get("__metadata__") or {}
    except (OSError, ValueError, AttributeError):
        return None
    fmt = meta.get("format") if isinstance(meta, dict) else None
    return fmt if isinstance(fmt, str) else None


def check_replaceable(path: str | Path, fmt: str, what: str) -> None:
    """Refuse (SaveError) to save a ``what`` over a file that is something else (a prior, a policy, any
    other file): a mistyped --out must not destroy it. A file of the same ``fmt`` may be replaced."""
    path = Path(path)
    if path.is_dir():
        raise SaveError(f"{path}: is a folder; name the {what} file to write (e.g. {path / 'x.safetensors'})")
    if path.exists() and safetensors_format(path) != fmt:
        found = safetensors_format(path)
        raise SaveError(f"{path}: already holds {'a ' + repr(found) + ' file' if found else 'another file'}, "
                        f"not a {what}; it is kept: choose another output file")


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
