"""Render the studio's screenshots into docs/screenshots/ (needs an X display; on a headless box:
``xvfb-run -a -s "-screen 0 1920x1080x24" .venv/bin/python scripts/screenshots.py``).

Shots: the first run (a fresh window playing the embedded demo policy, chosen in the checkpoint
browser, with live SDS plots); the prior editor composing the demo prior's styles by body group
with preview samples; the main window playing DeepMimic's walk; the training queue with finished, running and
failed jobs (smoke workers, real processes); the embedded walk-imitation policy played with live
reward plots and heat colouring; the same policy with the ghost of its reference clip (the walk);
two tiny runs (target speed, steering) side by side. Everything is written to a temporary runs
folder and settings file, never the user's.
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


def tiny_runs(root: Path, dataset: Path) -> tuple[Path, Path]:
    """Two real six-iteration SMP runs (target speed, steering) on a random-weight prior; the first
    names ``dataset`` as its motion dataset."""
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
    runs = []
    for task, seed, extra in (("target_speed", 0, {"motion_dataset": str(dataset)}), ("steering", 1, {})):
        run = root / "runs" / f"demo-{task}"
        train(TrainerConfig(out=str(run), task=task, reward="smp", prior=str(prior), style="happy", seed=seed,
                            num_envs=4, rollout_steps=16, iterations=6, checkpoint_every=2, threads=2,
                            ppo={"actor_hidden": [64], "critic_hidden": [64]}, **extra))
        runs.append(run)
    return runs[0], runs[1]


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
    from core.motion.embedded import DEFAULT_CLIP, deepmimic_clip_path

    OUT.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="smp-shots-"))

    # --- first run: fresh settings, the demo selected in Checkpoints, one click on Play ----------
    first = make_window(studio_settings(tmp / "first.ini"), tmp / "first" / "runs", max_concurrent=1)
    first.resize(*SIZE)
    load_default_clip(first)
    first.checkpoints.set_root(tmp / "first" / "runs")  # a fresh clone has no runs of its own yet
    first.show()
    first.docks["Checkpoints"].raise_()
    wait(app, 1.0)
    first.checkpoints.play_button.click()
    wait(app, 6.0)
    first.plots.loss_plot.redraw()
    first.plots.reward_plot.redraw()
    wait(app, 0.3)
    first.grab().save(str(OUT / "first_run.png"))
    first.stop_policy()

    # --- the prior editor: the demo prior's run style on the upper body, walk below ------------
    from app.panels.checkpoints import DEMO_RUNS

    pe = first.prior_editor
    pe.set_prior(str(DEMO_RUNS.parent / "priors" / "walk_jog_run" / "prior.safetensors"))
    pe.name_edit.setText("run arms, walking legs")
    pe.mode_masked.setChecked(True)
    pe.set_parts([("upper", "run", 2.0), ("lower", "walk", 1.5)])
    first.docks["Prior editor"].raise_()
    pe.previewer.preview()
    pe.previewer.wait(120_000)
    wait(app, 3.0)
    first.grab().save(str(OUT / "prior_editor.png"))
    first.close()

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
    dataset = tmp / "walk.toml"
    dataset.write_text(f'name = "walk"\n[[clips]]\nfile = "{deepmimic_clip_path(DEFAULT_CLIP).as_posix()}"\n')
    run, steering = tiny_runs(tmp, dataset)
    ckpt = run / "checkpoints"
    w.checkpoints.set_root(run.parent)
    w.docks["Checkpoints"].raise_()
    w.checkpoints.tree.expandAll()
    from core.jobs.run_dir import RunDir

    walk = str(RunDir(DEMO_RUNS / "imitation_walk").latest_checkpoint())  # a trained policy: heat means something
    w.play_checkpoint(walk)
    wait(app, 5.0)
    w.plots.loss_plot.redraw()
    w.plots.reward_plot.redraw()
    wait(app, 0.3)
    w.grab().save(str(OUT / "studio_policy.png"))

    # --- the ghost of the run's reference clip, from the episode's start --------------------------
    w.ghost.toggle_action.trigger()  # with a policy playing: the run's first reference clip
    w.play_checkpoint(walk)
    wait(app, 1.2)
    w.toggle_play()
    w.plots.loss_plot.redraw()
    w.plots.reward_plot.redraw()
    wait(app, 0.3)
    w.grab().save(str(OUT / "studio_ghost.png"))
    w.stop_policy()

    # --- two checkpoints side by side ---------------------------------------------------------------
    w.checkpoints.refresh()
    w.checkpoints.tree.expandAll()
    w.compare_checkpoints(str(ckpt / "iter_000006.safetensors"), str(steering / "checkpoints" / "iter_000006.safetensors"))
    cw = w.compare_window
    cw.resize(1400, 620)
    wait(app, 0.8)
    cw.toggle_play()
    wait(app, 0.3)
    cw.grab().save(str(OUT / "studio_compare.png"))
    cw.close()
    w.close()
    print(f"wrote {', '.join(p.name for p in sorted(OUT.glob('*.png')))} to {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
