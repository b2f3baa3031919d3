"""What the SMP reward pays a policy for, by speed: the windows binned, losses and rewards per bin."""
import shutil

import numpy as np
import pytest

from core.rl.config import TrainerConfig
from core.rl.trainer import train
from test_rl import TINY_PPO, _save_tiny_prior


def test_bins_split_real_walking_from_its_held_poses(shared_data, tmp_path):
    from core.character.humanoid import humanoid
    from core.diffusion import perturb
    from core.diffusion.checkpoint import load_prior
    from core.eval.reward_by_speed import SPEED_BINS, reward_by_speed, window_speed
    from core.motion.features import feature_layout
    from core.motion.loaders import load_any
    from core.prior.reward import SMPReward

    spec = humanoid()
    walk = load_any(shared_data / "motions/deepmimic/motions/humanoid3d_walk.txt", spec, None)
    real, held = perturb.real_windows(walk, spec, stride=3), perturb.held_pose(walk, spec, stride=3)
    layout = feature_layout(spec)
    assert np.all(window_speed(held, layout) == 0.0) and np.median(window_speed(real, layout)) > 0.8
    prior = load_prior(_save_tiny_prior(tmp_path / "p.safetensors"))
    reward = SMPReward(prior, seed=0)
    reward.mu = np.array([2.0, 1.5, 1.0])  # running means as a trained run leaves them
    windows = np.concatenate([real, held])
    out = reward_by_speed(reward, windows, layout)
    assert reward.count == 0 and list(reward.mu) == [2.0, 1.5, 1.0]  # judged, not recorded
    assert sum(out[f"prior_windows_{b}"] for b, _, _ in SPEED_BINS) == pytest.approx(1.0)
    assert out["prior_windows_still"] == pytest.approx(len(held) / len(windows), abs=1e-9)
    # Each bin's numbers are its own windows', scored as the reward scores them (same draw: same seed).
    again = SMPReward(prior, seed=0)
    again.mu = reward.mu.copy()
    scored = again(windows, update=False)
    still = np.arange(len(windows)) >= len(real)
    assert out["prior_sds_loss_still"] == pytest.approx(scored.losses[still].mean())
    assert out["prior_reward_still"] == pytest.approx(scored.rewards[still].mean())
    assert 0 <= out["prior_reward_moving"] <= 1
    quiet = reward_by_speed(SMPReward(prior, seed=0), held, layout, with_reward=False)
    assert quiet["prior_reward_still"] is None and quiet["prior_windows_moving"] == 0.0
    assert quiet["prior_sds_loss_moving"] is None and quiet["prior_sds_loss_still"] > 0
    empty = reward_by_speed(reward, np.zeros((0, 10, 114)), layout)
    assert set(empty.values()) == {None}


def test_evaluation_reports_what_the_reward_paid_and_the_record_keeps_it(tmp_path):
    from core.jobs.run_record import collect_records
    from core.rl.evaluate import evaluate

    prior = str(_save_tiny_prior(tmp_path / "prior.safetensors"))
    cfg = TrainerConfig(out=str(tmp_path / "runs" / "speed"), task="target_speed", num_envs=4, rollout_steps=8,
                        iterations=1, threads=1, prior=prior, episode_seconds=2.0, ppo=dict(TINY_PPO))
    train(cfg)
    out = evaluate(cfg.out, episodes=4, num_envs=4)
    shares = [out[f"prior_windows_{b}"] for b in ("still", "slow", "moving")]
    assert sum(shares) == pytest.approx(1.0)
    for b in ("still", "slow", "moving"):
        if out[f"prior_windows_{b}"]:
            assert out[f"prior_sds_loss_{b}"] > 0 and 0 <= out[f"prior_reward_{b}"] <= 1
    recs = collect_records(tmp_path / "runs", tmp_path / "records")[0]
    assert recs["speed"]["evals"][-1]["prior_windows_still"] == out["prior_windows_still"]
    from script_helpers import load_script

    page = load_script("make_results").reward_by_speed_section(recs)
    row = next(line for line in page.splitlines() if line.startswith("| `speed` | 1 |"))
    cells = [c.strip() for c in row.strip("|").split("|")[2:]]
    for b, c in zip(("still", "slow", "moving"), cells):
        share = out[f"prior_windows_{b}"]
        want = f"{share:.0%}: {out[f'prior_sds_loss_{b}']:.3f}, r {out[f'prior_reward_{b}']:.3f}" if share else "none"
        assert c == want, (b, row)
    # A run whose prior is gone is still evaluated; the diagnostic says why it is missing.
    shutil.move(prior, tmp_path / "elsewhere.safetensors")
    gone = evaluate(cfg.out, episodes=2, num_envs=2, write=False)
    assert gone["normalized_task_return"] is not None and "prior_windows_still" not in gone
    assert gone["prior_by_speed"].startswith("skipped:") and "prior.safetensors" in gone["prior_by_speed"]
    # A run that starts its episodes from its prior's samples cannot be evaluated without it: said plainly.
    shutil.move(tmp_path / "elsewhere.safetensors", prior)
    gsi = TrainerConfig(**{**cfg.to_dict(), "out": str(tmp_path / "runs" / "gsi"), "state_init": "gsi",
                           "gsi_size": 16})
    train(gsi)
    shutil.move(prior, tmp_path / "elsewhere.safetensors")
    from core.errors import DataError

    with pytest.raises(DataError, match=r'gsi.*state_init = "gsi"\), and the prior cannot be loaded:.*prior'):
        evaluate(gsi.out, episodes=2, num_envs=2, write=False)
    none = TrainerConfig(**{**cfg.to_dict(), "out": str(tmp_path / "runs" / "none"), "reward": "none"})
    train(none)
    assert not any(k.startswith("prior_") for k in evaluate(none.out, episodes=2, num_envs=2, write=False))
