"""Forward kinematics of a character on numpy arrays, batched over frames.

The same body states come out of MuJoCo (``xpos``/``xquat``) for a simulated character;
``tests/test_features.py`` holds the two to agreement.
"""
from __future__ import annotations

import numpy as np

from core.character.humanoid import CharacterSpec
from core.geom import quat


def forward_kinematics(
    spec: CharacterSpec, root_pos: np.ndarray, root_rot: np.ndarray, joint_rot: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World body positions ``(..., B, 3)`` and rotations ``(..., B, 4)``.

    ``joint_rot`` holds each non-root body's rotation relative to its parent, ``(..., B-1, 4)``.
    """
    lead = root_pos.shape[:-1]
    B = spec.num_bodies
    pos = np.empty(lead + (B, 3))
    rot = np.empty(lead + (B, 4))
    pos[..., 0, :] = root_pos
    rot[..., 0, :] = root_rot
    for b in range(1, B):
        p = spec.parents[b]
        pos[..., b, :] = pos[..., p, :] + quat.rotate(rot[..., p, :], np.broadcast_to(spec.offsets[b], lead + (3,)))
        rot[..., b, :] = quat.mul(rot[..., p, :], joint_rot[..., b - 1, :])
    return pos, rot


def local_rotations(spec: CharacterSpec, body_rot: np.ndarray) -> np.ndarray:
    """Each non-root body's rotation relative to its parent, from world rotations."""
    parents = np.array(spec.parents[1:])
    return quat.mul(quat.conj(body_rot[..., parents, :]), body_rot[..., 1:, :])


def foot_bottom_heights(spec: CharacterSpec, body_pos: np.ndarray, body_rot: np.ndarray) -> np.ndarray:
    """Height of the lowest corner of each foot box, ``(..., 2)``."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    corners = spec.foot_box_pos + signs * spec.foot_box_half  # (8, 3) in the foot frame
    feet = spec.foot_indices
    fp = body_pos[..., feet, None, :]  # (..., 2, 1, 3)
    fr = body_rot[..., feet, None, :]
    world = fp + quat.rotate(np.broadcast_to(fr, fr.shape[:-2] + (8, 4)), np.broadcast_to(corners, fr.shape[:-2] + (8, 3)))
    return world[..., 2].min(axis=-1)
