"""The env's cached feature history equals the one feature function on the env's own frames."""
from __future__ import annotations

import numpy as np
import pytest

from core.motion.features import WINDOW, window_features
from core.sim.vec_env import VecEnv


@pytest.mark.parametrize("task,global_obs", [("steering", False), ("imitation", True)])
def test_cached_windows_equal_window_features(task, global_obs):
    """A reference history kept here from ``env.frame`` alone: each step shifts in the new frame;
    an env that finished (and was reset) restarts as 10 copies of its first frame. In the heading
    frame and, with ``global_obs``, in world axes."""
    n = 5
    frame = "world" if global_obs else "heading"
    env = VecEnv(n, task, seed=2, global_obs=global_obs)
    assert env.feature_layout.frame == frame
    env.reset()
    rep = lambda a: np.repeat(a[:, None], WINDOW, axis=1).copy()  # noqa: E731
    f = env.frame
    ref = [rep(f.body_pos), rep(f.body_rot), rep(f.root_vel), rep(f.root_ang)]
    rng = np.random.default_rng(1)
    resets = 0
    for _ in range(40):  # includes falls and auto-resets
        _, _, term, trunc, info = env.step(rng.uniform(-1, 1, (n, 28)))
        f, done = env.frame, term | trunc
        resets += int(done.sum())
        for h, v in zip(ref, (f.body_pos, f.body_rot, f.root_vel, f.root_ang)):
            h[:, :-1] = h[:, 1:].copy()
            h[:, -1] = v
            h[done] = rep(v[done])
        want = window_features(env.spec, *ref, frame=frame)
        np.testing.assert_allclose(env.history.windows(), want, rtol=0, atol=1e-10)
        live = ~done  # the windows handed out are those before the resets
        np.testing.assert_allclose(info["windows"][live], want[live].astype(np.float32), rtol=1e-6, atol=1e-6)
    assert resets > 0
