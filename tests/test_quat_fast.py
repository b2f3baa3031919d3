"""The hot-path quaternion kernels equal the textbook np.cross / np.stack formulas.

``core.geom.quat`` writes ``mul``, ``rotate``, ``to_tan_norm`` and ``rotate_yaw`` as component
arithmetic for speed; every feature, observation and the prior's training data go through
them, so they must give the same numbers as the plain formulas kept here as references
(bit for bit; zeros may differ in sign, which ``assert_array_equal`` ignores).
"""
from __future__ import annotations

import numpy as np
import pytest

from core.geom import quat


def ref_mul(a, b):
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def ref_rotate(q, v):
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def ref_tan_norm(q):
    x = ref_rotate(q, np.broadcast_to(np.array([1.0, 0.0, 0.0]), q.shape[:-1] + (3,)))
    z = ref_rotate(q, np.broadcast_to(np.array([0.0, 0.0, 1.0]), q.shape[:-1] + (3,)))
    return np.concatenate([x, z], axis=-1)


def _quats(rng, shape):
    q = quat.normalize(rng.normal(size=shape + (4,)))
    flat = q.reshape(-1, 4)
    special = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1], [-1, 0, 0, 0], [0.5, 0.5, -0.5, 0.5]])  # exact zeros
    k = min(len(flat), len(special))
    flat[:k] = special[:k]
    return q


SHAPES = [((300, 15), (300, 15)), ((40, 1), (40, 10)), ((), (7,)), ((6,), ())]


@pytest.mark.parametrize("qs,vs", SHAPES)
def test_mul_rotate_tan_norm_equal_reference(qs, vs):
    rng = np.random.default_rng(0)
    q, q2, v = _quats(rng, qs), _quats(rng, vs), rng.normal(size=vs + (3,))
    for got, want in ((quat.mul(q, q2), ref_mul(q, q2)), (quat.rotate(q, v), ref_rotate(q, v)),
                      (quat.to_tan_norm(q), ref_tan_norm(q))):
        assert got.shape == want.shape and got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)


def test_rotate_yaw_equals_rotate_for_heading_quaternions():
    rng = np.random.default_rng(1)
    q = _quats(rng, (200,))
    q[7] = [np.cos(np.pi / 2), 0.0, 0.0, np.sin(np.pi / 2)]  # facing -x
    hinv = quat.heading_inv_quat(q)
    v = rng.normal(size=(200, 6, 3))
    v[0] = 0.0
    np.testing.assert_array_equal(quat.rotate_yaw(hinv[:, None], v), ref_rotate(hinv[:, None], v))
    np.testing.assert_array_equal(quat.rotate_yaw(hinv, v[:, 0]), quat.rotate(hinv, v[:, 0]))


def ref_heading_inv(q):
    x = ref_rotate(q, np.broadcast_to(np.array([1.0, 0.0, 0.0]), q.shape[:-1] + (3,)))
    h = np.arctan2(x[..., 1], x[..., 0])
    axis = np.broadcast_to(np.array([0.0, 0.0, 1.0]), h.shape + (3,))
    return h, np.concatenate([np.cos(h / 2)[..., None], axis * np.sin(h / 2)[..., None]], -1) * [1, -1, -1, -1]


def test_heading_and_yaw_mul_equal_reference():
    rng = np.random.default_rng(3)
    q = _quats(rng, (300,))
    q[10:20] = [[w, 0.0, y, 0.0] for w in (-0.5, 0.5) for y in (-0.9, -0.7, 0.0, 0.7, 0.9)]  # upside down, x = 0
    h, hinv = ref_heading_inv(q)
    np.testing.assert_array_equal(quat.heading(q), h)
    np.testing.assert_array_equal(quat.heading_inv_quat(q), hinv)
    np.testing.assert_array_equal(quat.mul_yaw(hinv, q), ref_mul(hinv, q))


def test_out_argument_rounds_like_astype():
    rng = np.random.default_rng(2)
    q, v = _quats(rng, (50,)), rng.normal(size=(50, 3))
    out = np.zeros((50, 9), np.float32)
    quat.rotate(q, v, out=out[:, 0:3])
    quat.to_tan_norm(q, out=out[:, 3:9])
    np.testing.assert_array_equal(out, np.concatenate([ref_rotate(q, v), ref_tan_norm(q)], -1).astype(np.float32))


def test_dtypes_follow_numpy_promotion():
    q32 = quat.identity((3,)).astype(np.float32)
    assert quat.rotate(q32, np.ones((3, 3), np.float32)).dtype == np.float32
    assert quat.rotate(q32, np.ones((3, 3))).dtype == np.float64
    assert quat.to_tan_norm(q32).dtype == ref_tan_norm(q32).dtype == np.float64
    assert quat.mul(q32, q32).dtype == np.float32
