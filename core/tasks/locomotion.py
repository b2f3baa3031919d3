"""Locomotion tasks: target speed, steering and target location (FACTS section 8).

Velocities are the root's finite difference over one control step, as in MimicKit.
"""
from __future__ import annotations

import numpy as np

from core.errors import ConfigError
from core.sim.frames import SimFrame
from core.tasks.base import Task, check_positive, check_range, yaw_rotate_xy
from core.tasks.markers import Marker
from core.tasks.registry import register


def _arrow(frame: SimFrame, env: int, d: np.ndarray, length: float, colour) -> Marker:
    p = frame.root_pos[env]
    return Marker("arrow", (float(p[0]), float(p[1]), 0.05), (float(length),),
                  (float(d[0]), float(d[1]), 0.0), colour)


@register
class TargetSpeed(Task):
    """Run along world +x at a target speed v* drawn from ``speed_range`` (paper: [1.2, 6.8] m/s).

    reward = exp(-scale * (v* - v_x)^2), v_x the root's forward (+x) velocity; scale 0.25.
    goal obs (2) = v* * x_hat in the heading frame.
    """

    name = "target_speed"
    goal_dim = 2

    def __init__(self, speed_range=(1.2, 6.8), resample_seconds=(5.0, 10.0), scale: float = 0.25):
        super().__init__()
        self.speed_range = check_range("target_speed.speed_range", speed_range, 0.0, 20.0)
        self.resample_seconds = check_range("target_speed.resample_seconds", resample_seconds, 1e-3)
        self.scale = check_positive("target_speed.scale", scale)

    @classmethod
    def settings(cls):
        return ["speed_range", "resample_seconds", "scale"]

    def bind(self, num_envs):
        super().bind(num_envs)
        self.target = np.zeros(num_envs)

    def _sample_goals(self, env_ids, frame, rng):
        self.target[env_ids] = rng.uniform(*self.speed_range, len(env_ids))

    def observe(self, frame):
        v = np.stack([self.target, np.zeros_like(self.target)], axis=-1)
        return yaw_rotate_xy(v, frame)

    def reward(self, frame):
        vx = frame.root_vel_fd()[:, 0]
        return np.exp(-self.scale * (self.target - vx) ** 2)

    def speed_goal(self, frame):
        return self.target.copy(), frame.root_vel_fd()[:, 0]

    def markers(self, frame, env):
        return [_arrow(frame, env, np.array([1.0, 0.0]), 0.2 * self.target[env], (0.2, 0.8, 0.3, 1.0))]


@register
class Steering(Task):
    """Move in direction d at speed s while facing f (= d), both redrawn every ``resample_seconds``.

    reward = 0.7 * exp(-0.5 * |s d - v_xy|^2) * [v_xy . d > 0] + 0.3 * max(0, f . facing_xy)
    goal obs (5) = d in the heading frame (2), s (1), f in the heading frame (2).
    """

    name = "steering"
    goal_dim = 5

    def __init__(self, speed_range=(0.5, 5.0), resample_seconds=(4.0, 7.0), random_facing: bool = False):
        super().__init__()
        self.speed_range = check_range("steering.speed_range", speed_range, 0.0, 20.0)
        self.resample_seconds = check_range("steering.resample_seconds", resample_seconds, 1e-3)
        if not isinstance(random_facing, bool):
            raise ConfigError(f"steering.random_facing must be true or false, got {random_facing!r}")
        self.random_facing = random_facing

    @classmethod
    def settings(cls):
        return ["speed_range", "resample_seconds", "random_facing"]

    def bind(self, num_envs):
        super().bind(num_envs)
        self.direction = np.tile([1.0, 0.0], (num_envs, 1))
        self.facing = self.direction.copy()
        self.speed = np.zeros(num_envs)

    def _sample_goals(self, env_ids, frame, rng):
        n = len(env_ids)
        a = rng.uniform(-np.pi, np.pi, n)
        self.direction[env_ids] = np.stack([np.cos(a), np.sin(a)], -1)
        if self.random_facing:
            b = rng.uniform(-np.pi, np.pi, n)
            self.facing[env_ids] = np.stack([np.cos(b), np.sin(b)], -1)
        else:
            self.facing[env_ids] = self.direction[env_ids]
        self.speed[env_ids] = rng.uniform(*self.speed_range, n)

    def observe(self, frame):
        return np.concatenate([yaw_rotate_xy(self.direction, frame), self.speed[:, None],
                               yaw_rotate_xy(self.facing, frame)], axis=-1)

    def reward(self, frame):
        v = frame.root_vel_fd()[:, :2]
        err = np.sum((self.speed[:, None] * self.direction - v) ** 2, axis=-1)
        vel_r = np.exp(-0.5 * err) * (np.sum(v * self.direction, axis=-1) > 0)
        face_r = np.maximum(0.0, np.sum(self.facing * frame.facing_xy(), axis=-1))
        return 0.7 * vel_r + 0.3 * face_r

    def speed_goal(self, frame):
        return self.speed.copy(), np.sum(frame.root_vel_fd()[:, :2] * self.direction, axis=-1)

    def markers(self, frame, env):
        return [_arrow(frame, env, self.direction[env], 0.3 * self.speed[env], (0.2, 0.8, 0.3, 1.0)),
                _arrow(frame, env, self.facing[env], 0.5, (0.9, 0.8, 0.2, 1.0))]


