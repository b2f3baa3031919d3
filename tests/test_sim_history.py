"""The env's cached feature history equals the one feature function on the same states."""
from __future__ import annotations

import numpy as np

from core.sim.vec_env import VecEnv


def test_cached_windows_equal_window_features():
    env = VecEnv(5, "steering", seed=2)
    env.reset()
    rng = np.random.default_rng(1)
    for _ in range(25):  # includes falls and auto-resets
        env.step(rng.uniform(-1, 1, (5, 28)))
        np.testing.assert_allclose(env.history.windows(), env.history.reference_windows(), atol=1e-10)
