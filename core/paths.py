"""Where the project finds its resources and the optional shared motion corpus."""
from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
RESOURCES = PROJECT_ROOT / "resources"


def resolve_project_path(raw: str | Path) -> Path:
    """A user-given path: absolute as is; relative to the working folder when it exists there,
    else relative to the project (so configs shipped in the repo, like the demo run's
    ``resources/demo/...`` prior, work from any folder the studio is started in)."""
    p = Path(raw).expanduser()
    if p.is_absolute() or p.exists():
        return p
    q = PROJECT_ROOT / p
    return q if q.exists() else p


def path_as_meant(raw: str | Path) -> str:
    """The absolute path a path given here means (``resolve_project_path``: the working folder first, then
    the project); found nowhere, in the working folder, so an error names the file the user pointed at."""
    p = resolve_project_path(raw)
    return str((p if p.is_absolute() else Path.cwd() / p).resolve())


def for_the_worker(path: str) -> str:
    """An absolute path inside the project made relative to it, the folder a job's worker runs in (and
    where a Ray node's checkout has it); any other path as it is."""
    p = Path(path)
    return str(p.relative_to(PROJECT_ROOT)) if p.is_absolute() and p.is_relative_to(PROJECT_ROOT) else path


def data_dir() -> Path | None:
    """The shared motion corpus: ``$SMP_DATA_DIR``, else ``../shared/data`` beside the repo.

    Returns None when neither exists (a user's fresh clone).
    """
    env = os.environ.get("SMP_DATA_DIR")
    if env:
        p = Path(env).expanduser()
        return p if p.is_dir() else None
    p = PROJECT_ROOT.parent / "shared" / "data"
    return p if p.is_dir() else None


def cache_dir() -> Path:
    """A writable cache folder owned by the project (the corpus itself may be read-only)."""
    p = Path(os.environ.get("SMP_CACHE_DIR", PROJECT_ROOT / "cache"))
    p.mkdir(parents=True, exist_ok=True)
    return p


def studio_runs_root() -> Path:
    """Where the studio keeps its queue (``queue.json``) and the runs it starts: ``$SMP_RUNS_DIR``, else
    ``runs/studio`` in the project, wherever the program is started from."""
    return Path(os.environ.get("SMP_RUNS_DIR", PROJECT_ROOT / "runs" / "studio"))
