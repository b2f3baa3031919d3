"""The character's pose and forward kinematics from qpos, batched for the env's per-step frame.

Why not ``core.character.kinematics.forward_kinematics`` and ``mujoco_pose.qpos_to_pose``
directly: they walk the tree one body and one joint at a time, about 60 small numpy calls per
control step, which at a few hundred envs costs more in call overhead than in arithmetic.
``PoseKinematics`` precomputes index arrays once per character: all ball joints are read and
normalized in one call, all hinges turned into quaternions in one call, and the tree is walked
by depth level (4 levels for the humanoid instead of 14 bodies). Each element goes through
exactly the same arithmetic as in the per-body code, so the results are bit for bit equal;
``tests/test_sim_fast_kinematics.py`` holds them to that.
"""
from __future__ import annotations

import numpy as np

from core.character.humanoid import CharacterSpec
from core.geom import quat


class PoseKinematics:
    """qpos ``(N, nq)`` -> root pose, joint rotations, world body positions and rotations."""

    def __init__(self, spec: CharacterSpec):
        self.num_bodies = spec.num_bodies
        self.num_joints = spec.num_joints
        ball = [(j, s.qpos_slice.start) for j, s in enumerate(spec.joints) if s.kind == "ball"]
        hinge = [(j, s.qpos_slice.start, s.axis) for j, s in enumerate(spec.joints) if s.kind == "hinge"]
        self._ball_j = np.array([j for j, _ in ball], dtype=int)
        self._ball_q = np.array([[a, a + 1, a + 2, a + 3] for _, a in ball], dtype=int).reshape(-1, 4)
        self._hinge_j = np.array([j for j, _, _ in hinge], dtype=int)
        self._hinge_q = np.array([a for _, a, _ in hinge], dtype=int)
        self._hinge_axis = np.array([ax for _, _, ax in hinge], dtype=float).reshape(-1, 3)
        depth = [0] * spec.num_bodies
        for b in range(1, spec.num_bodies):
            depth[b] = depth[spec.parents[b]] + 1
        self._levels = []  # (bodies, their parents, their offsets) per depth, root excluded
        for d in range(1, max(depth, default=0) + 1):
            bodies = np.array([b for b in range(spec.num_bodies) if depth[b] == d], dtype=int)
            parents = np.array([spec.parents[b] for b in bodies], dtype=int)
            self._levels.append((bodies, parents, np.asarray(spec.offsets, dtype=float)[bodies]))

    def pose(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Root position ``(N, 3)``, unit root quaternion ``(N, 4)`` and joint rotations ``(N, J, 4)``
        (identity for fixed joints), as ``core.character.mujoco_pose.qpos_to_pose``."""
        n = qpos.shape[0]
        joint_rot = quat.identity((n, self.num_joints))
        if len(self._ball_j):
            joint_rot[:, self._ball_j] = quat.normalize(qpos[:, self._ball_q])
        if len(self._hinge_j):
            joint_rot[:, self._hinge_j] = quat.from_axis_angle(self._hinge_axis, qpos[:, self._hinge_q])
        return qpos[:, 0:3].copy(), quat.normalize(qpos[:, 3:7]), joint_rot

    def forward(self, root_pos: np.ndarray, root_rot: np.ndarray, joint_rot: np.ndarray):
        """World body positions ``(N, B, 3)`` and rotations ``(N, B, 4)``, as
        ``core.character.kinematics.forward_kinematics``."""
        n = root_pos.shape[0]
        pos = np.empty((n, self.num_bodies, 3))
        rot = np.empty((n, self.num_bodies, 4))
        pos[:, 0] = root_pos
        rot[:, 0] = root_rot
        for bodies, parents, offsets in self._levels:
            prot = rot[:, parents]
            pos[:, bodies] = pos[:, parents] + quat.rotate(prot, offsets)
            rot[:, bodies] = quat.mul(prot, joint_rot[:, bodies - 1])
        return pos, rot
