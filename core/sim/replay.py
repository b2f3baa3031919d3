"""Kinematic replay of a clip in MuJoCo, read back through the simulator's feature path.

Setting MuJoCo to a clip's poses and velocities and extracting features from ``xpos`` /
``xquat`` / ``qvel`` exercises exactly the code a simulated character goes through, so
tests (and the prior inspector) can check that the prior judges the simulator and mocap
alike.
"""
from __future__ import annotations

import numpy as np

from core.character.humanoid import CharacterSpec
from core.character.mujoco_pose import body_states_from_mujoco, pose_to_qpos, velocities_to_qvel
from core.motion.features import WINDOW, window_features


def replay_body_states(spec: CharacterSpec, motion, model=None):
    """World body states of every frame as MuJoCo computes them, plus root velocities."""
    import mujoco

    model = model or mujoco.MjModel.from_xml_path(str(spec.mjcf_path))
    data = mujoco.MjData(model)
    qpos = pose_to_qpos(spec, motion.root_pos, motion.root_rot, motion.joint_rot, model.nq)
    qvel = velocities_to_qvel(spec, motion.root_rot, motion.root_velocity(), motion.root_angular_velocity(),
                              motion.joint_angular_velocity(), model.nv)
    xpos, xquat = [], []
    for q, v in zip(qpos, qvel):
        data.qpos[:], data.qvel[:] = q, v
        mujoco.mj_kinematics(model, data)
        xpos.append(data.xpos.copy())
        xquat.append(data.xquat.copy())
    return body_states_from_mujoco(np.array(xpos), np.array(xquat), qpos, qvel)


def replay_windows(spec: CharacterSpec, motion, stride: int = 1, window: int = WINDOW, model=None,
                   frame: str = "heading") -> np.ndarray:
    """Feature windows of a clip (at its own frame rate, in the feature ``frame``) computed through MuJoCo."""
    bp, br, rv, ra = replay_body_states(spec, motion, model)
    idx = np.arange(window - 1, len(bp), stride)[:, None] + np.arange(-window + 1, 1)[None]
    return window_features(spec, bp[idx], br[idx], rv[idx], ra[idx], frame)
