"""Getup: start lying on the ground (settled fallen states) and stand up to a root height.

Every body may touch the floor and there is no head-height test, so the only ending is the
time limit (10 s by default).
"""
from __future__ import annotations

import numpy as np

from core.character.humanoid import BODY_NAMES
from core.errors import ConfigError
from core.tasks.base import Task, check_positive, check_range
from core.tasks.markers import Marker
from core.tasks.registry import register
from core.values import is_int


@register
class Getup(Task):
    """reward = exp(-10 * max(0, h* - h_root)^2), h* = ``target_height`` (paper: 0.8 m); 1 once up.

    success = root height >= h*. Goal obs: none. A fraction ``fallen_prob`` of episodes start
    from fallen states (``core.sim.state_init.fallen_states``); the rest stand.
    """

    name = "getup"
    goal_dim = 0
    allowed_contact_bodies = BODY_NAMES
    min_head_height = None
    episode_seconds = 10.0

    def __init__(self, target_height: float = 0.8, fallen_prob: float = 1.0, fallen_count: int = 64,
                 fallen_seed: int = 0, episode_seconds: float = 10.0):
        super().__init__()
        self.target_height = check_range("getup.target_height", (target_height, target_height), 0.2, 1.5)[0]
        self.fallen_prob = check_range("getup.fallen_prob", (fallen_prob, fallen_prob), 0.0, 1.0)[0]
        if not is_int(fallen_count) or fallen_count < 1:
            raise ConfigError(f"getup.fallen_count must be an integer >= 1, got {fallen_count!r}")
        self.fallen_count = fallen_count
        if not is_int(fallen_seed) or fallen_seed < 0:
            raise ConfigError(f"getup.fallen_seed must be an integer >= 0, got {fallen_seed!r}")
        self.fallen_seed = fallen_seed
        self.episode_seconds = check_positive("getup.episode_seconds", episode_seconds)
        self._fallen = None

    @classmethod
    def settings(cls):
        return ["target_height", "fallen_prob", "fallen_count", "fallen_seed", "episode_seconds"]

    def initial_states(self, env_ids, rng):
        from core.sim.state_init import fallen_states

        if self.fallen_prob <= 0:
            return None
        if self._fallen is None:
            self._fallen = fallen_states(self.fallen_count, self.fallen_seed)
        idx = rng.integers(0, len(self._fallen), len(env_ids))
        init = self._fallen.take(idx)
        stand = rng.random(len(env_ids)) >= self.fallen_prob
        if stand.any():
            from core.character.humanoid import humanoid  # noqa: F401  (rest pose = MJCF qpos0)
            import mujoco
            model = mujoco.MjModel.from_xml_path(str(humanoid().mjcf_path))
            init.qpos[stand] = np.array(model.qpos0)
            init.qvel[stand] = 0.0
        return init

    def reward(self, frame):
        gap = np.maximum(0.0, self.target_height - frame.root_pos[:, 2])
        return np.exp(-10.0 * gap ** 2)

    def success(self, frame):
        return frame.root_pos[:, 2] >= self.target_height

    def markers(self, frame, env):
        p = frame.root_pos[env]
        return [Marker("disc", (float(p[0]), float(p[1]), float(self.target_height)), (0.25,), None,
                       (0.2, 0.6, 0.9, 0.5), "target height")]
