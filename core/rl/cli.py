"""Headless entry points: ``train_main`` (with a tqdm bar), ``eval_main`` and ``export_main``; each
returns an exit code.

``python main.py train --config X [key=value ...]``, ``python main.py eval RUN_DIR`` and
``python main.py export RUN_DIR --onnx OUT`` call these. Errors the user can fix (``SMPError``)
print one line and return 2; Ctrl-C stops after writing a checkpoint and returns 130.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from core.errors import SMPError


def train_main(config_path: str | Path | None, overrides: list[str] | dict | None = None,
               tensorboard: bool = False) -> int:
    """``tensorboard``: also write each iteration's metrics as TensorBoard scalars into the run's
    ``tensorboard/`` folder (core.rl.tensorboard_log)."""
    from tqdm import tqdm

    from core.rl.config import load_trainer_config
    from core.rl.trainer import Trainer

    board = None
    try:
        cfg = load_trainer_config(config_path, overrides)
        if tensorboard:  # before the trainer: a missing package is told before any training starts (its
            from core.rl.tensorboard_log import TensorBoardLog  # file opens with the first row)
            board = TensorBoardLog(Path(cfg.out) / "tensorboard")
        trainer = Trainer(cfg)
    except SMPError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    bar = tqdm(total=cfg.iterations, desc=cfg.name or Path(cfg.out).name, unit="it", dynamic_ncols=True)
    interrupted = False

    def progress(row: dict) -> bool:
        if bar.n == 0 and row["iteration"] > 1:  # a resumed (or branched) run starts part way: the bar
            bar.reset(total=cfg.iterations)       # starts there too, its rate and ETA from its own iterations
            bar.initial = bar.n = bar.last_print_n = row["iteration"] - 1
        bar.update(1)
        bar.set_postfix(sps=f"{row['sps']:.0f}", r=f"{row['reward_total_mean']:.3f}",
                        task=f"{row['reward_task_mean']:.3f}", refresh=False)
        if board is not None:
            board.write(row)
        return not interrupted

    try:
        try:
            res = trainer.run_loop(progress)
        except KeyboardInterrupt:
            interrupted = True
            print("\ninterrupted; the last checkpoint is kept", file=sys.stderr)
            return 130
    except SMPError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        bar.close()
        if board is not None:
            board.close()
    print(f"{res.run_dir.path}: {res.iteration} iterations" + (" (stopped)" if res.stopped else ""))
    return 0


def export_main(run_dir: str | Path, onnx: str | None = None, tensorboard: str | None = None,
                checkpoint: str = "best") -> int:
    """The policy as ONNX (core.rl.onnx_export) and/or the run's metrics as TensorBoard files."""
    if not onnx and not tensorboard:
        print("error: export needs --onnx OUT.onnx, --tensorboard DIR or both", file=sys.stderr)
        return 2
    done = {}
    try:
        if tensorboard:  # its refusals before the ONNX work, so a refused request writes nothing
            from core.rl.tensorboard_log import check_export_tensorboard
            check_export_tensorboard(run_dir, tensorboard)
        if onnx:
            from core.rl.onnx_export import export_onnx
            done.update(export_onnx(run_dir, onnx, checkpoint))
        if tensorboard:
            from core.rl.tensorboard_log import export_tensorboard
            done.update(export_tensorboard(run_dir, tensorboard))
    except SMPError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(done, indent=2))
    return 0


def eval_main(run_dir: str | Path, checkpoint: str = "best", episodes: int = 32,
              style_classifier: str | None = None, style: str | None = None) -> int:
    from core.rl.evaluate import evaluate

    try:
        out = evaluate(run_dir, checkpoint=checkpoint, episodes=episodes, style_classifier=style_classifier,
                       style=style)
    except SMPError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":  # python -m core.rl.cli CONFIG [key=value ...]
    sys.exit(train_main(sys.argv[1] if len(sys.argv) > 1 else None, sys.argv[2:]))
