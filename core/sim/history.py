"""Per-env history of the last 10 frames, and the prior's feature windows from it.

``window_features`` (core.motion.features) is the one definition of the features. Called on the
whole history every step it recomputes each frame's joint rotations 10 times (15 ms per step
for 256 envs, half the physics time). This history therefore also caches, per frame, the parts
that do not depend on the window's reference frame (joint tan-norms, key bodies relative to
that frame's root in world axes), keeps of the rest only the root and its velocities, and
only rotates into the last frame's heading per step (in the "world" feature frame, not at all).

Storage is a mirrored ring: every frame is written at slot ``k`` and ``k + W`` of ``2W`` slots,
so the last W frames, oldest first, are always the contiguous slice ``[t, t + W)``. A push
writes one frame (twice) instead of shifting the whole history by one, and reading a window
needs no gather. ``windows`` writes each feature block straight into its columns of the
output (in the caller's dtype, float32 for the prior), so nothing is concatenated or cast
twice. ``tests/test_sim_history.py`` holds ``windows()`` equal to ``window_features`` on the
env's frames.
"""
from __future__ import annotations

import numpy as np

from core.character.humanoid import CharacterSpec
from core.character.kinematics import local_rotations
from core.geom import quat
from core.motion.features import WINDOW, feature_layout


