"""Initial character states: default standing pose, reference-state init, fallen states.

Architecture: every initializer returns ``InitStates`` (character qpos/qvel and optionally
the last 10 frames' body states for the prior's history), which ``VecEnv.reset_to`` takes.
Reference-state init (RSI) samples a MotionLibrary; generative-state init from the prior can
produce the same record later. Fallen states (getup) are made once per (count, seed) by
dropping the character from about 1 m with a random root orientation under random PD
targets, settling it with physics, and are cached in memory (and on disk if asked).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from core.character.humanoid import CharacterSpec
from core.character.kinematics import forward_kinematics
from core.character.mujoco_pose import pose_to_qpos, velocities_to_qvel
from core.errors import DataError
from core.geom import quat
from core.motion.features import WINDOW


@dataclass
class InitStates:
    """Character states for n envs. History arrays are oldest-to-newest windows of body states."""

    qpos: np.ndarray  # (n, char_nq)
    qvel: np.ndarray  # (n, char_nv)
    hist_pos: np.ndarray | None = None  # (n, W, B, 3)
    hist_rot: np.ndarray | None = None  # (n, W, B, 4)
    hist_vel: np.ndarray | None = None  # (n, W, 3)
    hist_ang: np.ndarray | None = None  # (n, W, 3)

    def __len__(self) -> int:
        return self.qpos.shape[0]

    def take(self, idx: np.ndarray) -> "InitStates":
        f = lambda a: None if a is None else a[idx]  # noqa: E731
        return InitStates(self.qpos[idx], self.qvel[idx], f(self.hist_pos), f(self.hist_rot),
                          f(self.hist_vel), f(self.hist_ang))


def default_states(model, n: int) -> InitStates:
    """The MJCF's rest pose (standing, arms down) at rest, heading +x."""
    q = np.array(model.qpos0, dtype=float)
    return InitStates(np.tile(q, (n, 1)), np.zeros((n, int(model.nv))))


def reference_states(library, rng: np.random.Generator, n: int, nq: int, nv: int,
                     window: int = WINDOW) -> InitStates:
    """RSI: states at random (clip, time) pairs of a MotionLibrary, with their 10-frame history."""
    spec: CharacterSpec = library.spec
    clip_ids, times = library.sample(rng, n)
    qpos = np.zeros((n, nq))
    qvel = np.zeros((n, nv))
    hp = np.zeros((n, window, spec.num_bodies, 3))
    hr = np.zeros((n, window, spec.num_bodies, 4))
    hv = np.zeros((n, window, 3))
    ha = np.zeros((n, window, 3))
    for c in np.unique(clip_ids):
        sel = np.flatnonzero(clip_ids == c)
        m = library.clips[c].motion
        dt = 1.0 / library.fps
        t = times[sel, None] - dt * np.arange(window - 1, -1, -1)[None, :]  # (k, W) oldest first
        rp, rq, jq = m.sample(t)
        bp, br = forward_kinematics(spec, rp, rq, jq)
        fi = np.clip(np.round(np.clip(t, 0, None) * m.fps).astype(int) % max(m.num_frames, 1), 0, m.num_frames - 1)
        rv, ra, jv = m.root_velocity()[fi], m.root_angular_velocity()[fi], m.joint_angular_velocity()[fi]
        qpos[sel] = pose_to_qpos(spec, rp[:, -1], rq[:, -1], jq[:, -1], nq)
        qvel[sel] = velocities_to_qvel(spec, rq[:, -1], rv[:, -1], ra[:, -1], jv[:, -1], nv)
        hp[sel], hr[sel], hv[sel], ha[sel] = bp, br, rv, ra
    return InitStates(qpos, qvel, hp, hr, hv, ha)


def random_yaw_quat(rng: np.random.Generator, n: int) -> np.ndarray:
    return quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), rng.uniform(-np.pi, np.pi, n))


def _generate_fallen(count: int, seed: int, settle_seconds: float, drop_height: float) -> tuple[np.ndarray, np.ndarray]:
    from core.sim.scene import build_scene
    from core.sim.stepper import BatchStepper

    scene = build_scene(())
    model, spec = scene.model, scene.spec
    rng = np.random.default_rng(seed)
    st = np.zeros((count, scene.state_size))
    q = np.tile(np.array(model.qpos0), (count, 1))
    rot = quat.normalize(rng.normal(size=(count, 4)))
    q[:, 3:7] = rot
    q[:, 0:2] = 0.0
    q[:, 2] = drop_height
    st[:, scene.qpos_index()] = q
    mid = 0.5 * (spec.action_low + spec.action_high)
    half = 0.5 * (spec.action_high - spec.action_low)
    ctrl = mid + half * rng.uniform(-0.5, 0.5, (count, spec.num_actions))
    stepper = BatchStepper(model, num_threads=2)
    try:
        steps = max(1, int(round(settle_seconds / model.opt.timestep)))
        for k in range(0, steps, 30):
            st, _ = stepper.step(st, ctrl, min(30, steps - k))
    finally:
        stepper.close()
    qpos, qvel = st[:, scene.qpos_index()], st[:, scene.qvel_index()]
    bad = ~(np.isfinite(qpos).all(1) & np.isfinite(qvel).all(1))
    qpos[bad] = np.array(model.qpos0)
    qpos[:, 0:2] = 0.0
    return qpos, np.zeros_like(qvel)  # velocities zeroed, as in ASE


@lru_cache(maxsize=8)
def _fallen_cached(count: int, seed: int, settle_seconds: float, drop_height: float):
    return _generate_fallen(count, seed, settle_seconds, drop_height)


def fallen_states(count: int = 64, seed: int = 0, settle_seconds: float = 1.5, drop_height: float = 1.0,
                  cache_file: str | Path | None = None) -> InitStates:
    """``count`` settled lying states (root xy at the origin, zero velocity), cached per arguments."""
    if cache_file is not None and Path(cache_file).exists():
        try:
            z = np.load(cache_file)
            if z["qpos"].shape[0] == count and int(z["seed"]) == seed:
                return InitStates(z["qpos"].copy(), z["qvel"].copy())
        except Exception as exc:
            raise DataError(cache_file, f"unreadable fallen-state cache: {exc}") from None
    qpos, qvel = _fallen_cached(int(count), int(seed), float(settle_seconds), float(drop_height))
    if cache_file is not None:
        np.savez(cache_file, qpos=qpos, qvel=qvel, seed=seed)
    return InitStates(qpos.copy(), qvel.copy())
