"""A gymnasium ``VectorEnv`` face on ``VecEnv``, so other RL libraries can drive the humanoid.

Finished sub-environments reset within the same ``step`` (gymnasium's SAME_STEP autoreset
mode): the returned observation of such an env is its first new observation, and
``info["final_obs"]`` / ``info["_final_obs"]`` carry the last observation of the episode,
as gymnasium documents for that mode. The prior's feature windows come along in
``info["windows"]`` for users who add an SMP reward of their own.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from core.sim.vec_env import VecEnv


class GymVecEnv(VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 16, task: str = "imitation", **kwargs):
        self.env = VecEnv(num_envs, task, **kwargs)
        self.num_envs = self.env.num_envs
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (self.env.obs_size,), np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (self.env.num_actions,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed)
        return obs.astype(np.float32), info

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(np.asarray(actions, dtype=np.float64))
        done = np.asarray(terminated) | np.asarray(truncated)
        out = dict(info)
        if "final_obs" in info:
            final = np.asarray(info["final_obs"])
            objs = np.empty(self.num_envs, dtype=object)
            for i in np.flatnonzero(done):
                objs[i] = final[i].astype(np.float32)
            out["final_obs"] = objs
            out["_final_obs"] = done
        return (obs.astype(np.float32), np.asarray(reward, dtype=np.float64), np.asarray(terminated, dtype=bool),
                np.asarray(truncated, dtype=bool), out)

    def close_extras(self, **kwargs) -> None:
        self.env.close()
