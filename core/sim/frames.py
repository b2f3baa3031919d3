"""One control step's simulated state of every env, in the shapes tasks and features use.

Architecture: the env owns raw MuJoCo states ``[time, qpos, qvel]``; ``frame_from_states``
turns a batch of them into world body positions/rotations (numpy forward kinematics of the
final qpos, so they are exact for the state, not one substep stale as ``MjData.xpos`` after
``mj_step`` would be), root velocities and object poses. Tasks, observations and the prior's
feature history all read a ``SimFrame`` and never MuJoCo.

Per-frame derived quantities (heading, joint tan-norms, key bodies relative to the root) are
needed by the observation, the task and the prior's history in the same control step; a frame
computes each once, on first use, and keeps it. A frame's arrays are therefore read-only by
convention: build a new frame (as the env does every step) rather than editing one in place.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.character.kinematics import local_rotations
from core.geom import quat


@dataclass
class SimFrame:
    """Batched state after a control step (N envs). World frame, z up."""

    body_pos: np.ndarray  # (N, B, 3)
    body_rot: np.ndarray  # (N, B, 4) wxyz
    root_vel: np.ndarray  # (N, 3) world linear velocity of the root
    root_ang: np.ndarray  # (N, 3) world angular velocity of the root
    dof_vel: np.ndarray  # (N, D) joint velocities (qvel without the free joint)
    obj_pos: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (N, 3)
    obj_rot: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (N, 4)
    obj_vel: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (N, 3)
    hits: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (N,) object touched the character
    floor_contact: np.ndarray | None = None  # (N, B) body touched the floor during the step
    prev_root_pos: np.ndarray | None = None  # (N, 3) root position one control step earlier
    dt: float = 1.0 / 30.0  # control step
    step: np.ndarray | None = None  # (N,) control steps since the episode began
    # derived from the character's arrays only (never from objects, contacts or step counts)
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def _cached(self, key, compute):
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    @property
    def root_pos(self) -> np.ndarray:
        return self.body_pos[:, 0]

    @property
    def root_rot(self) -> np.ndarray:
        return self.body_rot[:, 0]

    @property
    def num_envs(self) -> int:
        return self.body_pos.shape[0]

    def heading(self) -> np.ndarray:
        """(N,) yaw of the root's +x axis."""
        return self._cached("heading", lambda: quat.heading(self.root_rot))

    def heading_inv(self) -> np.ndarray:
        return self._cached("heading_inv", lambda: quat.conj(quat.yaw_quat(self.heading())))

    def facing_xy(self) -> np.ndarray:
        """(N, 2) unit horizontal direction of the root's +x axis."""
        def compute():
            h = self.heading()
            return np.stack([np.cos(h), np.sin(h)], axis=-1)
        return self._cached("facing_xy", compute)

    def root_vel_fd(self) -> np.ndarray:
        """(N, 3) root velocity by finite difference over the control step (MimicKit's task velocity)."""
        if self.prev_root_pos is None:
            return self.root_vel
        return (self.root_pos - self.prev_root_pos) / self.dt

    def to_heading(self, v: np.ndarray) -> np.ndarray:
        """World vectors ``(N, 3)`` (or ``(N, K, 3)``) into each env's heading frame."""
        hinv = self.heading_inv()
        return quat.rotate_yaw(hinv[:, None] if v.ndim == 3 else hinv, v)

    def local_joint_rot(self, spec) -> np.ndarray:
        return local_rotations(spec, self.body_rot)

    def joint_tan_norm(self, spec) -> np.ndarray:
        """(N, J, 6) tan-norms of each non-root body's rotation relative to its parent."""
        return self._cached(("joint_tan_norm", spec.character_id),
                            lambda: quat.to_tan_norm(self.local_joint_rot(spec)))

    def key_rel(self, spec) -> np.ndarray:
        """(N, K, 3) key body positions minus the root position, world axes."""
        return self._cached(("key_rel", spec.character_id),
                            lambda: self.body_pos[:, spec.key_body_indices] - self.root_pos[:, None])

    def select(self, idx: np.ndarray) -> "SimFrame":
        """The frame of a subset of envs."""
        sub = lambda d: {k: v[idx] for k, v in d.items()}  # noqa: E731
        return SimFrame(self.body_pos[idx], self.body_rot[idx], self.root_vel[idx], self.root_ang[idx],
                        self.dof_vel[idx], sub(self.obj_pos), sub(self.obj_rot), sub(self.obj_vel), sub(self.hits),
                        None if self.floor_contact is None else self.floor_contact[idx],
                        None if self.prev_root_pos is None else self.prev_root_pos[idx], self.dt,
                        None if self.step is None else self.step[idx])


