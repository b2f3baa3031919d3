"""Physical plausibility of motions and feature windows: foot skating, ground penetration, joint limits.

Architecture: every metric works on one kinematic description, ``Kinematics`` (body
positions and rotations from forward kinematics, the joints' local rotations, the frame
rate), batched as ``(N, T, ...)``: N clips or windows of T frames. ``motion_kinematics``
builds it from a ``Motion``; ``window_kinematics`` from raw feature windows (poses through
``windows_to_poses``, i.e. the inverse GSI uses, in each window's own frame; the floor is
z = 0 in both, since the root-height channel is absolute). Joint limits are judged on the
joints' rotations decoded *without* the hinge projection ``windows_to_poses`` applies, so a
generated knee bent backwards counts as a violation.

Definitions (all in metres, seconds, radians):
  foot skating      mean horizontal speed (m/s) of a foot's lowest point over the frame pairs
                    where that point is within ``contact_height`` (2 cm) of the floor in both
                    frames; the point is the foot-box corner lowest in the first frame, followed
                    to the next frame, so a foot rolling over its toe does not count as sliding.
  ground penetration depth below z = 0 of the lowest foot-box corner ("foot") and of the lowest
                    of all body origins and foot corners ("body"); mean over frames and max.
  joint limits      fraction of joint dofs outside the character's limits: for a ball joint the
                    three components of its rotation's exponential map (the PD-target
                    parameterisation) against its per-axis limits, for a hinge the twist angle
                    about its axis against its range.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.character.humanoid import CharacterSpec, humanoid
from core.character.kinematics import forward_kinematics
from core.geom import quat

CONTACT_HEIGHT = 0.02


@dataclass(frozen=True)
class Kinematics:
    body_pos: np.ndarray   # (N, T, B, 3) world positions, floor at z = 0
    body_rot: np.ndarray   # (N, T, B, 4)
    joint_rot: np.ndarray  # (N, T, J, 4) local rotations of the non-root bodies (unprojected)
    fps: float


def motion_kinematics(motion, spec: CharacterSpec | None = None) -> Kinematics:
    spec = spec or humanoid()
    bp, br = forward_kinematics(spec, motion.root_pos, motion.root_rot, motion.joint_rot)
    return Kinematics(bp[None], br[None], np.asarray(motion.joint_rot)[None], float(motion.fps))


def window_kinematics(windows, spec: CharacterSpec | None = None, layout=None) -> Kinematics:
    """Kinematics of raw (denormalized) feature windows ``(N, W, C)``."""
    from core.motion.feature_inverse import windows_to_poses
    from core.motion.features import feature_layout

    spec = spec or humanoid()
    layout = layout or feature_layout(spec)
    w = np.asarray(windows.detach().cpu().numpy() if hasattr(windows, "detach") else windows, dtype=float)
    if w.ndim == 2:
        w = w[None]
    if w.ndim != 3 or w.shape[1:] != (layout.window, layout.per_frame):
        raise ValueError(f"expected raw feature windows (N, {layout.window}, {layout.per_frame}), "
                         f"got {tuple(w.shape)}")
    if not np.isfinite(w).all():
        raise ValueError("feature windows contain NaN or infinity")
    rp, rr, jr_projected = windows_to_poses(spec, layout, w)
    bp, br = forward_kinematics(spec, rp, rr, jr_projected)
    jr = w[..., layout.slice("joint_rot")]
    raw = quat.normalize(quat.from_tan_norm(jr.reshape(jr.shape[:-1] + (spec.num_joints, 6))))
    return Kinematics(bp, br, raw, float(layout.fps))


def foot_corners(spec: CharacterSpec, body_pos: np.ndarray, body_rot: np.ndarray) -> np.ndarray:
    """World positions of the 8 corners of each foot box, ``(..., 2, 8, 3)``."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    local = spec.foot_box_pos + signs * spec.foot_box_half
    fp = body_pos[..., spec.foot_indices, None, :]
    fr = body_rot[..., spec.foot_indices, None, :]
    lead = fr.shape[:-2]
    return fp + quat.rotate(np.broadcast_to(fr, lead + (8, 4)), np.broadcast_to(local, lead + (8, 3)))