class FeatureHistory:
    """The last ``window`` frames of every env, as what the features need: root position and
    rotation, joint tan-norms, and key bodies / root velocities to rotate into the heading frame."""

    def __init__(self, spec: CharacterSpec, num_envs: int, window: int = WINDOW, frame: str = "heading"):
        N, W, J, K = num_envs, window, spec.num_joints, len(spec.key_bodies)
        self.spec, self.num_envs, self.window = spec, N, W
        self._keys = spec.key_body_indices
        self._t = 0  # slot of the oldest frame
        self._root_pos = np.zeros((N, 2 * W, 3))
        self._root_rot = np.zeros((N, 2 * W, 4))
        self._root_rot[..., 0] = 1.0
        self._joint_tn = np.zeros((N, 2 * W, J * 6))
        # key bodies relative to the root, root linear and angular velocity: the vectors a window
        # rotates into its heading frame, in the order their features follow each other.
        self._vecs = np.zeros((N, 2 * W, K + 2, 3))
        layout = feature_layout(spec, W, frame=frame)
        self.layout = layout
        self._world = layout.frame == "world"
        self._cols = {name: layout.slice(name) for name in ("root_pos", "root_rot", "joint_rot", "key_pos")}
        self._vec_cols = slice(self._cols["key_pos"].start, layout.per_frame)
        self.num_features = layout.per_frame

    _BUFFERS = ("_root_pos", "_root_rot", "_joint_tn", "_vecs")

    def snapshot(self) -> dict[str, np.ndarray]:
        """Each env's last W frames, oldest first (``restore`` puts them back). The rings' second
        half only mirrors the first, so it is not stored."""
        return {k[1:]: self._window(getattr(self, k)).copy() for k in self._BUFFERS}

    def restore(self, snap: dict[str, np.ndarray]) -> None:
        for k in self._BUFFERS:
            ring = getattr(self, k)
            a = np.asarray(snap[k[1:]], dtype=np.float64)
            want = (ring.shape[0], self.window) + ring.shape[2:]
            if a.shape != want:
                raise ValueError(f"history {k[1:]} has shape {a.shape}, this env's is {want}")
            ring[:, :self.window] = a
            ring[:, self.window:] = a
        self._t = 0

    def _window(self, a: np.ndarray) -> np.ndarray:
        """The last W frames of a ring, oldest first (a view)."""
        return a[:, self._t:self._t + self.window]

    # --- writing ------------------------------------------------------------------------
    def _invariants(self, body_pos, body_rot):
        lead = body_pos.shape[:-2]
        jt = quat.to_tan_norm(local_rotations(self.spec, body_rot)).reshape(lead + (-1,))
        kr = body_pos[..., self._keys, :] - body_pos[..., 0:1, :]
        return jt, kr

    def push(self, body_pos, body_rot, root_vel, root_ang, joint_tn=None, key_rel=None) -> None:
        """Append one frame ``(N, ...)`` for every env; ``joint_tn (N, J, 6)`` and ``key_rel (N, K, 3)``
        may be given when already computed (``SimFrame.joint_tan_norm`` / ``key_rel``)."""
        if joint_tn is None or key_rel is None:
            joint_tn, key_rel = self._invariants(body_pos, body_rot)
        n = body_pos.shape[0]
        for k in (self._t, self._t + self.window):  # the slot of the oldest frame, and its mirror
            self._root_pos[:, k] = body_pos[:, 0]
            self._root_rot[:, k] = body_rot[:, 0]
            self._joint_tn[:, k] = joint_tn.reshape(n, -1)
            self._vecs[:, k, :-2] = key_rel
            self._vecs[:, k, -2] = root_vel
            self._vecs[:, k, -1] = root_ang
        self._t = (self._t + 1) % self.window

    def push_frame(self, frame, spec: CharacterSpec) -> None:
        """Append a SimFrame, reusing the per-frame quantities its observation already computed."""
        self.push(frame.body_pos, frame.body_rot, frame.root_vel, frame.root_ang,
                  frame.joint_tan_norm(spec), frame.key_rel(spec))

    def fill(self, ids, body_pos, body_rot, root_vel, root_ang) -> None:
        """Set whole windows ``(n, W, ...)`` of envs ``ids``, oldest frame first."""
        jt, kr = self._invariants(body_pos, body_rot)
        self._fill(ids, body_pos[:, :, 0], body_rot[:, :, 0], root_vel, root_ang, jt, kr)

    def fill_repeat(self, ids, body_pos, body_rot, root_vel, root_ang) -> None:
        """Fill windows of envs ``ids`` by repeating one frame ``(n, ...)``."""
        jt, kr = self._invariants(body_pos, body_rot)  # once per env, not once per repeated frame
        rep = lambda a: np.repeat(a[:, None], self.window, axis=1)  # noqa: E731
        self._fill(ids, *(rep(a) for a in (body_pos[:, 0], body_rot[:, 0], root_vel, root_ang, jt, kr)))

    def _fill(self, ids, root_pos, root_rot, root_vel, root_ang, jt, kr) -> None:
        ids = np.asarray(ids, dtype=int).reshape(-1, 1)
        chrono = (self._t + np.arange(self.window)) % self.window  # base slot of each frame, oldest first
        for slots in (chrono, chrono + self.window):
            self._root_pos[ids, slots] = root_pos
            self._root_rot[ids, slots] = root_rot
            self._joint_tn[ids, slots] = jt
            self._vecs[ids, slots, :-2] = kr
            self._vecs[ids, slots, -2] = root_vel
            self._vecs[ids, slots, -1] = root_ang

    # --- reading ------------------------------------------------------------------------
    def windows(self, dtype=np.float64) -> np.ndarray:
        """``(N, W, C)`` features, equal to ``window_features`` on the stored frames (rounded once
        to ``dtype``)."""
        out = np.empty((self.num_envs, self.window, self.num_features), dtype)
        root_p = self._window(self._root_pos)
        root_q = self._window(self._root_rot)
        c = self._cols
        vecs = self._window(self._vecs)
        vec_out = np.reshape(out[:, :, self._vec_cols], vecs.shape, copy=False)
        out[:, :, c["joint_rot"]] = self._window(self._joint_tn)
        if self._world:  # world axes: nothing to rotate
            out[:, :, c["root_pos"]] = root_p - root_p[:, -1:]
            out[:, :, c["root_pos"].start + 2] = root_p[..., 2]
            quat.to_tan_norm(root_q, out=out[:, :, c["root_rot"]])
            vec_out[...] = vecs
            return out
        hinv = quat.heading_inv_quat(root_q[:, -1:])  # (N, 1, 4): the last frame's heading
        rp = quat.rotate_yaw(hinv, root_p - root_p[:, -1:], out=out[:, :, c["root_pos"]])
        rp[..., 2] = root_p[..., 2]
        quat.to_tan_norm(quat.mul_yaw(hinv, root_q), out=out[:, :, c["root_rot"]])
        quat.rotate_yaw(hinv[:, :, None], vecs, out=vec_out)
        return out
