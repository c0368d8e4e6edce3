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

import functools

import numpy as np

EPS = 1e-8

AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


def identity(shape=()):
    """Identity quaternions of shape ``shape + (4,)``."""
    q = np.zeros(tuple(shape) + (4,))
    q[..., 0] = 1.0
    return q


def length(v, keepdims=False):
    """Euclidean norms of ``(..., K)`` arrays over their last axis: ``(...)``, or
    ``(..., 1)`` with ``keepdims``. The same values, bit for bit, as
    ``np.linalg.norm(v, axis=-1)`` (the squares are summed in its order), without its
    overhead on small arrays, and on large ones as a few whole-array operations:
    several times faster on the short axes of quaternions and vectors, where a
    reduction over the last axis is slow."""
    v = np.asarray(v)
    if not np.issubdtype(v.dtype, np.inexact):  # whole numbers: squared as floats, as np.linalg.norm does
        v = v.astype(np.float64)
    if v.size < 2048:  # (measured: where the reduction's fixed cost stops winning; empty arrays too)
        return np.sqrt(np.add.reduce(v * v, axis=-1, keepdims=keepdims))
    total = v[..., 0] * v[..., 0]
    for i in range(1, v.shape[-1]):
        total = total + v[..., i] * v[..., i]
    n = np.sqrt(total)
    return n[..., None] if keepdims else n


@functools.lru_cache(maxsize=None)
def _norm_limits(dtype):
    """The norms ``(lo, hi)`` between which a quaternion's squares of ``dtype`` neither
    overflow nor lose precision by underflow."""
    info = np.finfo(dtype)
    return float(np.sqrt(info.tiny)) * 2, float(np.sqrt(info.max)) / 2


def normalize(q, eps=EPS):
    """Unit quaternions ``(..., 4)`` from quaternions of any scale; a zero-norm input
    becomes the identity. A quaternion whose squares would overflow or underflow (a norm
    beyond about ``1e-154 .. 1e154`` in float64, ``1e-19 .. 1e19`` in float32) is divided
    by its largest component first; the rest are divided by their norm alone, so their
    rounding does not change."""
    q = np.asarray(q)
    with np.errstate(over="ignore", under="ignore"):
        n = length(q, keepdims=True)
    lo, hi = _norm_limits(n.dtype)
    if n.size and not lo < n.min() <= n.max() < hi:  # some squares may have overflowed or underflowed (zero too)
        extreme = (n >= hi) | (n <= lo)
        big = np.abs(q).max(axis=-1, keepdims=True)
        q = q / np.where(extreme & (big > 0) & (big < np.inf), big, 1.0)
        n = length(q, keepdims=True)
    ok = n > eps
    out = q / np.where(ok, n, 1.0)
    if ok.all():  # the usual case: no identity to put in (a whole array of them costs as much as the division)
        return out
    return np.where(ok, out, identity(q.shape[:-1]).astype(out.dtype))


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


def align_signs(q, ref):
    """``q`` ``(..., 4)`` with each quaternion's sign chosen nearest ``ref`` (broadcast
    against ``q``): the same rotations, with ``dot(q, ref) >= 0``."""
    q = np.asarray(q)
    return np.where(np.sum(q * ref, axis=-1, keepdims=True) < 0.0, -q, q)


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
    s = length(q[..., 1:])
    angle = 2.0 * np.arctan2(s, q[..., 0])
    axis = np.where(s[..., None] > eps, q[..., 1:] / np.maximum(s, eps)[..., None], AXES["x"])
    return angle, axis


def log(q, eps=EPS):
    """Quaternion logarithm of unit quaternions: ``(..., 3)``, half the rotation vector."""
    q = np.asarray(q)
    s = length(q[..., 1:], keepdims=True)
    half = np.arctan2(s, q[..., :1])
    scale = np.where(s > eps, half / np.maximum(s, eps), 1.0 / np.where(np.abs(q[..., :1]) > eps, q[..., :1], 1.0))
    return q[..., 1:] * scale


def exp(v, eps=EPS):
    """Quaternion exponential of ``(..., 3)`` vectors: unit quaternions ``(..., 4)``."""
    v = np.asarray(v)
    half = length(v, keepdims=True)
    cos = np.cos(half)
    out = np.empty(v.shape[:-1] + (4,), cos.dtype)
    out[..., :1] = cos
    np.multiply(v, np.where(half > eps, np.sin(half) / np.maximum(half, eps), 1.0), out=out[..., 1:])
    return out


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


