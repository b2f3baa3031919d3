"""The imitation metric: slope-limited DTW alignment and the body-position tracking error."""
from __future__ import annotations

import numpy as np
import pytest


def test_dtw_known_sequences():
    from core.rl.dtw import slope_limited_mean_cost as align

    a = np.array([0.0, 1.0, 2.0, 3.0])
    b = np.array([0.0, 0.0, 1.0, 2.0, 2.0, 3.0])
    assert align(np.abs(a[:, None] - b[None, :])) == 0.0  # end to end, the reference advancing 2, 1, 2
    c = np.abs(np.array([0.0, 1.0])[:, None] - np.array([1.0, 1.0])[None, :])
    assert align(c) == pytest.approx(0.5)
    # Subsequence: [5, 6] is found inside [0, 5, 6, 9] at zero cost.
    c = np.abs(np.array([5.0, 6.0])[:, None] - np.array([0.0, 5.0, 6.0, 9.0])[None, :])
    assert align(c, subsequence=True) == 0.0 and align(c) > 0


def test_tracking_error_of_a_clip_against_itself_is_zero():
    from core.character.humanoid import humanoid
    from core.rl.dtw import tracking_error

    spec = humanoid()
    rng = np.random.default_rng(0)
    T, B = 40, spec.num_bodies
    pos = rng.normal(size=(T, B, 3))
    rot = np.tile([1.0, 0, 0, 0], (T, B, 1))
    shifted = pos + np.array([3.0, -2.0, 0.0])  # translation does not count
    assert tracking_error(shifted[7:30], rot[7:30], pos, rot) == pytest.approx(0.0, abs=1e-9)
    assert tracking_error(pos, rot, pos + rng.normal(size=pos.shape) * 0.1, rot) > 0.01


def test_the_tracking_alignment_does_not_let_a_held_pose_match_a_moving_clip():
    """The paper's DTW (Sakoe and Chiba) limits the warping slope. Unlimited, a character holding one
    of the clip's poses for the whole episode scored 0.000 m against a walk (all its frames aligned
    to that one frame); limited to [1/2, 2], it pays for the motion it skips, while a copy of the clip
    played at 0.6x or 1.6x its pace, or from another phase, still scores (near) zero."""
    from core.character.humanoid import humanoid
    from core.rl.dtw import slope_limited_mean_cost, tracking_error

    a = np.zeros(4)  # a query that never moves against a reference that does
    ramp = np.arange(8.0)
    c = np.abs(a[:, None] - ramp[None, :])
    assert slope_limited_mean_cost(c, subsequence=True) == pytest.approx((0 + 0 + 1 + 1) / 4)  # at 0, hold, step, hold
    assert slope_limited_mean_cost(np.abs(ramp[::2][:, None] - ramp[None, :7])) == 0.0  # 2x pace, end to end
    assert slope_limited_mean_cost(np.abs(ramp[:3][:, None] - ramp[None, :])) == np.inf  # 3:8 is beyond 2:1
    one = np.array([[0.0], [1.0], [5.0]])  # one reference frame: a query of 3 would have to hold twice
    assert slope_limited_mean_cost(one) == np.inf and slope_limited_mean_cost(one, subsequence=True) == np.inf
    assert slope_limited_mean_cost(one[:2]) == pytest.approx(0.5)

    spec = humanoid()
    T, B = 60, spec.num_bodies
    phase = 2 * np.pi * np.arange(T) / 30  # a 1 s cycle at 30 Hz
    swing = np.stack([np.sin(phase + k) for k in range(B)], axis=1)  # (T, B): each body on its own phase
    pos = np.zeros((T, B, 3))
    pos[:, 1:, 0] = 0.3 * swing[:, 1:]
    pos[:, 1:, 2] = np.linspace(-0.8, 0.6, B - 1)
    rot = np.tile([1.0, 0, 0, 0], (T, B, 1))
    held = tracking_error(np.repeat(pos[5:6], 90, 0), np.repeat(rot[5:6], 90, 0), pos, rot)
    assert held > 0.05  # unlimited DTW: 0.0
    for pace in (0.6, 1.6):  # the clip resampled to another pace (linear interpolation of the cycle)
        t = np.arange(90) * pace % 30
        lo, w = t.astype(int), (t % 1)[:, None, None]
        fast = pos[lo] * (1 - w) + pos[lo + 1] * w
        assert tracking_error(fast, np.tile([1.0, 0, 0, 0], (90, B, 1)), pos, rot) < 0.1 * held, pace
    assert tracking_error(pos[13:50], rot[13:50], pos, rot) == pytest.approx(0.0, abs=1e-9)
