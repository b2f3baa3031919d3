"""The run folder: the contract between a training worker and everyone who watches it.

Layout (DESIGN.md, "Processes and messages")::

    <run>/spec.json        the resolved config (written atomically at start)
    <run>/metrics.jsonl    one JSON object per iteration (snapshots: a reader may skip a torn last line)
    <run>/events.jsonl     ordered events, never dropped: started, resumed, checkpoint_written,
                           nonfinite_update, finished, failed (with message)
    <run>/checkpoints/     iter_000010.safetensors ..., best.safetensors
    <run>/log.txt          human-readable progress lines
    <run>/eval.json        the latest evaluation's results (core.rl.evaluate)
    <run>/evals.jsonl      every evaluation, one JSON object each, oldest first (the run's eval history)

Appends are one ``write`` of a whole line followed by flush and fsync, so a killed worker
leaves at most one torn line, which readers ignore. Rewrites (truncating metrics on resume)
go through ``core.files`` atomic writes. The studio, a Ray job on a shared folder and a run
from last week are all read the same way.
"""
from __future__ import annotations

import json
import os
import re
import socket
import time
from pathlib import Path
from typing import Iterator

from core.files import _pid_alive, atomic_write_text, make_folder

CHECKPOINT_RE = re.compile(r"^iter_(\d{6,})\.safetensors$")
BEST = "best.safetensors"
EVENT_KINDS = ("started", "resumed", "checkpoint_written", "nonfinite_update", "rollout_not_restored",
               "prior_changed", "warm_started", "finished", "failed")


def _json_default(o):
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def dumps(obj) -> str:
    """Compact JSON; NaN/inf become null so every line stays valid JSON."""
    return json.dumps(_finite(obj), default=_json_default, allow_nan=False)


def _finite(o):
    if isinstance(o, float):
        return o if o == o and o not in (float("inf"), float("-inf")) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    try:
        import numpy as np

        if isinstance(o, np.floating):
            return _finite(float(o))
    except ImportError:  # pragma: no cover
        pass
    return o


def _read_jsonl(path: Path) -> Iterator[dict]:
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                line = line.strip()
                if not line:
                    continue
                try:
                    yield json.loads(line)
                except json.JSONDecodeError:
                    continue  # a torn line from a killed writer
    except FileNotFoundError:
        return


