"""Helpers for the studio's tests: real (tiny) priors and policy runs, generated clips, a shown
studio window and a shown viewer.

Runs are a random-weight prior and a few PPO iterations; each test module makes its runs once,
in a module-scoped fixture. Import the ``studio`` fixture into a test module to use it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


def tiny_prior(root: Path) -> Path:
    """A random-weight prior with two styles (it judges and samples; it has learned nothing)."""
    import torch

    from core.character.humanoid import humanoid
    from core.diffusion.checkpoint import save_prior
    from core.diffusion.denoiser import Denoiser, DenoiserConfig
    from core.diffusion.schedule import NoiseSchedule
    from core.motion.features import FeatureNormalizer, feature_layout

    torch.manual_seed(0)
    net = Denoiser(DenoiserConfig(width=32, layers=1, heads=2, mlp_ratio=2, num_styles=2, time_channels=32)).eval()
    norm = FeatureNormalizer(mean=np.zeros(114), std=np.ones(114))
    return save_prior(root / "prior", model=net, ema=net, normalizer=norm, layout=feature_layout(humanoid()),
                      schedule=NoiseSchedule(50), styles=["happy", "sad"], data_summary={}, step=0)


def tiny_run(root: Path, prior: Path, task: str = "target_speed", name: str = "tiny", **settings) -> Path:
    """A finished SMP run of ``task`` with 2 envs and a checkpoint every iteration (2 by default)."""
    from core.rl.config import TrainerConfig
    from core.rl.trainer import train

    run = root / "runs" / name
    cfg = dict(out=str(run), task=task, reward="smp", prior=str(prior), style="happy", num_envs=2, rollout_steps=8,
               iterations=2, checkpoint_every=1, threads=1, ppo={"actor_hidden": [32], "critic_hidden": [32]})
    cfg.update(settings)
    train(TrainerConfig(**cfg))
    return run


def rest_motion(frames: int = 30, step: float = 0.0, name: str = "rest"):
    """The character in its rest pose, sliding ``step`` metres along +x per frame (no data files needed)."""
    from core.character.humanoid import humanoid
    from core.motion.motion import Motion

    spec = humanoid()
    root_pos = np.tile([0.0, 0.0, 0.8814], (frames, 1))
    root_pos[:, 0] += step * np.arange(frames)
    root_rot = np.tile([1.0, 0.0, 0.0, 0.0], (frames, 1))
    joint_rot = np.tile([1.0, 0.0, 0.0, 0.0], (frames, spec.num_joints, 1))
    return Motion(fps=30.0, root_pos=root_pos, root_rot=root_rot, joint_rot=joint_rot, name=name)


@pytest.fixture
def studio(qtbot, tmp_path):
    """A studio window with its settings, queue and runs in ``tmp_path`` (not yet shown)."""
    from app.studio import make_window, studio_settings

    w = make_window(studio_settings(tmp_path / "studio.ini"), tmp_path / "runs")
    qtbot.addWidget(w)
    w.resize(900, 600)
    yield w
    w.close()


def shown_view(qtbot, model=None, size: tuple[int, int] = (400, 300)):
    """A ``MujocoView`` of ``model`` (default: the studio's scene), shown and exposed."""
    from viewers.mujoco_view import MujocoView
    from core.character.humanoid import humanoid
    from viewers.offscreen import scene_model

    v = MujocoView()
    qtbot.addWidget(v)
    model = model if model is not None else scene_model()
    v.set_model(model, track_body=humanoid().body_names[0])
    v.resize(*size)
    with qtbot.waitExposed(v):
        v.show()
    return v


def dismiss_messages(w) -> None:
    """Close the non-blocking message boxes a window opened."""
    from PySide6.QtWidgets import QMessageBox

    for box in w.findChildren(QMessageBox):
        box.close()
