"""One control step's simulated state of every env, in the shapes tasks and features use.

Architecture: the env owns raw MuJoCo states ``[time, qpos, qvel]``; ``frame_from_states``
turns a batch of them into world body positions/rotations (numpy forward kinematics of the
final qpos, so they are exact for the state, not one substep stale as ``MjData.xpos`` after
``mj_step`` would be), root velocities and object poses. Tasks, observations and the prior's
feature history all read a ``SimFrame`` and never MuJoCo.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.character.kinematics import forward_kinematics, local_rotations
from core.character.mujoco_pose import qpos_to_pose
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

    @property
    def root_pos(self) -> np.ndarray:
        return self.body_pos[:, 0]

    @property
    def root_rot(self) -> np.ndarray:
        return self.body_rot[:, 0]

    @property
    def num_envs(self) -> int:
        return self.body_pos.shape[0]

    def heading_inv(self) -> np.ndarray:
        return quat.heading_inv_quat(self.root_rot)

    def facing_xy(self) -> np.ndarray:
        """(N, 2) unit horizontal direction of the root's +x axis."""
        h = quat.heading(self.root_rot)
        return np.stack([np.cos(h), np.sin(h)], axis=-1)

    def root_vel_fd(self) -> np.ndarray:
        """(N, 3) root velocity by finite difference over the control step (MimicKit's task velocity)."""
        if self.prev_root_pos is None:
            return self.root_vel
        return (self.root_pos - self.prev_root_pos) / self.dt

    def to_heading(self, v: np.ndarray) -> np.ndarray:
        """World vectors ``(N, 3)`` (or ``(N, K, 3)``) into each env's heading frame."""
        hinv = self.heading_inv()
        if v.ndim == 3:
            hinv = np.broadcast_to(hinv[:, None], v.shape[:-1] + (4,))
        return quat.rotate(hinv, v)

    def local_joint_rot(self, spec) -> np.ndarray:
        return local_rotations(spec, self.body_rot)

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
    spec = scene.spec
    qpos = states[:, scene.qpos_index()]
    qvel = states[:, scene.qvel_index()]
    cq = qpos[:, :scene.char_nq]
    root_p, root_q, joint_q = qpos_to_pose(spec, cq)
    body_pos, body_rot = forward_kinematics(spec, root_p, root_q, joint_q)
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