def foot_skating(spec: CharacterSpec, kin: Kinematics, contact_height: float = CONTACT_HEIGHT) -> dict:
    """Mean sliding speed of planted feet and the fraction of (frame pair, foot) in contact."""
    c = foot_corners(spec, kin.body_pos, kin.body_rot)  # (N, T, 2, 8, 3)
    if c.shape[1] < 2:
        return {"skate_speed": 0.0, "contact_fraction": 0.0}
    k = np.argmin(c[:, :-1, ..., 2], axis=-1)[..., None, None]  # lowest corner at the first frame
    a = np.take_along_axis(c[:, :-1], k, axis=-2)[..., 0, :]  # (N, T-1, 2, 3)
    b = np.take_along_axis(c[:, 1:], k, axis=-2)[..., 0, :]
    contact = (a[..., 2] <= contact_height) & (b[..., 2] <= contact_height)
    speed = np.linalg.norm(b[..., :2] - a[..., :2], axis=-1) * kin.fps
    n = int(contact.sum())
    return {"skate_speed": float(speed[contact].mean()) if n else 0.0,
            "contact_fraction": float(contact.mean())}


def ground_penetration(spec: CharacterSpec, kin: Kinematics) -> dict:
    """Depth below the floor (m) of the lowest foot point and of the lowest body point."""
    c = foot_corners(spec, kin.body_pos, kin.body_rot)
    foot_low = c[..., 2].min(axis=(-1, -2))  # (N, T)
    body_low = np.minimum(foot_low, kin.body_pos[..., 2].min(axis=-1))
    fd, bd = np.maximum(0.0, -foot_low), np.maximum(0.0, -body_low)
    return {"foot_pen_mean": float(fd.mean()), "foot_pen_max": float(fd.max()),
            "body_pen_mean": float(bd.mean()), "body_pen_max": float(bd.max())}


def joint_angles(spec: CharacterSpec, joint_rot: np.ndarray) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Per moving joint: (name, angles (..., dofs), limits (dofs, 2))."""
    out = []
    for j, joint in enumerate(spec.joints):
        q = joint_rot[..., j, :]
        if joint.kind == "ball":
            ang = quat.to_expmap(q)
        elif joint.kind == "hinge":
            ang = quat.wrap_angle(quat.twist_angle(q, np.asarray(joint.axis)))[..., None]
        else:
            continue
        out.append((joint.name, ang, np.asarray(joint.limits, dtype=float)))
    return out


def joint_limit_violations(spec: CharacterSpec, kin: Kinematics, tolerance: float = 0.0) -> dict:
    """Fraction of joint dofs (over all frames) outside their limits by more than ``tolerance`` rad."""
    total, bad, excess, per = 0, 0, [], {}
    for name, ang, lim in joint_angles(spec, kin.joint_rot):
        over = np.maximum(lim[:, 0] - ang, 0.0) + np.maximum(ang - lim[:, 1], 0.0)
        v = over > tolerance
        total += v.size
        bad += int(v.sum())
        excess.append(over.ravel())
        per[name] = float(v.mean())
    ex = np.concatenate(excess) if excess else np.zeros(1)
    return {"limit_violation_fraction": bad / max(total, 1), "limit_excess_mean": float(ex.mean()),
            "limit_excess_max": float(ex.max()), "per_joint": per}


def quality(kin: Kinematics, spec: CharacterSpec | None = None,
            contact_height: float = CONTACT_HEIGHT) -> dict:
    """All metrics of one batch of kinematics, as a flat dict (``per_joint`` aside)."""
    spec = spec or humanoid()
    return (foot_skating(spec, kin, contact_height) | ground_penetration(spec, kin)
            | joint_limit_violations(spec, kin))


def window_quality(windows, spec: CharacterSpec | None = None, layout=None) -> dict:
    spec = spec or humanoid()
    return quality(window_kinematics(windows, spec, layout), spec)


def motion_quality(motion, spec: CharacterSpec | None = None) -> dict:
    spec = spec or humanoid()
    return quality(motion_kinematics(motion, spec), spec)