def slerp_path(a, b, s, eps=1e-6):
    """:func:`slerp` from unit quaternions ``a`` to ``b`` ``(..., 4)`` at each of the
    fractions ``s`` ``(L,)``: ``(..., L, 4)``. Each arc is found once and its ``L`` points
    are one small matrix product, which is several times faster than broadcasting
    :func:`slerp` over a new axis; the points are unit to rounding (not re-normalised)."""
    a, b, s = np.asarray(a), np.asarray(b), np.asarray(s, dtype=np.float64)
    d = np.einsum("...i,...i->...", a, b)
    b = np.where(d[..., None] < 0.0, -b, b)
    theta = np.arccos(np.minimum(np.abs(d), 1.0))[..., None]  # (..., 1)
    sin_theta = np.sin(theta)
    close = sin_theta < eps
    safe = np.where(close, 1.0, sin_theta)
    wa = np.where(close, 1.0 - s, np.sin((1.0 - s) * theta) / safe)  # (..., L)
    wb = np.where(close, s, np.sin(s * theta) / safe)
    return np.matmul(np.stack([wa, wb], axis=-1), np.stack([a, b], axis=-2))  # (..., L, 2) @ (..., 2, 4)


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
    order = _check_order(order)
    angles = np.asarray(angles)
    if angles.shape[-1:] != (3,):
        raise ValueError(f"from_euler: angles must have shape (..., 3), got {angles.shape}")
    q = from_angle_axis(angles[..., 0], AXES[order[0]])
    for i in (1, 2):
        q = mul(q, from_angle_axis(angles[..., i], AXES[order[i]]))
    return q


# The 12 rotation orders: 6 Tait-Bryan, 6 proper Euler.
ORDERS = ("xyz", "xzy", "yxz", "yzx", "zxy", "zyx", "xyx", "xzx", "yxy", "yzy", "zxz", "zyz")


def to_euler(q, order="zxy", eps=1e-12):
    """Euler angles ``(..., 3)`` in radians such that ``from_euler(to_euler(q, o), o)``
    is the rotation ``q``, for any of the 12 orders (Tait-Bryan and proper Euler).

    The middle angle is in ``[-pi/2, pi/2]`` (Tait-Bryan) or ``[0, pi]`` (proper),
    the others in ``[-pi, pi]``. At gimbal lock the free rotation goes into the
    first angle and the last is zero.

    Works on the quaternion directly (Bernardes & Viollet 2022, "Quaternion to
    Euler angles conversion: a direct, general and computationally efficient
    method"): half-angle sums and differences from ``arctan2`` stay accurate to
    rounding error right up to gimbal lock, where an ``arcsin`` of a matrix entry
    loses half the digits.
    """
    order = _check_order(order)
    q = normalize(np.asarray(q, dtype=np.float64))
    # from_euler's intrinsic R_o0(a0) R_o1(a1) R_o2(a2) is the extrinsic sequence
    # (i, j, k) = (o2, o1, o0) with angles (t1, t2, t3) = (a2, a1, a0).
    i, j, k = (1 + "xyz".index(c) for c in order[::-1])
    proper = i == k
    if proper:
        k = 6 - i - j
    e = (i - j) * (j - k) * (k - i) / 2.0  # +1 for an even permutation, -1 for odd
    w, qi, qj, qk = q[..., 0], q[..., i], q[..., j], q[..., k]
    if proper:
        a, b, c, d = w, qi, qj, qk * e
    else:
        a, b, c, d = w - qj, qi + qk * e, qj + w, qk * e - qi
    t2 = 2.0 * np.arctan2(np.hypot(c, d), np.hypot(a, b))
    plus = np.arctan2(b, a)
    minus = np.arctan2(d, c)
    # Gimbal lock: only t1 + t3 (t2 = 0) or t3 - t1 (t2 = pi) is defined; set t1 = 0.
    lock0 = np.abs(t2) < eps
    lock1 = np.abs(t2 - np.pi) < eps
    t1 = np.where(lock0 | lock1, 0.0, plus - minus)
    t3 = np.where(lock0, 2.0 * plus, np.where(lock1, 2.0 * minus, plus + minus))
    if not proper:
        t3 = e * t3
        t2 = t2 - np.pi / 2.0
    return np.stack([_wrap(t3), t2, _wrap(t1)], axis=-1)


def _wrap(a):
    """Angles in ``[-2 pi, 2 pi]`` wrapped to ``[-pi, pi]``."""
    return np.where(a > np.pi, a - 2.0 * np.pi, np.where(a < -np.pi, a + 2.0 * np.pi, a))


def _check_order(order):
    order = str(order).lower()
    if len(order) != 3 or any(c not in "xyz" for c in order) or order[0] == order[1] or order[1] == order[2]:
        raise ValueError(f"Euler order must be 3 of the axes 'xyz', no axis twice in a row (e.g. 'zxy', 'xyx'), got {order!r}")
    return order


def between(a, b, eps=EPS):
    """Shortest rotations ``(..., 4)`` taking the directions of vectors ``a`` to those
    of ``b`` ``(..., 3)``. Opposite vectors give a half turn about an axis
    perpendicular to ``a``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c = np.cross(a, b)
    scale = np.sqrt(np.sum(a * a, axis=-1) * np.sum(b * b, axis=-1))
    w = scale + np.sum(a * b, axis=-1)
    q = np.concatenate([w[..., None], c], axis=-1)
    # Opposite directions: w and c vanish; turn half way round about any perpendicular.
    opposite = (length(q) <= eps * np.maximum(scale, eps)) & (scale > 0.0)
    if np.any(opposite):
        helper = np.where(np.abs(a[..., :1]) < 0.9, AXES["x"], AXES["y"])
        perp = np.cross(a, helper)
        q = np.where(opposite[..., None], np.concatenate([np.zeros_like(w)[..., None], perp], axis=-1), q)
    return normalize(q)
