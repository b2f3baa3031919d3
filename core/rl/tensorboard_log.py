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
    """Appends metrics rows to event files in ``folder``.

    The event file opens with the first row, not before: a run that fails to start leaves no file,
    and the file starts with a purge at that row's iteration, so a resumed run whose last
    iterations were lost (metrics truncated to its checkpoint) hides the old file's rows from
    there on rather than drawing both."""

    def __init__(self, folder: str | Path):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:  # torch's writer needs the tensorboard package, which the studio does not
            raise ConfigError(f"TensorBoard files need the package tensorboard ({exc}); install it with "
                              "pip install -e '.[interop]'") from None
        self._make_writer = SummaryWriter
        self.folder = Path(folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise SaveError(f"{self.folder}: is a file; TensorBoard writes a folder of event files")
        self._writer = None

    def write(self, row: dict) -> None:
        step = int(row["iteration"])
        if self._writer is None:
            from core.files import make_folder

            make_folder(self.folder)  # a SaveError naming the folder, not an OSError from deep in the writer
            try:
                self._writer = self._make_writer(log_dir=str(self.folder), purge_step=step)
            except OSError as exc:
                raise SaveError(f"{self.folder}: cannot write TensorBoard files there "
                                f"({exc.strerror or exc})") from None
        for tag, value in row_scalars(row).items():
            self._writer.add_scalar(tag, value, global_step=step)

    def flush(self) -> None:
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()

    def __enter__(self) -> "TensorBoardLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def check_export_tensorboard(run_dir: str | Path, folder: str | Path) -> None:
    """What export_tensorboard would refuse, told before any export work starts."""
    from core.errors import DataError
    from core.jobs.run_dir import RunDir

    run = RunDir(run_dir)
    if not run.metrics_file.is_file():
        raise DataError(run.path, "has no metrics.jsonl: not a run folder, or a run that has not trained yet")
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise SaveError(f"{folder}: is a file; TensorBoard writes a folder of event files")
    if folder.is_dir() and any(folder.glob("events.out.tfevents.*")):
        raise SaveError(f"{folder}: already holds TensorBoard event files; choose an empty folder "
                        "(TensorBoard would show both sets of rows)")


def export_tensorboard(run_dir: str | Path, folder: str | Path) -> dict:
    """Every metrics row of a run into a new (or empty) ``folder``; returns the rows and tags written."""
    from core.jobs.run_dir import RunDir

    check_export_tensorboard(run_dir, folder)
    folder = Path(folder)
    rows = RunDir(run_dir).metrics()
    tags: set[str] = set()
    with TensorBoardLog(folder) as log:
        for row in rows:
            log.write(row)
            tags.update(row_scalars(row))
    return {"tensorboard": str(folder), "rows": len(rows), "tags": sorted(tags)}
