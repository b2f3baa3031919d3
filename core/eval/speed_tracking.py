"""How closely a policy holds the speed its goal asks for, by the speed asked.

A task with a speed goal (target speed, steering) names, per env and step, the goal speed and
the speed the character moves at along the goal's direction (``Task.speed_goal``). Evaluation
bins the steps by goal speed, equal bins over the task's speed range, and reports for each bin
its share of the steps, the mean and spread of the speed reached and the mean task reward. A
policy that walks at one pace whatever it is asked shows it as one speed across the bins, which
a single normalized return hides. The keys are flat scalars, so the run record (docs/runs)
keeps them.
"""
from __future__ import annotations

import numpy as np

NUM_BINS = 5


class SpeedTracking:
    """Accumulates (goal speed, speed reached, task reward) over the steps of an evaluation."""

    def __init__(self, speed_range: tuple[float, float], num_bins: int = NUM_BINS):
        lo, hi = (float(x) for x in speed_range)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi) or num_bins < 1:
            raise ValueError(f"speed range must be a finite (low, high) with low <= high, got {speed_range!r}")
        self.edges = np.linspace(lo, hi, num_bins + 1)
        self._goal: list[np.ndarray] = []
        self._speed: list[np.ndarray] = []
        self._reward: list[np.ndarray] = []

    def add(self, goal: np.ndarray, speed: np.ndarray, reward: np.ndarray, live: np.ndarray) -> None:
        """One step of all envs, read from the step's own frame (before the env resets an episode
        that ended on it; the env hands them over in its step info); only the envs in ``live`` count."""
        live = np.asarray(live, dtype=bool)
        self._goal.append(np.asarray(goal, dtype=np.float64)[live])
        self._speed.append(np.asarray(speed, dtype=np.float64)[live])
        self._reward.append(np.asarray(reward, dtype=np.float64)[live])

    def report(self) -> dict:
        goal = np.concatenate(self._goal) if self._goal else np.zeros(0)
        speed = np.concatenate(self._speed) if self._speed else np.zeros(0)
        reward = np.concatenate(self._reward) if self._reward else np.zeros(0)
        ok = np.isfinite(goal) & np.isfinite(speed) & np.isfinite(reward)
        goal, speed, reward = goal[ok], speed[ok], reward[ok]
        # the last bin keeps its upper edge: a goal drawn at the range's top belongs to it
        which = np.clip(np.searchsorted(self.edges, goal, side="right") - 1, 0, len(self.edges) - 2)
        out: dict = {"speed_tracking_bins": len(self.edges) - 1, "speed_tracking_steps": int(len(goal))}
        for i in range(len(self.edges) - 1):
            sel = which == i
            key = f"speed_tracking_{i}"
            out[f"{key}_goal_low"] = round(float(self.edges[i]), 6)
            out[f"{key}_goal_high"] = round(float(self.edges[i + 1]), 6)
            out[f"{key}_share"] = float(sel.sum() / max(len(goal), 1))
            out[f"{key}_speed"] = float(speed[sel].mean()) if sel.any() else None
            out[f"{key}_speed_std"] = float(speed[sel].std()) if sel.any() else None
            out[f"{key}_task_reward"] = float(reward[sel].mean()) if sel.any() else None
        return out
