"""The task interface: goals, goal observation, reward in [0, 1], termination, markers.

Architecture: a ``Task`` holds batched goal arrays for all envs and reads ``SimFrame``s; it
never touches MuJoCo. The env calls, per control step and in this order (MimicKit's):
physics -> ``update`` (timed goal resampling, object launches) -> ``observe`` ->
``reward`` -> ``terminated``. Tasks with scene bodies list them in ``objects``; the env adds
them to the MJCF and hands their poses back in the frame. Object placements a task asks for
are returned as ``ObjectReset``s and written into the physics state by the env.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.character.humanoid import FOOT_BODIES
from core.errors import ConfigError
from core.sim.frames import SimFrame
from core.sim.scene import SceneObject
from core.tasks.markers import Marker


@dataclass
class ObjectReset:
    """New free-joint state for object ``name`` in envs ``env_ids``."""

    name: str
    env_ids: np.ndarray
    pos: np.ndarray  # (n, 3)
    vel: np.ndarray  # (n, 3)
    rot: np.ndarray | None = None  # (n, 4), identity if None


def check_range(name: str, value, lo: float = -np.inf, hi: float = np.inf) -> tuple[float, float]:
    """A (low, high) pair inside [lo, hi] with low <= high, else ConfigError."""
    try:
        if isinstance(value, (str, bytes)):
            raise TypeError(value)  # "12" would unpack into (1.0, 2.0)
        a, b = (float(x) for x in value)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{name} must be a (low, high) pair of numbers, got {value!r}") from None
    if not (np.isfinite(a) and np.isfinite(b)) or a > b or a < lo or b > hi:
        raise ConfigError(f"{name} must satisfy {lo:g} <= low <= high <= {hi:g}, got ({a:g}, {b:g})")
    return a, b


def check_positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{name} must be a positive number, got {value!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise ConfigError(f"{name} must be a positive number, got {value!r}")
    return v


def yaw_rotate_xy(v: np.ndarray, frame: SimFrame) -> np.ndarray:
    """Horizontal world vectors ``(N, 2)`` into each env's heading frame ``(N, 2)``."""
    v3 = np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], axis=-1)
    return frame.to_heading(v3)[..., :2]


class Task:
    """Base task: no goal, zero reward, the character's own fall termination only."""

    name = "base"
    goal_dim = 0
    objects: tuple[SceneObject, ...] = ()
    allowed_contact_bodies: tuple[str, ...] = FOOT_BODIES  # may touch the floor
    min_head_height: float | None = 0.3  # fall if the head (body frame origin) goes below; None: off
    episode_seconds = 20.0
    resample_seconds: tuple[float, float] | None = None  # goal change interval; None: only at reset

    def __init__(self, **config):
        if config:
            raise ConfigError(f"task {self.name!r} has no settings {sorted(config)}; it takes {self.settings()}")
        self.num_envs = 0

    @classmethod
    def settings(cls) -> list[str]:
        return []

    def config(self) -> dict:
        return {k: getattr(self, k) for k in self.settings()}

    # --- life cycle --------------------------------------------------------------------
    def bind(self, num_envs: int) -> None:
        """Allocate per-env goal arrays."""
        self.num_envs = num_envs
        self._timer = np.zeros(num_envs)

    def reset(self, env_ids: np.ndarray, frame: SimFrame, rng: np.random.Generator) -> list[ObjectReset]:
        """New goals for envs ``env_ids`` (``frame`` holds only those envs) at episode start."""
        self._sample_goals(env_ids, frame, rng)
        self._restart_timer(env_ids, rng)
        return []

    def update(self, frame: SimFrame, rng: np.random.Generator) -> list[ObjectReset]:
        """Advance goal timers by one control step; resample expired goals."""
        if self.resample_seconds is None:
            return []
        self._timer -= frame.dt
        ids = np.flatnonzero(self._timer <= 0)
        if len(ids):
            self._sample_goals(ids, frame.select(ids), rng)
            self._restart_timer(ids, rng)
        return []

    def snapshot(self) -> dict[str, np.ndarray]:
        """The per-env goal arrays, for a checkpoint: every array attribute with one row per env (a
        task keeps its per-env state in such arrays; settings and caches are not per env)."""
        return {k: v.copy() for k, v in vars(self).items()
                if isinstance(v, np.ndarray) and v.ndim and len(v) == self.num_envs}

    def restore(self, snap: dict[str, np.ndarray]) -> None:
        mine = self.snapshot()
        if set(snap) != set(mine):
            raise ValueError(f"task state holds {sorted(snap)}, task {self.name!r} has {sorted(mine)}")
        for k, v in snap.items():
            if np.shape(v) != mine[k].shape:
                raise ValueError(f"task state {k} has shape {np.shape(v)}, expected {mine[k].shape}")
            setattr(self, k, np.array(v, dtype=mine[k].dtype))

    def _restart_timer(self, env_ids: np.ndarray, rng: np.random.Generator) -> None:
        if self.resample_seconds is not None:
            lo, hi = self.resample_seconds
            self._timer[env_ids] = rng.uniform(lo, hi, len(env_ids))

    def _sample_goals(self, env_ids: np.ndarray, frame: SimFrame, rng: np.random.Generator) -> None:
        pass

    def initial_states(self, env_ids: np.ndarray, rng: np.random.Generator):
        """Task-specific initial character states (``core.sim.state_init.InitStates``) or None."""
        return None

    # --- per step ----------------------------------------------------------------------
    def observe(self, frame: SimFrame) -> np.ndarray:
        return np.zeros((frame.num_envs, self.goal_dim))

    def reward(self, frame: SimFrame) -> np.ndarray:
        return np.zeros(frame.num_envs)

    def terminated(self, frame: SimFrame) -> np.ndarray:
        """Task failures beyond the character's fall (e.g. hit by a ball)."""
        return np.zeros(frame.num_envs, dtype=bool)

    def success(self, frame: SimFrame) -> np.ndarray:
        return np.zeros(frame.num_envs, dtype=bool)

    def speed_goal(self, frame: SimFrame) -> tuple[np.ndarray, np.ndarray] | None:
        """For a task whose goal is a speed: per env, the speed asked for and the speed the root
        moves at along the goal's direction (both ``(N,)`` m/s); None for other tasks. A task that
        answers has a ``speed_range`` (low, high) setting, its goals' range: evaluation bins the
        steps over it by goal speed (``core.eval.speed_tracking``); the env hands both arrays over
        in each step's info (``speed_goal``, ``speed_reached``), of the frame before any reset."""
        return None

    def markers(self, frame: SimFrame, env: int) -> list[Marker]:
        return []
