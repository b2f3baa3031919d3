"""Headless entry points: ``train_main`` (with a tqdm bar) and ``eval_main``; both return an exit code.

The lead wires ``python main.py train --config X [key=value ...]`` and
``python main.py eval RUN_DIR`` to these. Errors the user can fix (``SMPError``) print one
line and return 2; Ctrl-C stops after writing a checkpoint and returns 130.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from core.errors import SMPError


def train_main(config_path: str | Path | None, overrides: list[str] | dict | None = None) -> int:
    from tqdm import tqdm

    from core.rl.config import load_trainer_config
    from core.rl.trainer import Trainer

    try:
        cfg = load_trainer_config(config_path, overrides)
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
    print(f"{res.run_dir.path}: {res.iteration} iterations" + (" (stopped)" if res.stopped else ""))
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
