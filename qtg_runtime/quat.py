"""Quaternion math over NumPy arrays.

Convention (the one place it is written down for the whole project):

* A quaternion is the last axis of an array, shape ``(..., 4)``, ordered
  ``(w, x, y, z)``: ``w`` is the scalar part.
* Unit quaternions represent rotations. ``mul(a, b)`` is the rotation ``b``
  followed by ``a`` (``rotate(mul(a, b), v) == rotate(a, rotate(b, v))``),
  the same order as matrix products.
* Vectors are ``(..., 3)`` arrays ``(x, y, z)``; the world is Y-up.
* Angles are radians unless a name says degrees.

Every function broadcasts over leading dimensions and is a small pure
function in the style of Daniel Holden's ``quat.py``.
"""

import numpy as np

EPS = 1e-8

AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


def identity(shape=()):
    """Identity quaternions of shape ``shape + (4,)``."""
    q = np.zeros(tuple(shape) + (4,))
    q[..., 0] = 1.0
    return q


def normalize(q, eps=EPS):
    """Unit quaternions ``(..., 4)``; a zero-norm input becomes the identity."""
    q = np.asarray(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    safe = np.where(n > eps, n, 1.0)
    out = q / safe
    return np.where(n > eps, out, identity(q.shape[:-1]).astype(out.dtype))


def mul(a, b):
    """Hamilton product ``a * b`` of ``(..., 4)`` arrays (rotation ``b`` then ``a``)."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def conj(q):
    """Conjugate ``(w, -x, -y, -z)``: the inverse of a unit quaternion."""
    return np.asarray(q) * np.array([1.0, -1.0, -1.0, -1.0])


def inv(q):
    """Inverse of any non-zero quaternion ``(..., 4)``."""
    q = np.asarray(q)
    return conj(q) / np.sum(q * q, axis=-1, keepdims=True)


def inv_mul(a, b):
    """``inv(a) * b`` for unit quaternions."""
    return mul(conj(a), b)


def mul_inv(a, b):
    """``a * inv(b)`` for unit quaternions."""
    return mul(a, conj(b))


def rotate(q, v):
    """Rotate vectors ``v`` ``(..., 3)`` by unit quaternions ``q`` ``(..., 4)``."""
    q = np.asarray(q)
    v = np.asarray(v)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def dot(a, b):
    """Four-dimensional dot product, shape ``(...)``."""
    return np.sum(a * b, axis=-1)


def abs(q):
    """The representative of ``q`` with ``w >= 0`` (q and -q are one rotation)."""
    q = np.asarray(q)
    return np.where(q[..., :1] < 0.0, -q, q)


def unroll(q, axis=0):
    """Hemisphere continuity along ``axis``: flip signs so that neighbours have a
    non-negative dot product. ``q`` is ``(..., 4)`` with time on ``axis``."""
    q = np.moveaxis(np.array(q, copy=True), axis, 0)
    # A frame is flipped when an odd number of sign changes precede it.
    d = np.sum(q[1:] * q[:-1], axis=-1) < 0.0
    flips = np.cumsum(d, axis=0) % 2 == 1
    q[1:] = np.where(flips[..., None], -q[1:], q[1:])
    return np.moveaxis(q, 0, axis)


def from_angle_axis(angle, axis):
    """Quaternions from angles ``(...)`` and unit axes ``(..., 3)``."""
    angle = np.asarray(angle)[..., None]
    return np.concatenate([np.cos(angle / 2.0), np.sin(angle / 2.0) * axis], axis=-1)


def to_angle_axis(q, eps=EPS):
    """``(angle, axis)`` of unit quaternions: angles ``(...)`` in [0, pi] and unit
    axes ``(..., 3)`` (the x axis where the angle is zero)."""
    q = abs(normalize(q))
    s = np.linalg.norm(q[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    axis = np.where(s[..., None] > eps, q[..., 1:] / np.maximum(s, eps)[..., None], AXES["x"])
    return angle, axis


def log(q, eps=EPS):
    """Quaternion logarithm of unit quaternions: ``(..., 3)``, half the rotation vector."""
    q = np.asarray(q)
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    half = np.arctan2(s, q[..., :1])
    scale = np.where(s > eps, half / np.maximum(s, eps), 1.0 / np.where(np.abs(q[..., :1]) > eps, q[..., :1], 1.0))
    return q[..., 1:] * scale


def exp(v, eps=EPS):
    """Quaternion exponential of ``(..., 3)`` vectors: unit quaternions ``(..., 4)``."""
    v = np.asarray(v)
    half = np.linalg.norm(v, axis=-1, keepdims=True)
    sinc = np.where(half > eps, np.sin(half) / np.maximum(half, eps), 1.0)
    return np.concatenate([np.cos(half), v * sinc], axis=-1)


def to_scaled_angle_axis(q):
    """Rotation vectors ``(..., 3)`` (axis times angle) of unit quaternions, shortest path."""
    return 2.0 * log(abs(q))


def from_scaled_angle_axis(v):
    """Unit quaternions from rotation vectors ``(..., 3)``."""
    return exp(np.asarray(v) / 2.0)


def slerp(a, b, t, eps=1e-6):
    """Shortest-path spherical interpolation from ``a`` to ``b`` ``(..., 4)`` at ``t``
    ``(...)`` (0 gives ``a``, 1 gives ``b`` or ``-b``)."""
    a = np.asarray(a)
    b = np.asarray(b)
    t = np.asarray(t)[..., None]
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0.0, -b, b)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    sin_theta = np.sin(theta)
    close = sin_theta < eps
    safe = np.where(close, 1.0, sin_theta)
    wa = np.where(close, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(close, t, np.sin(t * theta) / safe)
    return normalize(wa * a + wb * b)


def to_matrix(q):
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)``."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1).reshape(q.shape[:-1] + (3, 3))


def from_matrix(m):
    """Unit quaternions ``(..., 4)`` (``w >= 0``) of rotation matrices ``(..., 3, 3)``.

    Uses the numerically best of the four standard branches per element."""
    m = np.asarray(m, dtype=np.float64)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    candidates = np.stack([
        np.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
        np.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
        np.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
        np.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
    ], axis=-2)
    traces = np.stack([m00 + m11 + m22, m00, m11, m22], -1)
    traces[..., 1:] = np.stack([m00 - m11 - m22, m11 - m00 - m22, m22 - m00 - m11], -1)
    best = np.argmax(traces, axis=-1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    return abs(normalize(q))


def from_euler(angles, order="zxy"):
    """Quaternions from Euler angles ``(..., 3)`` in radians.

    ``order`` names the axes in the order they appear in the angle array, and the
    rotation is intrinsic in that order, as BVH defines it: for ``"zxy"`` the result
    is ``Rz * Rx * Ry``.
    """
    order = order.lower()
    angles = np.asarray(angles)
    q = from_angle_axis(angles[..., 0], AXES[order[0]])
    for i in (1, 2):
        q = mul(q, from_angle_axis(angles[..., i], AXES[order[i]]))
    return q


def to_euler(q, order="zxy"):
    """Euler angles ``(..., 3)`` in radians such that ``from_euler(to_euler(q, o), o)``
    is the rotation ``q``. Any of the 12 orders (Tait-Bryan and proper Euler)."""
    order = order.lower()
    m = to_matrix(normalize(q))
    i, j, k = ("xyz".index(c) for c in order)
    if i == k:
        return _to_proper_euler(m, i, j)
    # R = R_i(a) R_j(b) R_k(c); sign of the permutation (i, j, k).
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    b = np.arcsin(np.clip(sign * m[..., i, k], -1.0, 1.0))
    a = np.arctan2(-sign * m[..., j, k], m[..., k, k])
    c = np.arctan2(-sign * m[..., i, j], m[..., i, i])
    # Gimbal lock: put the whole remaining rotation into the first angle.
    lock = np.abs(sign * m[..., i, k]) > 1.0 - 1e-9
    a_lock = np.arctan2(sign * m[..., k, j], m[..., j, j])
    a = np.where(lock, a_lock, a)
    c = np.where(lock, 0.0, c)
    return np.stack([a, b, c], axis=-1)


def _to_proper_euler(m, i, j):
    """Angles for ``R = R_i(a) R_j(b) R_i(c)`` from matrices ``(..., 3, 3)``."""
    k = 3 - i - j
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    b = np.arccos(np.clip(m[..., i, i], -1.0, 1.0))
    a = np.arctan2(m[..., j, i], -sign * m[..., k, i])
    c = np.arctan2(m[..., i, j], sign * m[..., i, k])
    lock = np.abs(np.sin(b)) < 1e-9
    # At b = 0 (or pi) only a + c (or a - c) is defined: keep it in a.
    a_lock = np.arctan2(sign * m[..., k, j], m[..., j, j])
    a = np.where(lock, a_lock, a)
    c = np.where(lock, 0.0, c)
    return np.stack([a, b, c], axis=-1)


def between(a, b):
    """Shortest rotations ``(..., 4)`` taking unit vectors ``a`` to ``b`` ``(..., 3)``."""
    c = np.cross(a, b)
    w = np.sqrt(np.sum(a * a, axis=-1) * np.sum(b * b, axis=-1)) + np.sum(a * b, axis=-1)
    return normalize(np.concatenate([w[..., None], c], axis=-1))