@register
class TargetLocation(Task):
    """Reach a target xy drawn at distance U(distance_range) and angle U[0, 2pi) around the root.

    With Δ = target - root_xy, d = Δ/|Δ|, v the root velocity and weights w normalized to sum 1:
    reward = w_pos exp(-0.5 |Δ|^2) + w_vel exp(-4 max(0, 1 - v.d)^2) [v.d > 0] + w_face max(0, d.facing);
    the velocity and facing terms are 1 once |Δ|^2 < 0.5. SMP weights (default): 1, 0, 0.
    goal obs (2) = Δ in the heading frame.
    """

    name = "target_location"
    goal_dim = 2

    def __init__(self, distance_range=(1.0, 10.0), resample_seconds=(5.0, 10.0), weights=(1.0, 0.0, 0.0),
                 target_speed: float = 1.0):
        super().__init__()
        self.distance_range = check_range("target_location.distance_range", distance_range, 0.0, 1000.0)
        self.resample_seconds = check_range("target_location.resample_seconds", resample_seconds, 1e-3)
        try:
            w = np.asarray(weights, dtype=float)
        except (TypeError, ValueError, OverflowError):
            w = np.zeros(0)
        if w.shape != (3,) or not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
            raise ConfigError(f"target_location.weights must be 3 non-negative numbers (pos, vel, face) "
                              f"with a positive sum, got {weights!r}")
        self.weights = tuple(float(x) for x in w / w.sum())
        self.target_speed = check_positive("target_location.target_speed", target_speed)

    @classmethod
    def settings(cls):
        return ["distance_range", "resample_seconds", "weights", "target_speed"]

    def bind(self, num_envs):
        super().bind(num_envs)
        self.target = np.zeros((num_envs, 2))

    def _sample_goals(self, env_ids, frame, rng):
        n = len(env_ids)
        r = rng.uniform(*self.distance_range, n)
        a = rng.uniform(0.0, 2 * np.pi, n)
        self.target[env_ids] = frame.root_pos[:, :2] + r[:, None] * np.stack([np.cos(a), np.sin(a)], -1)

    def observe(self, frame):
        return yaw_rotate_xy(self.target - frame.root_pos[:, :2], frame)

    def reward(self, frame):
        delta = self.target - frame.root_pos[:, :2]
        d2 = np.sum(delta ** 2, axis=-1)
        d = delta / np.maximum(np.sqrt(d2), 1e-6)[:, None]
        vd = np.sum(frame.root_vel_fd()[:, :2] * d, axis=-1) / self.target_speed
        vel_r = np.exp(-4.0 * np.maximum(0.0, 1.0 - vd) ** 2) * (vd > 0)
        face_r = np.maximum(0.0, np.sum(d * frame.facing_xy(), axis=-1))
        near = d2 < 0.5
        vel_r = np.where(near, 1.0, vel_r)
        face_r = np.where(near, 1.0, face_r)
        wp, wv, wf = self.weights
        return wp * np.exp(-0.5 * d2) + wv * vel_r + wf * face_r

    def success(self, frame):
        return np.sum((self.target - frame.root_pos[:, :2]) ** 2, axis=-1) < 0.5

    def markers(self, frame, env):
        t = self.target[env]
        return [Marker("disc", (float(t[0]), float(t[1]), 0.01), (0.3,), None, (0.9, 0.2, 0.2, 1.0))]
