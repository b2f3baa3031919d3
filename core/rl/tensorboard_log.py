"""A run's metrics rows as TensorBoard scalars, for those who read their runs there.

``metrics.jsonl`` stays the record (the studio, the results page and resuming read it); this writes
the same numbers, one scalar per field per iteration, grouped by what they measure: ``time/``,
``reward/``, ``sds/``, ``ppo/``, ``episode/``, ``nonfinite/``. Live with ``train --tensorboard``
(into the run's ``tensorboard/`` folder), or after the fact from a run's rows with
``export RUN --tensorboard DIR``.
"""
from __future__ import annotations

import math
from pathlib import Path

from core.errors import ConfigError
from core.files import SaveError

PPO_FIELDS = ("critic_loss", "actor_loss", "surrogate", "bound_loss", "clip_frac", "kl", "actor_lr", "update_skipped")
EPISODE_FIELDS = ("episodes", "mean_return", "mean_task_return", "episode_length", "falls")
PREFIXES = (("time_", "time/"), ("reward_", "reward/"), ("smp_", "reward/smp_"), ("sds_", "sds/"),
            ("nonfinite_", "nonfinite/"))


def scalar_tag(field: str) -> str:
    """The TensorBoard tag of a metrics field: ``time_update`` -> ``time/update``."""
    if field in PPO_FIELDS:
        return f"ppo/{field}"
    if field in EPISODE_FIELDS:
        return f"episode/{field}"
    for prefix, group in PREFIXES:
        if field.startswith(prefix):
            return group + field[len(prefix):]
    return f"train/{field}"


def row_scalars(row: dict) -> dict[str, float]:
    """The row's finite numbers (bools as 0/1) by tag; the iteration is the step, not a scalar."""
    out = {}
    for k, v in row.items():
        if k == "iteration" or isinstance(v, (str, dict, list)) or v is None:
            continue
        v = float(v)
        if math.isfinite(v):
            out[scalar_tag(k)] = v
    return out


class TensorBoardLog:
    """Appends metrics rows to event files in ``folder`` (created if missing)."""

    def __init__(self, folder: str | Path):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:  # torch's writer needs the tensorboard package, which the studio does not
            raise ConfigError(f"TensorBoard files need the package tensorboard ({exc}); install it with "
                              "pip install -e '.[interop]'") from None
        self.folder = Path(folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise SaveError(f"{self.folder}: is a file; TensorBoard writes a folder of event files")
        self._writer = SummaryWriter(log_dir=str(self.folder))

    def write(self, row: dict) -> None:
        step = int(row["iteration"])
        for tag, value in row_scalars(row).items():
            self._writer.add_scalar(tag, value, global_step=step)

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> "TensorBoardLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def export_tensorboard(run_dir: str | Path, folder: str | Path) -> dict:
    """Every metrics row of a run into a new (or empty) ``folder``; returns the rows and tags written."""
    from core.errors import DataError
    from core.jobs.run_dir import RunDir

    run = RunDir(run_dir)
    if not run.metrics_file.is_file():
        raise DataError(run.path, "has no metrics.jsonl: not a run folder, or a run that has not trained yet")
    folder = Path(folder)
    if folder.is_dir() and any(folder.glob("events.out.tfevents.*")):
        raise SaveError(f"{folder}: already holds TensorBoard event files; choose an empty folder "
                        "(TensorBoard would show both sets of rows)")
    rows = run.metrics()
    tags: set[str] = set()
    with TensorBoardLog(folder) as log:
        for row in rows:
            log.write(row)
            tags.update(row_scalars(row))
    return {"tensorboard": str(folder), "rows": len(rows), "tags": sorted(tags)}
