"""Conversions between the character's pose arrays and MuJoCo's qpos / qvel / body states.

Ball joints take the local quaternion as is; hinges take the twist angle about their axis
(knees and elbows in mocap are already pure rotations about that axis).
"""
from __future__ import annotations

import numpy as np

from core.character.humanoid import CharacterSpec
from core.geom import quat


def pose_to_qpos(spec: CharacterSpec, root_pos: np.ndarray, root_rot: np.ndarray,
                 joint_rot: np.ndarray, nq: int) -> np.ndarray:
    lead = root_pos.shape[:-1]
    qpos = np.zeros(lead + (nq,))
    qpos[..., 0:3] = root_pos
    qpos[..., 3:7] = root_rot
    for j, joint in enumerate(spec.joints):
        if joint.kind == "ball":
            qpos[..., joint.qpos_slice] = joint_rot[..., j, :]
        elif joint.kind == "hinge":
            qpos[..., joint.qpos_slice] = quat.wrap_angle(quat.twist_angle(joint_rot[..., j, :], joint.axis))[..., None]
    return qpos


def velocities_to_qvel(spec: CharacterSpec, root_rot: np.ndarray, root_vel: np.ndarray, root_ang_world: np.ndarray,
                       joint_ang_local: np.ndarray, nv: int) -> np.ndarray:
    """qvel from world root velocities and each joint's local angular velocity."""
    lead = root_vel.shape[:-1]
    qvel = np.zeros(lead + (nv,))
    qvel[..., 0:3] = root_vel
    qvel[..., 3:6] = quat.inv_rotate(root_rot, root_ang_world)  # MuJoCo: free-joint angular velocity is local
    for j, joint in enumerate(spec.joints):
        if joint.kind == "ball":
            qvel[..., joint.dof_slice] = joint_ang_local[..., j, :]
        elif joint.kind == "hinge":
            qvel[..., joint.dof_slice] = (joint_ang_local[..., j, :] @ np.asarray(joint.axis))[..., None]
    return qvel


def qpos_to_pose(spec: CharacterSpec, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`pose_to_qpos`."""
    lead = qpos.shape[:-1]
    joint_rot = quat.identity(lead + (spec.num_joints,))
    for j, joint in enumerate(spec.joints):
        if joint.kind == "ball":
            joint_rot[..., j, :] = quat.normalize(qpos[..., joint.qpos_slice])
        elif joint.kind == "hinge":
            joint_rot[..., j, :] = quat.from_axis_angle(np.asarray(joint.axis), qpos[..., joint.qpos_slice][..., 0])
    return qpos[..., 0:3].copy(), quat.normalize(qpos[..., 3:7]), joint_rot


def body_states_from_mujoco(xpos: np.ndarray, xquat: np.ndarray, qpos: np.ndarray, qvel: np.ndarray):
    """World body positions/rotations of the character (bodies 1..B of the model) and root velocities.

    Arrays may carry leading batch axes; ``xpos``/``xquat`` include MuJoCo's world body 0.
    Assumes the character's bodies come first in the model (as in our MJCF and task scenes).
    """
    from core.character.humanoid import BODY_NAMES

    B = len(BODY_NAMES)
    body_pos = xpos[..., 1:B + 1, :]
    body_rot = xquat[..., 1:B + 1, :]
    root_vel = qvel[..., 0:3]
    root_ang = quat.rotate(qpos[..., 3:7], qvel[..., 3:6])
    return body_pos, body_rot, root_vel, root_ang
