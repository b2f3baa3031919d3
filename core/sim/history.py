"""Per-env history of the last 10 frames' body states, and the prior's feature windows from it.

``window_features`` (core.motion.features) is the one definition of the features. Called on the
whole history every step it recomputes each frame's joint rotations 10 times (15 ms per step
for 256 envs, half the physics time). This history therefore also caches, per frame, the parts
that do not depend on the window's reference frame (joint tan-norms, key bodies relative to
that frame's root in world axes) and only rotates into the last frame's heading per step.
``tests/test_sim_history.py`` holds ``windows()`` equal to ``window_features`` on the raw states.
"""
from __future__ import annotations

import numpy as np

from core.character.humanoid import CharacterSpec
from core.character.kinematics import local_rotations
from core.geom import quat
from core.motion.features import WINDOW, window_features


class FeatureHistory:
    def __init__(self, spec: CharacterSpec, num_envs: int, window: int = WINDOW):
        N, W, B, J, K = num_envs, window, spec.num_bodies, spec.num_joints, len(spec.key_bodies)
        self.spec = spec
        self.pos = np.zeros((N, W, B, 3))
        self.rot = np.zeros((N, W, B, 4))
        self.rot[..., 0] = 1.0
        self.vel = np.zeros((N, W, 3))
        self.ang = np.zeros((N, W, 3))
        self._joint_tn = np.zeros((N, W, 6 * J))
        self._key_rel = np.zeros((N, W, K, 3))
        self._keys = spec.key_body_indices

    def _invariants(self, body_pos, body_rot):
        lead = body_pos.shape[:-2]
        jt = quat.to_tan_norm(local_rotations(self.spec, body_rot)).reshape(lead + (-1,))
        kr = body_pos[..., self._keys, :] - body_pos[..., 0:1, :]
        return jt, kr

    def push(self, body_pos, body_rot, root_vel, root_ang) -> None:
        jt, kr = self._invariants(body_pos, body_rot)
        for h, v in ((self.pos, body_pos), (self.rot, body_rot), (self.vel, root_vel), (self.ang, root_ang),
                     (self._joint_tn, jt), (self._key_rel, kr)):
            h[:, :-1] = h[:, 1:]
            h[:, -1] = v

    def fill(self, ids, body_pos, body_rot, root_vel, root_ang) -> None:
        """Set whole windows ``(n, W, ...)`` of envs ``ids``."""
        self.pos[ids], self.rot[ids], self.vel[ids], self.ang[ids] = body_pos, body_rot, root_vel, root_ang
        self._joint_tn[ids], self._key_rel[ids] = self._invariants(body_pos, body_rot)

    def fill_repeat(self, ids, body_pos, body_rot, root_vel, root_ang) -> None:
        """Fill windows of envs ``ids`` by repeating one frame ``(n, ...)``."""
        W = self.pos.shape[1]
        rep = lambda a: np.repeat(a[:, None], W, axis=1)  # noqa: E731
        self.fill(ids, rep(body_pos), rep(body_rot), rep(root_vel), rep(root_ang))

    def windows(self) -> np.ndarray:
        """``(N, W, C)`` features, equal to ``window_features`` on the stored states."""
        N, W = self.pos.shape[:2]
        root_p = self.pos[:, :, 0]
        root_q = self.rot[:, :, 0]
        hinv = np.broadcast_to(quat.heading_inv_quat(root_q[:, -1:]), root_q.shape)
        rp = quat.rotate(hinv, root_p - root_p[:, -1:])
        rp[..., 2] = root_p[..., 2]
        rr = quat.to_tan_norm(quat.mul(hinv, root_q))
        K = self._key_rel.shape[2]
        vecs = np.concatenate([self._key_rel, self.vel[:, :, None], self.ang[:, :, None]], axis=2)
        vecs = quat.rotate(np.broadcast_to(hinv[:, :, None], vecs.shape[:-1] + (4,)), vecs)
        return np.concatenate([rp, rr, self._joint_tn, vecs[:, :, :K].reshape(N, W, -1),
                               vecs[:, :, K], vecs[:, :, K + 1]], axis=-1)

    def reference_windows(self) -> np.ndarray:
        return window_features(self.spec, self.pos, self.rot, self.vel, self.ang)