def frame_from_states(scene, states: np.ndarray, sensordata: np.ndarray | None = None) -> SimFrame:
    """A SimFrame from FULLPHYSICS states ``(N, S)`` and optional per-substep sensordata ``(N, k, ns)``."""
    qpos = states[:, scene.qpos_index()]
    qvel = states[:, scene.qvel_index()]
    root_p, root_q, joint_q = scene.kinematics.pose(qpos[:, :scene.char_nq])
    body_pos, body_rot = scene.kinematics.forward(root_p, root_q, joint_q)
    root_vel = qvel[:, 0:3].copy()
    root_ang = quat.rotate(root_q, qvel[:, 3:6])  # free-joint angular velocity is body-local
    frame = SimFrame(body_pos, body_rot, root_vel, root_ang, qvel[:, 6:scene.char_nv].copy())
    for o in scene.objects:
        q = qpos[:, scene.object_qpos[o.name]]
        v = qvel[:, scene.object_qvel[o.name]]
        frame.obj_pos[o.name] = q[:, 0:3].copy()
        frame.obj_rot[o.name] = q[:, 3:7].copy()
        frame.obj_vel[o.name] = v[:, 0:3].copy()
    if sensordata is not None:
        touched = sensordata.max(axis=1) > 0  # any substep
        frame.floor_contact = touched[:, scene.floor_sensor]
        for name, k in scene.object_sensor.items():
            frame.hits[name] = touched[:, k]
    return frame


def _put(full: np.ndarray, ids: np.ndarray, part: np.ndarray) -> np.ndarray:
    full = full.copy()
    full[ids] = part
    return full


def replace_rows(frame: SimFrame, ids: np.ndarray, sub: SimFrame) -> SimFrame:
    """A new frame: ``frame`` with envs ``ids`` taken from ``sub`` (bodies, velocities, objects).

    For the env after it overwrote some envs' states (resets): the other rows did not change,
    so recomputing only these gives the frame ``frame_from_states`` would give for all. Contacts,
    ``prev_root_pos``, ``step`` and ``dt`` are left for the caller to set.
    """
    return SimFrame(_put(frame.body_pos, ids, sub.body_pos), _put(frame.body_rot, ids, sub.body_rot),
                    _put(frame.root_vel, ids, sub.root_vel), _put(frame.root_ang, ids, sub.root_ang),
                    _put(frame.dof_vel, ids, sub.dof_vel),
                    {k: _put(frame.obj_pos[k], ids, v) for k, v in sub.obj_pos.items()},
                    {k: _put(frame.obj_rot[k], ids, v) for k, v in sub.obj_rot.items()},
                    {k: _put(frame.obj_vel[k], ids, v) for k, v in sub.obj_vel.items()},
                    dt=frame.dt)


def with_objects(frame: SimFrame, scene, states: np.ndarray, ids: np.ndarray) -> SimFrame:
    """A new frame: ``frame`` with the objects of envs ``ids`` re-read from ``states`` (after the env
    placed or launched them). The character's arrays and what was derived from them are shared:
    an object placement does not move the character, so there is nothing to recompute."""
    f = SimFrame(frame.body_pos, frame.body_rot, frame.root_vel, frame.root_ang, frame.dof_vel,
                 dict(frame.obj_pos), dict(frame.obj_rot), dict(frame.obj_vel), frame.hits, frame.floor_contact,
                 frame.prev_root_pos, frame.dt, frame.step)
    f._cache.update(frame._cache)
    rows = states[ids]
    for o in scene.objects:
        q = rows[:, scene.qpos_index()][:, scene.object_qpos[o.name]]
        v = rows[:, scene.qvel_index()][:, scene.object_qvel[o.name]]
        f.obj_pos[o.name] = _put(frame.obj_pos[o.name], ids, q[:, 0:3])
        f.obj_rot[o.name] = _put(frame.obj_rot[o.name], ids, q[:, 3:7])
        f.obj_vel[o.name] = _put(frame.obj_vel[o.name], ids, v[:, 0:3])
    return f
