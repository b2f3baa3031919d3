"""The policy's character observation (140 numbers for the humanoid, FACTS section 8).

In order: root height (1); root rotation tan-norm with the heading removed (6); root linear
and angular velocity in the heading frame (3 + 3); joint rotation tan-norms of every
non-root body, fixed hands included (6 x 14); dof velocities (28); key body positions
relative to the root in the heading frame (3 x 5). The task's goal observation follows it.
With ``world`` (the reference's ``global_obs``, its single-clip imitation setting) the root
rotation keeps its heading and the vectors keep their world axes.
"""
from __future__ import annotations

import numpy as np

from core.character.humanoid import CharacterSpec
from core.geom import quat
from core.sim.frames import SimFrame


def char_obs_size(spec: CharacterSpec) -> int:
    dofs = sum(j.num_dofs for j in spec.joints)
    return 1 + 6 + 3 + 3 + 6 * spec.num_joints + dofs + 3 * len(spec.key_bodies)


def char_obs(spec: CharacterSpec, frame: SimFrame, out: np.ndarray | None = None, world: bool = False) -> np.ndarray:
    """``(N, char_obs_size)``; written into ``out`` (e.g. the float32 observation's first columns) if
    given, each block straight into its columns rather than concatenated and cast afterwards."""
    n, J, K = frame.num_envs, spec.num_joints, len(spec.key_bodies)
    if out is None:
        out = np.empty((n, char_obs_size(spec)))
    hinv = np.broadcast_to(quat.identity(), (n, 4)) if world else frame.heading_inv()
    j0 = 1 + 6 + 3 + 3  # after height, root rotation, root velocities
    k0 = j0 + 6 * J + frame.dof_vel.shape[1]
    out[:, 0] = frame.root_pos[:, 2]
    quat.to_tan_norm(quat.mul_yaw(hinv, frame.root_rot), out=out[:, 1:7])
    quat.rotate_yaw(hinv, frame.root_vel, out=out[:, 7:10])
    quat.rotate_yaw(hinv, frame.root_ang, out=out[:, 10:13])
    out[:, j0:j0 + 6 * J] = frame.joint_tan_norm(spec).reshape(n, 6 * J)
    out[:, j0 + 6 * J:k0] = frame.dof_vel
    quat.rotate_yaw(hinv[:, None], frame.key_rel(spec), out=np.reshape(out[:, k0:k0 + 3 * K], (n, K, 3), copy=False))
    return out
