"""Batched rotation math on numpy arrays.

Quaternions are ``(..., 4)`` arrays in ``w, x, y, z`` order (MuJoCo's), Hamilton product,
acting on column vectors (``v' = q v q*``). Every function broadcasts over leading axes,
so one call handles a frame, a clip or a batch of simulated characters.
"""
from __future__ import annotations

import numpy as np

_EPS = 1e-12


def identity(shape: tuple[int, ...] = ()) -> np.ndarray:
    q = np.zeros(shape + (4,))
    q[..., 0] = 1.0
    return q


def normalize(q: np.ndarray) -> np.ndarray:
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), _EPS)


def conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def inv_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return rotate(conj(q), v)


def from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    angle = np.asarray(angle, dtype=float)[..., None]
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), _EPS)
    return np.concatenate([np.cos(angle / 2), axis * np.sin(angle / 2)], axis=-1)


def from_expmap(e: np.ndarray) -> np.ndarray:
    """Exponential map (axis * angle, ``(..., 3)``) to quaternion."""
    e = np.asarray(e, dtype=float)
    angle = np.linalg.norm(e, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x with its Taylor series near zero keeps small rotations exact.
    small = angle < 1e-6
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate([np.cos(half), e * scale], axis=-1)


def to_expmap(q: np.ndarray) -> np.ndarray:
    """Quaternion to exponential map, angle in [0, pi] (the shorter way round)."""
    q = normalize(q)
    q = np.where(q[..., :1] < 0, -q, q)
    w = np.clip(q[..., :1], -1.0, 1.0)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w)
    small = s < 1e-9
    scale = np.where(small, 2.0 / np.maximum(w, _EPS), angle / np.where(small, 1.0, s))
    return v * scale


def angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in [0, pi]."""
    q = normalize(q)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    close = sin_t < 1e-6
    wa = np.where(close, 1.0 - t, np.sin((1.0 - t) * theta) / np.where(close, 1.0, sin_t))
    wb = np.where(close, t, np.sin(t * theta) / np.where(close, 1.0, sin_t))
    return normalize(wa * a + wb * b)


def to_matrix(q: np.ndarray) -> np.ndarray:
    q = normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(..., 3, 3)`` to quaternion (w >= 0), robust on all branches."""
    m = np.asarray(m, dtype=float)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # Four candidate solutions; take the one with the largest (best conditioned) pivot.
    cands = np.stack(
        [
            np.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
            np.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
            np.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
            np.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )
    pivots = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = np.argmax(pivots, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = normalize(q)
    return np.where(q[..., :1] < 0, -q, q)


def to_tan_norm(q: np.ndarray) -> np.ndarray:
    """6D rotation: the rotated x axis followed by the rotated z axis."""
    x = rotate(q, np.broadcast_to(np.array([1.0, 0.0, 0.0]), q.shape[:-1] + (3,)))
    z = rotate(q, np.broadcast_to(np.array([0.0, 0.0, 1.0]), q.shape[:-1] + (3,)))
    return np.concatenate([x, z], axis=-1)


def from_tan_norm(t: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_tan_norm` for any 6 numbers: Gram-Schmidt, then a matrix."""
    x = t[..., :3]
    z = t[..., 3:6]
    x = x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), _EPS)
    z = z - np.sum(z * x, axis=-1, keepdims=True) * x
    z = z / np.maximum(np.linalg.norm(z, axis=-1, keepdims=True), _EPS)
    y = np.cross(z, x)
    return from_matrix(np.stack([x, y, z], axis=-1))


def heading(q: np.ndarray) -> np.ndarray:
    """Yaw angle of the rotated x axis in the ground (xy) plane; the world is Z-up."""
    x = rotate(q, np.broadcast_to(np.array([1.0, 0.0, 0.0]), q.shape[:-1] + (3,)))
    return np.arctan2(x[..., 1], x[..., 0])


def heading_quat(q: np.ndarray) -> np.ndarray:
    h = heading(q)
    return from_axis_angle(np.broadcast_to(np.array([0.0, 0.0, 1.0]), h.shape + (3,)), h)


def heading_inv_quat(q: np.ndarray) -> np.ndarray:
    """The yaw-only rotation that takes world vectors into the heading frame of ``q``."""
    return conj(heading_quat(q))


def quat_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest-arc rotation taking direction ``a`` onto direction ``b``."""
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), _EPS)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), _EPS)
    w = 1.0 + np.sum(a * b, axis=-1, keepdims=True)
    v = np.cross(a, b)
    # Opposite directions: any axis perpendicular to a will do.
    opposite = w[..., 0] < 1e-9
    if np.any(opposite):
        alt = np.cross(a, np.array([1.0, 0.0, 0.0]))
        alt2 = np.cross(a, np.array([0.0, 1.0, 0.0]))
        use2 = np.linalg.norm(alt, axis=-1, keepdims=True) < 1e-6
        alt = np.where(use2, alt2, alt)
        v = np.where(opposite[..., None], alt, v)
        w = np.where(opposite[..., None], 0.0, w)
    return normalize(np.concatenate([w, v], axis=-1))


def to_euler_xyz(q: np.ndarray) -> np.ndarray:
    """Intrinsic x-y-z angles (R = Rx(a) Ry(b) Rz(c)): the hinge-triple parameterisation."""
    m = to_matrix(q)
    # R = Rx Ry Rz  =>  R[0,2] = sin b, R[1,2] = -sin a cos b, R[2,2] = cos a cos b,
    #                   R[0,1] = -cos b sin c, R[0,0] = cos b cos c
    b = np.arcsin(np.clip(m[..., 0, 2], -1.0, 1.0))
    a = np.arctan2(-m[..., 1, 2], m[..., 2, 2])
    c = np.arctan2(-m[..., 0, 1], m[..., 0, 0])
    return np.stack([a, b, c], axis=-1)


def from_euler_xyz(e: np.ndarray) -> np.ndarray:
    e = np.asarray(e, dtype=float)
    ex = from_axis_angle(np.array([1.0, 0.0, 0.0]), e[..., 0])
    ey = from_axis_angle(np.array([0.0, 1.0, 0.0]), e[..., 1])
    ez = from_axis_angle(np.array([0.0, 0.0, 1.0]), e[..., 2])
    return mul(mul(ex, ey), ez)


def twist_angle(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Signed angle of the twist of ``q`` about ``axis`` (swing-twist decomposition)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    proj = np.sum(q[..., 1:] * axis, axis=-1)
    return 2.0 * np.arctan2(proj, q[..., 0])


def wrap_angle(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi
