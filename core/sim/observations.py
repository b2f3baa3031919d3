"""The policy's character observation (140 numbers for the humanoid, FACTS section 8).

In order: root height (1); root rotation tan-norm with the heading removed (6); root linear
and angular velocity in the heading frame (3 + 3); joint rotation tan-norms of every
non-root body, fixed hands included (6 x 14); dof velocities (28); key body positions
relative to the root in the heading frame (3 x 5). The task's goal observation follows it.
"""
from __future__ import annotations

import numpy as np

from core.character.humanoid import CharacterSpec
from core.geom import quat
from core.sim.frames import SimFrame


def char_obs_size(spec: CharacterSpec) -> int:
    dofs = sum(j.num_dofs for j in spec.joints)
    return 1 + 6 + 3 + 3 + 6 * spec.num_joints + dofs + 3 * len(spec.key_bodies)


def char_obs(spec: CharacterSpec, frame: SimFrame) -> np.ndarray:
    n = frame.num_envs
    hinv = frame.heading_inv()
    root_q = frame.root_rot
    height = frame.root_pos[:, 2:3]
    rot = quat.to_tan_norm(quat.mul(hinv, root_q))
    vel = quat.rotate(hinv, frame.root_vel)
    ang = quat.rotate(hinv, frame.root_ang)
    joints = quat.to_tan_norm(frame.local_joint_rot(spec)).reshape(n, -1)
    keys = frame.body_pos[:, spec.key_body_indices] - frame.root_pos[:, None]
    keys = frame.to_heading(keys).reshape(n, -1)
    return np.concatenate([height, rot, vel, ang, joints, frame.dof_vel, keys], axis=-1)
