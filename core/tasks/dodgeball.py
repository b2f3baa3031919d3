"""Dodgeball: a real MuJoCo ball is thrown at the character; being hit ends the episode.

Launch (paper: 20-25 m/s from up to 10 m; MimicKit uses 12-15 m/s from 8-10 m, which a
config can select): from distance U(distance_range) at a random azimuth and height
U(height_range), aimed at the torso plus N(0, aim_noise^2) noise, led by the torso velocity
times the flight time; the speed is the horizontal speed and vz is ballistic. Relaunched
every U(relaunch_seconds); between throws the ball is parked far away.
"""
from __future__ import annotations

import numpy as np

from core.sim.scene import SceneObject
from core.tasks.base import ObjectReset, Task, check_positive, check_range
from core.tasks.markers import Marker
from core.tasks.registry import register

GRAVITY = 9.81
BALL = "ball"


@register
class Dodgeball(Task):
    """reward = 0.9 * (1 - exp(-0.3 * |ball - root|)) + 0.1 * exp(-|v_root,xy|^2).

    goal obs (6) = ball position relative to the root and ball velocity, in the heading frame.
    Terminates when the ball touches any body of the character.
    """

    name = "dodgeball"
    goal_dim = 6

    def __init__(self, speed_range=(20.0, 25.0), distance_range=(8.0, 10.0), height_range=(0.5, 2.5),
                 relaunch_seconds=(1.0, 4.0), aim_noise: float = 0.1, radius: float = 0.1, mass: float = 0.5):
        super().__init__()
        self.speed_range = check_range("dodgeball.speed_range", speed_range, 0.1, 100.0)
        self.distance_range = check_range("dodgeball.distance_range", distance_range, 0.5, 50.0)
        self.height_range = check_range("dodgeball.height_range", height_range, 0.05, 10.0)
        self.relaunch_seconds = check_range("dodgeball.relaunch_seconds", relaunch_seconds, 1e-3)
        self.aim_noise = check_range("dodgeball.aim_noise", (aim_noise, aim_noise), 0.0, 2.0)[0]
        self.radius = check_positive("dodgeball.radius", radius)
        self.mass = check_positive("dodgeball.mass", mass)
        self.objects = (SceneObject(BALL, "sphere", (self.radius,), self.mass, (0.9, 0.2, 0.2, 1.0),
                                    park=(50.0, 50.0, self.radius)),)

    @classmethod
    def settings(cls):
        return ["speed_range", "distance_range", "height_range", "relaunch_seconds", "aim_noise", "radius", "mass"]

    def bind(self, num_envs):
        super().bind(num_envs)
        self.launch_time = np.zeros(num_envs)  # seconds until the next throw

    def _park(self, env_ids, frame):
        p = frame.root_pos[:, :2] + np.array([50.0, 50.0])
        pos = np.concatenate([p, np.full((len(env_ids), 1), self.radius)], -1)
        return ObjectReset(BALL, env_ids, pos, np.zeros((len(env_ids), 3)))

    def reset(self, env_ids, frame, rng):
        self.launch_time[env_ids] = rng.uniform(*self.relaunch_seconds, len(env_ids))
        return [self._park(env_ids, frame)]

    def update(self, frame, rng):
        self.launch_time -= frame.dt
        ids = np.flatnonzero(self.launch_time <= 0)
        if not len(ids):
            return []
        self.launch_time[ids] = rng.uniform(*self.relaunch_seconds, len(ids))
        return [self.launch(ids, frame.select(ids), rng)]

    def launch(self, env_ids, frame, rng, speed=None, distance=None, height=None, azimuth=None) -> ObjectReset:
        """Throw the ball at the torso of envs ``env_ids``; keyword values override the random draws."""
        n = len(env_ids)
        draw = lambda v, r: np.full(n, float(v)) if v is not None else rng.uniform(*r, n)  # noqa: E731
        s, d, h = draw(speed, self.speed_range), draw(distance, self.distance_range), draw(height, self.height_range)
        az = draw(azimuth, (0.0, 2 * np.pi))
        torso = frame.body_pos[:, 1]
        t_f = d / s
        target = torso + rng.normal(0.0, self.aim_noise, (n, 3)) * (self.aim_noise > 0)
        target[:, :2] += frame.root_vel[:, :2] * t_f[:, None]
        start = np.stack([target[:, 0] + d * np.cos(az), target[:, 1] + d * np.sin(az), h], -1)
        v = (target - start) / t_f[:, None]
        v[:, 2] += 0.5 * GRAVITY * t_f
        return ObjectReset(BALL, np.asarray(env_ids), start, v)

    def observe(self, frame):
        rel = frame.obj_pos[BALL] - frame.root_pos
        return np.concatenate([frame.to_heading(rel), frame.to_heading(frame.obj_vel[BALL])], -1)

    def reward(self, frame):
        dist = np.linalg.norm(frame.obj_pos[BALL] - frame.root_pos, axis=-1)
        speed2 = np.sum(frame.root_vel[:, :2] ** 2, axis=-1)
        return 0.9 * (1.0 - np.exp(-0.3 * dist)) + 0.1 * np.exp(-speed2)

    def terminated(self, frame):
        hit = frame.hits.get(BALL)
        return np.zeros(frame.num_envs, dtype=bool) if hit is None else hit.copy()

    def markers(self, frame, env):
        p = frame.obj_pos[BALL][env]
        return [Marker("sphere", tuple(float(x) for x in p), (self.radius,), None, (0.9, 0.2, 0.2, 1.0), "ball")]
