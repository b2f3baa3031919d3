"""The env's batched pose/FK path equals the per-body reference code bit for bit."""
from __future__ import annotations

import numpy as np

from core.character.humanoid import MJCF_PATH, load_character
from core.character.kinematics import forward_kinematics
from core.character.mujoco_pose import qpos_to_pose
from core.sim.fast_kinematics import PoseKinematics


def test_pose_and_fk_equal_reference_exactly():
    spec = load_character(MJCF_PATH)
    rng = np.random.default_rng(4)
    qpos = rng.normal(size=(37, 43))  # the humanoid's nq; quaternions unnormalized, hinges at any angle
    qpos[:, 3:7] *= 3.0
    kin = PoseKinematics(spec)
    got, want = kin.pose(qpos), qpos_to_pose(spec, qpos)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    bp, br = kin.forward(*got)
    rp, rr = forward_kinematics(spec, *want)
    np.testing.assert_array_equal(bp, rp)
    np.testing.assert_array_equal(br, rr)
