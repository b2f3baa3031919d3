"""BVH channels to joint transforms, component-major for speed.

Arrays here are laid out (components, joints, frames), so the per-joint loops of forward
kinematics touch contiguous rows; ``BvhClip`` transposes the results to (frames, joints, ·).
Quaternions are (w, x, y, z), Hamilton, as in ``core.geom.quat``.
"""
from __future__ import annotations

import numpy as np

_AXIS = {"X": 0, "Y": 1, "Z": 2}


def local_rotations_cm(clip) -> np.ndarray:
    """(4, J, T) local rotations from the rotation channels, composed in listed order."""
    sk = clip.skeleton
    t = clip.num_frames
    cols = np.ascontiguousarray(clip.frames.T)
    out = np.zeros((4, sk.num_joints, t))
    out[0] = 1.0
    for j, chans in enumerate(sk.channels):
        start = sk.channel_starts[j]
        q = None
        for k, c in enumerate(chans):
            if not c.endswith("rotation"):
                continue
            half = np.deg2rad(cols[start + k]) * 0.5
            q = _qmul_axis(q, _AXIS[c[0]], np.cos(half), np.sin(half), t)
        if q is not None:
            w, x, y, z = q
            inv = 1.0 / np.sqrt(w * w + x * x + y * y + z * z)
            out[0, j], out[1, j], out[2, j], out[3, j] = w * inv, x * inv, y * inv, z * inv
    return out

def local_translations_cm(clip) -> np.ndarray:
    """(3, J, T) local translations: OFFSETs, with position channels replacing their components."""
    sk = clip.skeleton
    out = np.empty((3, sk.num_joints, clip.num_frames))
    out[...] = sk.offsets.T[:, :, None]
    for j, chans in enumerate(sk.channels):
        start = sk.channel_starts[j]
        for k, c in enumerate(chans):
            if c.endswith("position"):
                out[_AXIS[c[0]], j] = clip.frames[:, start + k]
    return out


def _qmul_axis(q, axis: int, c: np.ndarray, s: np.ndarray, t: int):
    """q * (c, s * e_axis) for component tuples q = (w, x, y, z); q None means identity."""
    if q is None:
        zero = np.zeros(t)
        return (c, s, zero, zero.copy()) if axis == 0 else (
            (c, zero, s, zero.copy()) if axis == 1 else (c, zero, zero.copy(), s))
    w, x, y, z = q
    if axis == 0:
        return (w * c - x * s, w * s + x * c, y * c + z * s, z * c - y * s)
    if axis == 1:
        return (w * c - y * s, x * c - z * s, w * s + y * c, z * c + x * s)
    return (w * c - z * s, x * c + y * s, y * c - x * s, w * s + z * c)


def forward_kinematics_cm(parents, lp: np.ndarray, lq: np.ndarray):
    """Component-major FK: lp (3, J, T), lq (4, J, T) -> world gp (3, J, T), gq (4, J, T).
    Parents precede children."""
    gp = np.empty_like(lp)
    gq = np.empty_like(lq)
    for j, p in enumerate(parents):
        if p < 0:
            gp[:, j] = lp[:, j]
            gq[:, j] = lq[:, j]
            continue
        w, x, y, z = gq[0, p], gq[1, p], gq[2, p], gq[3, p]
        vx, vy, vz = lp[0, j], lp[1, j], lp[2, j]
        tx = 2.0 * (y * vz - z * vy)
        ty = 2.0 * (z * vx - x * vz)
        tz = 2.0 * (x * vy - y * vx)
        gp[0, j] = gp[0, p] + vx + w * tx + (y * tz - z * ty)
        gp[1, j] = gp[1, p] + vy + w * ty + (z * tx - x * tz)
        gp[2, j] = gp[2, p] + vz + w * tz + (x * ty - y * tx)
        bw, bx, by, bz = lq[0, j], lq[1, j], lq[2, j], lq[3, j]
        gq[0, j] = w * bw - x * bx - y * by - z * bz
        gq[1, j] = w * bx + x * bw + y * bz - z * by
        gq[2, j] = w * by - x * bz + y * bw + z * bx
        gq[3, j] = w * bz + x * by - y * bx + z * bw
    return gp, gq
