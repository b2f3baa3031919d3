"""Which code a run was trained with: the project's git commit and whether its tracked files had
uncommitted changes. A seed decides a run only together with the code, so a run folder records
both (core/rl/trainer.py writes this into spec.json and each start's event).
"""
from __future__ import annotations

import functools
import subprocess
from pathlib import Path

from core.paths import PROJECT_ROOT


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(PROJECT_ROOT), *args], capture_output=True, text=True,
                              timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):  # no git on this machine, or it hung
        return None
    return done.stdout.strip() if done.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def code_version() -> dict:
    """``{"commit": sha or None, "dirty": bool or None}``; None where the project is not a git
    checkout (an installed copy) or git is missing. Read once per process."""
    top = _git("rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != PROJECT_ROOT.resolve():  # none, or a repository around a copy
        return {"commit": None, "dirty": None}
    commit = _git("rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "dirty": None}
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}
