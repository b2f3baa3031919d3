"""Render the studio's screenshots into docs/screenshots/ (needs an X display; on a headless box:
``xvfb-run -a -s "-screen 0 1920x1080x24" .venv/bin/python scripts/screenshots.py``).

Shots: the main window playing DeepMimic's walk; the training queue with finished, running and
failed jobs (smoke workers, real processes); a tiny trained policy played with live reward plots.
Everything is written to a temporary runs folder and settings file, never the user's.
"""
from __future__ import annotations

import os
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "docs" / "screenshots"
SIZE = (1500, 940)


def wait(app, seconds: float) -> None:
    end = time.time() + seconds
    while time.time() < end:
        app.processEvents()
        time.sleep(0.01)


def tiny_run(root: Path) -> Path:
    """A real two-iteration SMP run on a random-weight prior (for the playback shot)."""
    import numpy as np
    import torch

    from core.character.humanoid import humanoid
    from core.diffusion.checkpoint import save_prior
    from core.diffusion.denoiser import Denoiser, DenoiserConfig
    from core.diffusion.schedule import NoiseSchedule
    from core.motion.features import FeatureNormalizer, feature_layout
    from core.rl.config import TrainerConfig
    from core.rl.trainer import train

    torch.manual_seed(0)
    net = Denoiser(DenoiserConfig(width=32, layers=1, heads=2, mlp_ratio=2, num_styles=2, time_channels=32)).eval()
    prior = save_prior(root / "prior", model=net, ema=net, normalizer=FeatureNormalizer(np.zeros(114), np.ones(114)),
                       layout=feature_layout(humanoid()), schedule=NoiseSchedule(50), styles=["happy", "sad"],
                       data_summary={}, step=0)
    run = root / "runs" / "demo-target_speed"
    train(TrainerConfig(out=str(run), task="target_speed", reward="smp", prior=str(prior), style="happy",
                        num_envs=4, rollout_steps=16, iterations=6, checkpoint_every=2, threads=2,
                        ppo={"actor_hidden": [64], "critic_hidden": [64]}))
    return run


def main() -> int:
    if not os.environ.get("DISPLAY"):
        print("needs an X display: run under xvfb-run (see the docstring)", file=sys.stderr)
        return 2
    os.environ["QT_QPA_PLATFORM"] = "xcb"
    from viewers.mujoco_view import configure_gl_format

    configure_gl_format()
    from PySide6.QtWidgets import QApplication

    app = QApplication(sys.argv[:1])
    from app.studio import load_default_clip, make_window, studio_settings
    from core.jobs.queue import JobSpec

    OUT.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="smp-shots-"))
    w = make_window(studio_settings(tmp / "studio.ini"), tmp / "runs" / "studio", max_concurrent=2)
    w.resize(*SIZE)
    load_default_clip(w)
    w.show()
    wait(app, 2.0)
    w.grab().save(str(OUT / "studio_playback.png"))

    # --- the queue ------------------------------------------------------------------------------
    smoke = dict(entry="core.jobs.smoke:train", num_envs=64)
    qp = w.queue_panel
    done = qp.add_job(JobSpec(task="target_speed", style="happy", iterations=20, seed=0,
                              extra={"seconds_per_iteration": 0.02}, **smoke))
    victim = qp.add_job(JobSpec(task="steering", style="sad", iterations=500, seed=1,
                                extra={"seconds_per_iteration": 0.05}, **smoke))
    while done.status != "finished":
        wait(app, 0.1)
    running = qp.add_job(JobSpec(task="target_location", recipe="recipes/upper_happy.json", iterations=400,
                                 seed=2, extra={"seconds_per_iteration": 0.05}, **smoke))
    w.queue_panel.queue.add_sweep(JobSpec(task="steering", prior="runs/priors/styles.safetensors",
                                          iterations=300, **smoke), ["happy", "sad"], [0, 1])
    wait(app, 1.5)
    os.kill(victim.pid, signal.SIGKILL)
    while victim.status != "failed":
        wait(app, 0.1)
    qp.select(running.id)
    w.docks["Training queue"].raise_()
    wait(app, 1.5)
    w.grab().save(str(OUT / "studio_queue.png"))
    qp.queue.set_running_allowed(False)
    qp.runner.shutdown(stop_workers=True)

    # --- a policy with live rewards -------------------------------------------------------------
    run = tiny_run(tmp)
    w.checkpoints.set_root(run.parent)
    w.docks["Checkpoints"].raise_()
    w.checkpoints.tree.expandAll()
    w.play_checkpoint(str(run / "checkpoints" / "iter_000006.safetensors"))
    wait(app, 4.0)
    w.plots.loss_plot.redraw()
    w.plots.reward_plot.redraw()
    wait(app, 0.3)
    w.grab().save(str(OUT / "studio_policy.png"))
    w.close()
    print(f"wrote {', '.join(p.name for p in sorted(OUT.glob('studio_*.png')))} to {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