class RunDir:
    """Read and write one run folder."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    # --- paths -------------------------------------------------------------------------
    @property
    def spec_file(self) -> Path:
        return self.path / "spec.json"

    @property
    def metrics_file(self) -> Path:
        return self.path / "metrics.jsonl"

    @property
    def events_file(self) -> Path:
        return self.path / "events.jsonl"

    @property
    def log_file(self) -> Path:
        return self.path / "log.txt"

    @property
    def eval_file(self) -> Path:
        return self.path / "eval.json"

    @property
    def evals_file(self) -> Path:
        return self.path / "evals.jsonl"

    @property
    def checkpoints_dir(self) -> Path:
        return self.path / "checkpoints"

    def checkpoint_path(self, iteration: int) -> Path:
        return self.checkpoints_dir / f"iter_{iteration:06d}.safetensors"

    @property
    def best_path(self) -> Path:
        return self.checkpoints_dir / BEST

    # --- writing -----------------------------------------------------------------------
    def create(self) -> None:
        make_folder(self.checkpoints_dir)

    def write_spec(self, spec: dict) -> None:
        atomic_write_text(self.spec_file, json.dumps(_finite(spec), indent=2, sort_keys=True,
                                                     default=_json_default))

    def _append(self, path: Path, text: str) -> None:
        make_folder(path.parent)
        with open(path, "a+b") as f:
            end = f.seek(0, os.SEEK_END)
            if end:
                f.seek(end - 1)
                if f.read(1) != b"\n":  # a writer killed mid-line: end its torn line, or this one is glued to it
                    text = "\n" + text
            f.write(text.encode("utf-8"))  # append mode: always at the end, whatever was read
            f.flush()
            os.fsync(f.fileno())

    def append_metrics(self, row: dict) -> None:
        self._append(self.metrics_file, dumps(row) + "\n")

    def event(self, kind: str, **data) -> dict:
        if kind not in EVENT_KINDS:
            raise ValueError(f"unknown event kind {kind!r}; known: {', '.join(EVENT_KINDS)}")
        ev = {"event": kind, "time": time.time(), **data}
        self._append(self.events_file, dumps(ev) + "\n")
        return ev

    def write_eval(self, result: dict) -> None:
        """The latest evaluation (``eval.json``, atomic) and one more line of the history."""
        if not any(True for _ in _read_jsonl(self.evals_file)) and (old := self.latest_eval()) is not None:
            self._append(self.evals_file, dumps(old) + "\n")  # a run evaluated before the history existed
        atomic_write_text(self.eval_file, json.dumps(json.loads(dumps(result)), indent=2))
        self._append(self.evals_file, dumps(result) + "\n")

    def log(self, message: str) -> None:
        self._append(self.log_file, f"{time.strftime('%Y-%m-%d %H:%M:%S')} {message}\n")

    def truncate_metrics(self, last_iteration: int) -> None:
        """Drop metric rows after ``last_iteration`` (a resumed run redoes them)."""
        if not self.metrics_file.exists():
            return
        keep = [r for r in _read_jsonl(self.metrics_file) if int(r.get("iteration", 0)) <= last_iteration]
        atomic_write_text(self.metrics_file, "".join(dumps(r) + "\n" for r in keep))

    # --- reading -----------------------------------------------------------------------
    def read_spec(self) -> dict | None:
        try:
            return json.loads(self.spec_file.read_text(encoding="utf-8"))
        except (FileNotFoundError, json.JSONDecodeError):
            return None

    def metrics(self) -> list[dict]:
        return list(_read_jsonl(self.metrics_file))

    def tail_metrics(self, n: int = 1) -> list[dict]:
        return self.metrics()[-n:] if n > 0 else []

    def events(self) -> list[dict]:
        return list(_read_jsonl(self.events_file))

    def latest_eval(self) -> dict | None:
        try:
            doc = json.loads(self.eval_file.read_text(encoding="utf-8"))
        except (FileNotFoundError, json.JSONDecodeError):
            return None
        return doc if isinstance(doc, dict) else None

    def evals(self) -> list[dict]:
        """Every evaluation, oldest first. A run evaluated before the history existed has only its
        ``eval.json``, which then counts as its one entry."""
        hist = list(_read_jsonl(self.evals_file))
        latest = self.latest_eval()
        if latest is not None and not any(h.get("checkpoint") == latest.get("checkpoint")
                                           and h.get("iteration") == latest.get("iteration") for h in hist):
            hist.append(latest)
        return hist

    def locked(self) -> bool | None:
        """Whether a process holds the folder's lock (``core.files.folder_lock``) now: a trainer at
        work. Read from ``/proc/locks``, which lists every flock with its file's device and inode, so
        asking never takes the lock (a trainer starting at that moment would find the folder busy).
        None where that cannot be told: the lock was last taken on another host (a shared folder: this
        kernel's table knows nothing of it), no /proc, or no entry for it while the process that
        took it is still alive here (a filesystem whose device numbers /proc/locks prints otherwise,
        such as btrfs subvolumes)."""
        lock = self.path / ".lock"
        try:
            st = lock.stat()
            holder = lock.read_text().split()
        except OSError:
            return False  # never locked: nothing trains here
        if len(holder) > 1 and holder[1] != socket.gethostname():
            return None
        try:
            table = Path("/proc/locks").read_text()
        except OSError:
            return None
        dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
        if any(len(f) > 5 and f[1] == "FLOCK" and f[5] == dev for f in (line.split() for line in table.splitlines())):
            return True
        pid = int(holder[0]) if holder and holder[0].isdigit() else 0
        return None if pid and _pid_alive(pid) else False

    def status(self) -> str:
        """"new", "running" (or killed), "finished" or "failed", from the last event."""
        evs = self.events()
        if not evs:
            return "new"
        last = evs[-1]["event"]
        return last if last in ("finished", "failed") else "running"

    def list_checkpoints(self) -> list[tuple[int, Path]]:
        """(iteration, path) of every periodic checkpoint, oldest first (``best`` excluded)."""
        out = []
        if self.checkpoints_dir.is_dir():
            for p in self.checkpoints_dir.iterdir():
                m = CHECKPOINT_RE.match(p.name)
                if m:
                    out.append((int(m.group(1)), p))
        return sorted(out)

    def latest_checkpoint(self) -> Path | None:
        cks = self.list_checkpoints()
        return cks[-1][1] if cks else None

    def prune_checkpoints(self, keep: int) -> None:
        """Delete all but the newest ``keep`` periodic checkpoints and those an evaluation names: the
        policy behind a result stays to play, film and evaluate again (a run's media were made from
        a later checkpoint than its results when the evaluated one was gone)."""
        evaluated = {Path(str(e.get("checkpoint") or "")).name for e in self.evals()}
        cks = self.list_checkpoints()
        for _, p in cks[:max(0, len(cks) - max(1, keep))]:
            if p.name in evaluated:
                continue
            try:
                p.unlink()
            except FileNotFoundError:
                pass
