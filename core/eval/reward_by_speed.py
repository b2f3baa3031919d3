"""What the SMP reward pays a policy for, by how fast the policy moves.

The windows a policy makes in evaluation, binned by the root's mean horizontal speed over the
window: each bin's share of the windows, their mean ensemble SDS loss, and the mean SMP reward
they earn under the evaluated checkpoint's running loss means (as training paid them then). A
policy that stands because standing is what its prior pays best for shows it here: its still
windows score a lower loss, and so a higher reward, than its moving ones, however far below
the real clips both are. The keys are flat scalars, so the run record (docs/runs) keeps them.
"""
from __future__ import annotations

import math

import numpy as np

from core.motion.features import FeatureLayout

# (name, lowest speed, speed it stays below) in m/s: standing, shuffling or turning, walking and faster
SPEED_BINS = (("still", 0.0, 0.1), ("slow", 0.1, 0.8), ("moving", 0.8, math.inf))


def window_speed(windows: np.ndarray, layout: FeatureLayout) -> np.ndarray:
    """Mean horizontal root speed over each window's frames, ``(N,)`` m/s (either feature frame)."""
    v = np.asarray(windows)[..., layout.slice("root_vel")][..., :2]
    return np.linalg.norm(v, axis=-1).mean(axis=-1)


def reward_by_speed(reward, windows: np.ndarray, layout: FeatureLayout, with_reward: bool = True) -> dict:
    """``reward`` is a ``core.prior.reward.SMPReward`` holding the run's running means; it is not
    updated. ``with_reward`` False reports losses only (a run whose reward used other means)."""
    windows = np.asarray(windows, dtype=np.float32)
    out = {}
    if len(windows) == 0:
        for name, _, _ in SPEED_BINS:
            out |= {f"prior_windows_{name}": None, f"prior_sds_loss_{name}": None, f"prior_reward_{name}": None}
        return out
    scored = reward(windows, update=False)
    loss = scored.losses.mean(axis=1)
    finite = np.isfinite(loss)
    speed = window_speed(windows, layout)
    for name, lo, hi in SPEED_BINS:
        sel = (speed >= lo) & (speed < hi) & finite
        out[f"prior_windows_{name}"] = float(sel.sum() / max(finite.sum(), 1))
        out[f"prior_sds_loss_{name}"] = float(loss[sel].mean()) if sel.any() else None
        out[f"prior_reward_{name}"] = float(scored.rewards[sel].mean()) if sel.any() and with_reward else None
    return out
