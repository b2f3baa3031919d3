"""Speed tracking by goal speed: the bins, the steps they count, and what evaluation reports."""
import math

import numpy as np
import pytest

from core.eval.speed_tracking import SpeedTracking
from core.rl.trainer import train
from test_rl import _cfg


def test_bins_count_only_live_finite_steps_and_the_top_goal_falls_in_the_last_bin():
    t = SpeedTracking((1.0, 5.0), num_bins=2)  # bins [1, 3) and [3, 5]
    t.add(goal=np.array([1.0, 2.0, 3.0, 5.0]), speed=np.array([0.5, 1.5, 2.0, 4.0]),
          reward=np.array([0.1, 0.2, 0.3, 0.4]), live=np.array([True, True, True, True]))
    t.add(goal=np.array([2.0, 4.0, 4.0, 1.5]), speed=np.array([9.0, np.nan, 3.0, 1.0]),
          reward=np.array([0.9, 0.9, 0.5, 0.6]), live=np.array([False, True, True, True]))
    out = t.report()
    assert out["speed_tracking_bins"] == 2
    assert (out["speed_tracking_0_goal_low"], out["speed_tracking_0_goal_high"]) == (1.0, 3.0)
    assert (out["speed_tracking_1_goal_low"], out["speed_tracking_1_goal_high"]) == (3.0, 5.0)
    # bin 0: goals 1, 2, 1.5 (the ended episode's step with goal 2 and speed 9 is not counted)
    assert out["speed_tracking_0_speed"] == pytest.approx(np.mean([0.5, 1.5, 1.0]))
    assert out["speed_tracking_0_speed_std"] == pytest.approx(np.std([0.5, 1.5, 1.0]))
    assert out["speed_tracking_0_task_reward"] == pytest.approx(np.mean([0.1, 0.2, 0.6]))
    # bin 1: goals 3, 5 (the top edge) and 4 (the other 4 has no finite speed)
    assert out["speed_tracking_1_speed"] == pytest.approx(np.mean([2.0, 4.0, 3.0]))
    assert out["speed_tracking_1_task_reward"] == pytest.approx(np.mean([0.3, 0.4, 0.5]))
    assert out["speed_tracking_0_share"] == pytest.approx(0.5) and out["speed_tracking_1_share"] == pytest.approx(0.5)


def test_an_empty_bin_reports_no_speed():
    t = SpeedTracking((0.0, 10.0), num_bins=5)
    t.add(np.array([0.5]), np.array([0.4]), np.array([1.0]), np.array([True]))
    out = t.report()
    assert out["speed_tracking_0_share"] == 1.0 and out["speed_tracking_4_share"] == 0.0
    assert out["speed_tracking_4_speed"] is None and out["speed_tracking_4_task_reward"] is None
    assert SpeedTracking((1.0, 2.0)).report()["speed_tracking_0_speed"] is None  # nothing added
    with pytest.raises(ValueError, match="speed range"):
        SpeedTracking((2.0, 1.0))


def test_evaluation_of_a_policy_that_cannot_run_shows_it_in_every_bin(tmp_path):
    """An untrained policy on target speed, simulated from walking starts: it goes nowhere near
    1.2-6.8 m/s, so the speed it reaches stays low in every bin and it earns far more reward where
    the goal is slow."""
    from core.rl.evaluate import evaluate

    ds = tmp_path / "walk.toml"  # starts at random times of a walk: the episodes end at different steps
    ds.write_text('name = "walk"\n[[clips]]\nfile = "embedded:humanoid3d_walk.txt"\n')
    cfg = _cfg(tmp_path / "run", reward="none", iterations=1, episode_seconds=2.0, state_init="reference",
               motion_dataset=str(ds), task_config={"speed_range": [1.2, 6.8]})
    train(cfg)
    out = evaluate(cfg.out, episodes=8, num_envs=4)
    assert out["speed_tracking_bins"] == 5
    assert out["speed_tracking_0_goal_low"] == 1.2 and out["speed_tracking_4_goal_high"] == 6.8
    shares = [out[f"speed_tracking_{i}_share"] for i in range(5)]
    assert sum(shares) == pytest.approx(1.0)
    filled = [i for i in range(5) if out[f"speed_tracking_{i}_speed"] is not None]
    slow, fast = filled[0], filled[-1]
    assert fast - slow >= 2, out  # 8 goals drawn over 5 bins: some at least two bins apart
    # every step of the episodes counted, each once, the last (the fall) read before its reset
    assert out["speed_tracking_steps"] == round(out["episode_length"] * out["episodes"])
    for i in filled:
        assert abs(out[f"speed_tracking_{i}_speed"]) < 2.0 and out[f"speed_tracking_{i}_speed_std"] < 2.0
    # exp(-0.25 (v* - v)^2) at v ~ 0: the slow goals pay several times what goals 2.2 m/s faster do
    assert out[f"speed_tracking_{slow}_task_reward"] > 3 * out[f"speed_tracking_{fast}_task_reward"]
    assert 0 <= out["fall_within_1s_rate"] <= out["fall_rate"] <= 1


def test_steering_is_tracked_over_its_own_speed_range_and_getup_not_at_all(tmp_path):
    from core.rl.evaluate import evaluate

    cfg = _cfg(tmp_path / "steer", task="steering", reward="none", iterations=1, episode_seconds=1.0)
    train(cfg)
    out = evaluate(cfg.out, episodes=4, num_envs=4)
    assert out["speed_tracking_0_goal_low"] == 0.5 and out["speed_tracking_4_goal_high"] == 5.0
    assert math.isclose(sum(out[f"speed_tracking_{i}_share"] for i in range(5)), 1.0)
    cfg = _cfg(tmp_path / "getup", task="getup", reward="none", iterations=1, episode_seconds=0.5,
               task_config={"fallen_count": 8})
    train(cfg)
    assert not any(k.startswith("speed_tracking") for k in evaluate(cfg.out, episodes=2, num_envs=2))
