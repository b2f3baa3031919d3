"""What a newcomer meets first: the embedded demo, and the commands the README and docs give."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "resources" / "demo"


def demo_checkpoint() -> Path:
    from core.jobs.run_dir import RunDir

    p = RunDir(DEMO / "runs" / "target_speed").latest_checkpoint()
    assert p is not None, "resources/demo/runs/target_speed has no checkpoint; run scripts/make_demo.py"
    return p


def test_demo_fits_the_budget_and_holds_no_third_party_data():
    files = [f for f in DEMO.rglob("*") if f.is_file()]
    assert sum(f.stat().st_size for f in files) <= 20e6
    assert {f.suffix for f in files} <= {".safetensors", ".json", ".jsonl", ".md"}  # no motion files


def test_demo_policy_plays_with_the_demo_prior_from_any_folder(tmp_path, monkeypatch):
    """The demo run's config names its prior project-relatively; playback must find it from
    another working folder and stream finite SDS losses and rewards."""
    from app.policy_player import PolicyPlayer

    monkeypatch.chdir(tmp_path)
    player = PolicyPlayer(demo_checkpoint())
    assert player.reward is not None, player.note
    assert player.task == "target_speed"
    samples = [player.step() for _ in range(12)]
    losses = np.array([s.losses for s in samples[-3:]], dtype=float)
    assert losses.shape == (3, 3) and np.isfinite(losses).all() and (losses > 0).all()
    assert all(s.r_smp is not None and 0 < s.r_smp <= 1 for s in samples[-3:])


def test_walk_demo_walks_from_its_embedded_reference_clip(tmp_path, monkeypatch):
    """The first demo a fresh studio plays is the walk imitation policy, started from reference
    states of the walk clip that ships in the pybullet wheel, so it plays without the shared
    corpus; it walks forward and stays up."""
    from app.policy_player import PolicyPlayer
    from core.jobs.run_dir import RunDir

    monkeypatch.setenv("SMP_DATA_DIR", str(tmp_path / "no-corpus"))
    monkeypatch.chdir(tmp_path)
    player = PolicyPlayer(RunDir(DEMO / "runs" / "imitation_walk").latest_checkpoint())
    try:
        assert player.task == "imitation" and player.reward is not None, player.note
        start = player.qpos()[:3].copy()
        samples = [player.step() for _ in range(90)]  # 3 s
        end = player.qpos()[:3]
        assert min(float(s.qpos[2]) for s in samples) > 0.6  # the pelvis never drops: no fall
        assert np.linalg.norm(end[:2] - start[:2]) > 1.5  # walked (~0.9 m/s), not stood
        assert all(s.r_smp is not None and 0 < s.r_smp <= 1 for s in samples[-5:])
    finally:
        player.close()


def test_readme_and_guide_commands_work_as_written():
    """Every ```sh command of the README and the user guide, run in a scratch copy of the project
    as a user without the shared corpus would (scripts/check_docs.py); long ones must be running
    cleanly when stopped."""
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "check_docs.py"), "README.md", "docs/guide.md",
                        "--budget", "15"], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    lines = r.stdout.splitlines()
    assert not [ln for ln in lines if ln.startswith("FAILED")] and any(ln.startswith("ok ") for ln in lines)


@pytest.mark.gl
def test_fresh_studio_offers_the_demo_and_plays_it_on_one_click(qtbot, tmp_path):
    """A first session (no settings, no runs of one's own): the checkpoint browser lists the demo
    first, expanded and selected, so one click on Play plays it with live SDS and reward plots."""
    from app.studio import make_window, studio_settings

    w = make_window(studio_settings(tmp_path / "fresh.ini"), tmp_path / "runs")
    qtbot.addWidget(w)
    w.checkpoints.set_root(tmp_path / "runs")
    top = w.checkpoints.tree.topLevelItem(0)
    assert top.text(0) == "demo/imitation_walk" and top.isExpanded()  # the walking one comes first
    assert w.checkpoints.tree.currentItem() is top.child(0)
    w.resize(1200, 800)
    w.show()
    qtbot.waitExposed(w)
    w.docks["Checkpoints"].raise_()
    w.checkpoints.play_button.click()
    qtbot.waitUntil(lambda: w.policy is not None or bool(w.last_error), timeout=60000)  # loads in the background
    assert w.policy is not None and w.policy.reward is not None, w.last_error
    qtbot.waitUntil(lambda: w.policy.steps >= 15, timeout=60000)
    w.plots.reward_plot.redraw()
    _, y = w.plots.reward_plot.buffer.get("r_smp")
    assert len(y) >= 15 and np.isfinite(y).all()
    shot = tmp_path / "first_run.png"
    assert w.grab().save(str(shot)) and shot.stat().st_size > 20_000
    w.stop_policy()
    w.close()


@pytest.mark.gl
def test_run_command_opens_the_studio_playing_the_demo(tmp_path):
    """The README's run command (scripts/run), as a new user without the corpus or settings, asked to
    play the demo, screenshot the window and quit."""
    import os

    from PIL import Image

    env = dict(os.environ, HOME=str(tmp_path / "home"), XDG_CONFIG_HOME=str(tmp_path / "home" / ".config"),
               SMP_DATA_DIR=str(tmp_path / "no-corpus"), SMP_RUNS_DIR=str(tmp_path / "runs"))
    shot = tmp_path / "studio.png"
    r = subprocess.run([str(ROOT / "scripts" / "run"), "studio", "--play", "demo", "--quit-after", "8",
                        "--screenshot", str(shot)], capture_output=True, text=True, timeout=240, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "playing" in r.stdout and "demo/runs/imitation_walk" in r.stdout and "error" not in r.stderr.lower()
    img = np.asarray(Image.open(shot).convert("RGB"), dtype=float)
    assert img.shape[0] > 400 and img.shape[1] > 600 and img.std() > 20  # a drawn window, not a blank one


def test_playback_starts_an_rsi_run_from_its_clips(tmp_path):
    """An imitation policy trained from reference states is played from reference states too."""
    from app.policy_player import PolicyPlayer
    from core.jobs.run_dir import RunDir
    from core.rl.config import TrainerConfig
    from core.rl.trainer import train

    ds = tmp_path / "walk.toml"
    ds.write_text('name = "walk"\n[[clips]]\nfile = "embedded:humanoid3d_walk.txt"\n')
    cfg = TrainerConfig(out=str(tmp_path / "run"), task="imitation", reward="none", iterations=1, num_envs=4,
                        rollout_steps=8, threads=1, state_init="reference", motion_dataset=str(ds),
                        ppo=dict(actor_hidden=[16], critic_hidden=[16]))
    train(cfg)
    player = PolicyPlayer(RunDir(cfg.out).latest_checkpoint())
    assert player.env.state_init is not None, player.note
    q = player.qpos()
    rest = np.asarray(player.env.model.qpos0)[:len(q)]
    assert np.abs(q[7:] - rest[7:]).max() > 0.05  # mid-walk joint angles, not the rest pose
