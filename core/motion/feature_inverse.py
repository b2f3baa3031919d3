"""Feature windows back to poses: the inverse of the pose channels of ``window_features``.

Used by generative state init (GSI) and by the prior's sampler to turn generated windows
into clips. Velocity channels are not used: poses are what the window defines exactly.
"""
from __future__ import annotations

import numpy as np

from core.character.humanoid import CharacterSpec
from core.geom import quat
from core.motion.motion import Motion


def windows_to_poses(spec: CharacterSpec, layout, windows: np.ndarray):
    """Root positions ``(n, W, 3)``, root rotations ``(n, W, 4)`` and joint rotations ``(n, W, J, 4)``.

    Coordinates are those of the window's own frame: the last frame's root stands above the
    origin, with heading 0 for heading-frame windows and its world heading for world-frame ones.
    """
    w = np.asarray(windows, dtype=float)
    root_pos = w[..., layout.slice("root_pos")].copy()
    root_rot = quat.from_tan_norm(w[..., layout.slice("root_rot")])
    jr = w[..., layout.slice("joint_rot")]
    joint_rot = quat.from_tan_norm(jr.reshape(jr.shape[:-1] + (spec.num_joints, 6)))
    for j, joint in enumerate(spec.joints):
        if joint.kind == "fixed":
            joint_rot[..., j, :] = quat.identity()
        elif joint.kind == "hinge":
            ang = quat.wrap_angle(quat.twist_angle(joint_rot[..., j, :], joint.axis))
            lo, hi = joint.limits[0]
            joint_rot[..., j, :] = quat.from_axis_angle(np.asarray(joint.axis), np.clip(ang, lo, hi))
    return root_pos, quat.normalize(root_rot), quat.normalize(joint_rot)


def window_to_motion(spec: CharacterSpec, layout, window: np.ndarray, name: str = "sample") -> Motion:
    """One window as a short clip at the feature rate (last frame above the origin)."""
    rp, rr, jr = windows_to_poses(spec, layout, window[None])
    return Motion(fps=float(layout.fps), root_pos=rp[0], root_rot=rr[0], joint_rot=jr[0], loop="clamp",
                  name=name, character_id=spec.character_id, meta={"format": "prior-sample"}).validated(name)
