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


def _out(shape_a: tuple, shape_b: tuple, dtype, size: int) -> np.ndarray:
    """An empty result array of the broadcast leading shape (float64 unless the inputs are floats)."""
    dtype = dtype if dtype.kind == "f" else np.float64
    shape = shape_a if shape_a == shape_b or not shape_b else np.broadcast_shapes(shape_a, shape_b)
    return np.empty(shape + (size,), dtype)


# mul and rotate are the env's innermost loops (dozens of calls per control step on arrays of
# a few thousand rows). Component arithmetic written straight into the output avoids the
# moveaxis/stack/np.cross machinery, which cost more than the math at these sizes. The
# formulas and their order of operations are those of the np.stack / np.cross versions they
# replace, so the results are bit for bit the same (tests/test_quat_fast.py).
def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = np.asarray(a), np.asarray(b)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = _out(a.shape[:-1], b.shape[:-1], np.result_type(a, b), 4)
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def rotate(q: np.ndarray, v: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``: v + w t + u x t, t = 2 u x v.

    ``out`` (optional) receives the result, e.g. a slice of a feature or observation array;
    a float32 ``out`` gets the float64 result rounded, as ``astype`` would.
    """
    q, v = np.asarray(q), np.asarray(v)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    if out is None:
        out = _out(q.shape[:-1], v.shape[:-1], np.result_type(q, v), 3)
    out[..., 0] = vx + w * tx + (y * tz - z * ty)
    out[..., 1] = vy + w * ty + (z * tx - x * tz)
    out[..., 2] = vz + w * tz + (x * ty - y * tx)
    return out


def inv_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return rotate(conj(q), v)


def rotate_yaw(q: np.ndarray, v: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """:func:`rotate` for rotations about z, ``q = (w, 0, 0, z)`` (``heading_inv_quat``'s kind);
    the x, y components are taken to be 0 without being read.

    Why: every feature window and observation rotates vectors into a heading frame. With
    x = y = 0, the terms of ``rotate`` that multiply them are zeros and drop out exactly, so
    this is the same arithmetic minus those terms: equal to ``rotate`` bit for bit on finite
    input (up to the sign of a zero), with 11 numpy operations instead of 27.
    """
    q, v = np.asarray(q), np.asarray(v)
    w, z = q[..., 0], q[..., 3]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    tx = -2.0 * (z * vy)
    ty = 2.0 * (z * vx)
    if out is None:
        out = _out(q.shape[:-1], v.shape[:-1], np.result_type(q, v), 3)
    out[..., 0] = vx + w * tx - z * ty
    out[..., 1] = vy + w * ty + z * tx
    out[..., 2] = vz
    return out


def mul_yaw(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`mul` for a rotation about z on the left, ``a = (w, 0, 0, z)``; as :func:`rotate_yaw`,
    the zero terms drop out exactly (12 operations instead of 28, same numbers on finite input)."""
    a, b = np.asarray(a), np.asarray(b)
    aw, az = a[..., 0], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = _out(a.shape[:-1], b.shape[:-1], np.result_type(a, b), 4)
    out[..., 0] = aw * bw - az * bz
    out[..., 1] = aw * bx - az * by
    out[..., 2] = aw * by + az * bx
    out[..., 3] = aw * bz + az * bw
    return out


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


_X_AXIS = np.array([1.0, 0.0, 0.0])
_Z_AXIS = np.array([0.0, 0.0, 1.0])


def to_tan_norm(q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """6D rotation: the rotated x axis followed by the rotated z axis (into ``out`` if given).

    Written as :func:`rotate` of the unit x and z axes with the terms that multiply their zero
    components left out (they are exact zeros): the same numbers as ``rotate`` on finite input,
    up to the sign of a zero, in a third of the operations (the features and observations
    take tan-norms of every joint every control step).
    """
    q = np.asarray(q)
    q = q.astype(np.result_type(q, _X_AXIS), copy=False)  # as rotate(q, float64 axis) promotes
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    if out is None:
        out = _out(q.shape[:-1], (), q.dtype, 6)
    x2, y2, z2 = 2.0 * x, 2.0 * y, 2.0 * z
    nx2, ny2 = -x2, -y2
    # rotate(q, e_x): t = (0, 2z, -2y)
    out[..., 0] = 1.0 + (y * ny2 - z * z2)
    out[..., 1] = w * z2 - x * ny2
    out[..., 2] = w * ny2 + x * z2
    # rotate(q, e_z): t = (2y, -2x, 0)
    out[..., 3] = w * y2 - z * nx2
    out[..., 4] = w * nx2 + z * y2
    out[..., 5] = 1.0 + (x * nx2 - y * y2)
    return out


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
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    y2, z2 = 2.0 * y, 2.0 * z
    ny2 = -y2
    # The x and y of rotate(q, e_x), as in to_tan_norm. The leading 0.0 + is rotate's own first
    # term: it turns a -0 into +0, which arctan2 would otherwise read as -pi instead of pi.
    return np.arctan2(0.0 + w * z2 - x * ny2, 1.0 + (y * ny2 - z * z2))


def yaw_quat(h: np.ndarray) -> np.ndarray:
    """The rotation by angles ``h`` about the world z axis: ``from_axis_angle(z, h)``, whose x and y
    are exact zeros (written as such rather than computed as 0 * sin)."""
    half = np.asarray(h, dtype=float) / 2
    q = np.zeros(half.shape + (4,))
    q[..., 0] = np.cos(half)
    q[..., 3] = np.sin(half)
    return q


def heading_quat(q: np.ndarray) -> np.ndarray:
    return yaw_quat(heading(q))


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
