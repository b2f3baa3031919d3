"""Object carry: walk to a real box, pick it up and bring it to a target spot on the floor."""
from __future__ import annotations

import numpy as np

from core.geom import quat
from core.sim.scene import SceneObject
from core.tasks.base import ObjectReset, Task, check_positive, check_range, yaw_rotate_xy
from core.tasks.markers import Marker
from core.tasks.registry import register

BOX = "box"


@register
class Carry(Task):
    """With b the box centre, p the root, g the target xy and h* = ``carry_height``:

    reward = 0.2 exp(-0.5 |p_xy - b_xy|^2)                       (walk to the box)
           + 0.2 exp(-10 max(0, h* - b_z)^2)  (1 once |b_xy - g| < 0.2: put down)  (hold it up)
           + 0.6 exp(-0.5 |b_xy - g|^2)                          (bring it to the target)
    success = |b_xy - g| < 0.2 m and the box resting on the floor.
    goal obs (11) = b - p (3) and the box rotation tan-norm (6) in the heading frame, g - p_xy (2).
    """

    name = "carry"
    goal_dim = 11

    def __init__(self, box_distance=(1.0, 5.0), target_distance=(1.0, 5.0), box_size: float = 0.4,
                 box_mass: float = 5.0, carry_height: float = 0.9):
        super().__init__()
        self.box_distance = check_range("carry.box_distance", box_distance, 0.5, 50.0)
        self.target_distance = check_range("carry.target_distance", target_distance, 0.5, 50.0)
        self.box_size = check_range("carry.box_size", (box_size, box_size), 0.05, 2.0)[0]
        self.box_mass = check_positive("carry.box_mass", box_mass)
        self.carry_height = check_range("carry.carry_height", (carry_height, carry_height), 0.0, 2.0)[0]
        half = 0.5 * self.box_size
        self.objects = (SceneObject(BOX, "box", (half, half, half), self.box_mass, (0.7, 0.5, 0.3, 1.0),
                                    park=(50.0, 50.0, half)),)

    @classmethod
    def settings(cls):
        return ["box_distance", "target_distance", "box_size", "box_mass", "carry_height"]

    def bind(self, num_envs):
        super().bind(num_envs)
        self.target = np.zeros((num_envs, 2))

    def reset(self, env_ids, frame, rng):
        n = len(env_ids)
        a, b = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)
        box_xy = frame.root_pos[:, :2] + rng.uniform(*self.box_distance, n)[:, None] * np.stack([np.cos(a), np.sin(a)], -1)
        self.target[env_ids] = box_xy + rng.uniform(*self.target_distance, n)[:, None] * np.stack([np.cos(b), np.sin(b)], -1)
        pos = np.concatenate([box_xy, np.full((n, 1), 0.5 * self.box_size)], -1)
        rot = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), rng.uniform(-np.pi, np.pi, n))
        return [ObjectReset(BOX, np.asarray(env_ids), pos, np.zeros((n, 3)), rot)]

    def observe(self, frame):
        rel = frame.to_heading(frame.obj_pos[BOX] - frame.root_pos)
        rot = quat.to_tan_norm(quat.mul(frame.heading_inv(), frame.obj_rot[BOX]))
        return np.concatenate([rel, rot, yaw_rotate_xy(self.target - frame.root_pos[:, :2], frame)], -1)

    def reward(self, frame):
        b = frame.obj_pos[BOX]
        walk = np.exp(-0.5 * np.sum((frame.root_pos[:, :2] - b[:, :2]) ** 2, -1))
        d2 = np.sum((b[:, :2] - self.target) ** 2, -1)
        hold = np.where(d2 < 0.04, 1.0, np.exp(-10.0 * np.maximum(0.0, self.carry_height - b[:, 2]) ** 2))
        return 0.2 * walk + 0.2 * hold + 0.6 * np.exp(-0.5 * d2)

    def success(self, frame):
        b = frame.obj_pos[BOX]
        d2 = np.sum((b[:, :2] - self.target) ** 2, -1)
        return (d2 < 0.04) & (b[:, 2] < 0.5 * self.box_size + 0.05)

    def markers(self, frame, env):
        b, g = frame.obj_pos[BOX][env], self.target[env]
        return [Marker("box", tuple(float(x) for x in b), (0.5 * self.box_size,) * 3, None, (0.7, 0.5, 0.3, 1.0), "box"),
                Marker("disc", (float(g[0]), float(g[1]), 0.01), (0.3,), None, (0.2, 0.9, 0.3, 1.0), "target")]
