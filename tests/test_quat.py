"""Quaternion math: identities as hypothesis properties, checked against matrices built by hand."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from qtg_runtime import quat

ORDERS = ["xyz", "xzy", "yxz", "yzx", "zxy", "zyx", "xyx", "xzx", "yxy", "yzy", "zxz", "zyz"]

unit = st.floats(-1.0, 1.0, allow_nan=False)
raw_quats = st.tuples(unit, unit, unit, unit).map(np.array).filter(lambda q: np.linalg.norm(q) > 1e-3)
quats = raw_quats.map(lambda q: q / np.linalg.norm(q))
vectors = st.tuples(*[st.floats(-100.0, 100.0, allow_nan=False)] * 3).map(np.array)
directions = st.tuples(unit, unit, unit).map(np.array).filter(lambda v: np.linalg.norm(v) > 1e-3).map(lambda v: v / np.linalg.norm(v))
angles = st.floats(-np.pi, np.pi, allow_nan=False)


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


HAND = {"x": rot_x, "y": rot_y, "z": rot_z}


def rotation_distance(p, q):
    """Sign-agnostic distance of unit quaternions (``q`` and ``-q`` are one rotation)."""
    return np.minimum(np.linalg.norm(p - q, axis=-1), np.linalg.norm(p + q, axis=-1))


def angle_between(p, q):
    """The rotation angle (radians, in [0, pi]) from ``p`` to ``q``, accurate near zero."""
    d = quat.inv_mul(p, q)
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def random_quats(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


# -- products and inverses ---------------------------------------------------------------

@given(raw_quats)
def test_q_times_inverse_is_identity(q):
    for r in (quat.mul(q, quat.inv(q)), quat.mul(quat.inv(q), q)):
        np.testing.assert_allclose(r, [1, 0, 0, 0], atol=1e-12)


@given(quats)
def test_conj_is_inverse_of_unit_quaternion(q):
    np.testing.assert_allclose(quat.mul(q, quat.conj(q)), [1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(quat.inv_mul(q, q), [1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(quat.mul_inv(q, q), [1, 0, 0, 0], atol=1e-12)


@given(quats, quats, vectors)
def test_mul_is_b_then_a(a, b, v):
    np.testing.assert_allclose(quat.rotate(quat.mul(a, b), v), quat.rotate(a, quat.rotate(b, v)), atol=1e-9)
    np.testing.assert_allclose(quat.to_matrix(quat.mul(a, b)), quat.to_matrix(a) @ quat.to_matrix(b), atol=1e-12)


def test_hamilton_units():
    """i j = k, j k = i, k i = j, i^2 = -1: the Hamilton product, written out."""
    one, i, j, k = np.eye(4)
    np.testing.assert_array_equal(quat.mul(i, j), k)
    np.testing.assert_array_equal(quat.mul(j, k), i)
    np.testing.assert_array_equal(quat.mul(k, i), j)
    np.testing.assert_array_equal(quat.mul(j, i), -k)
    np.testing.assert_array_equal(quat.mul(i, i), -one)


# -- rotating vectors and matrices --------------------------------------------------------

@given(angles)
def test_to_matrix_matches_hand_built_axis_rotations(a):
    for name, axis in quat.AXES.items():
        np.testing.assert_allclose(quat.to_matrix(quat.from_angle_axis(a, axis)), HAND[name](a), atol=1e-12)


@given(quats, vectors)
def test_rotate_equals_matrix_times_vector(q, v):
    np.testing.assert_allclose(quat.rotate(q, v), quat.to_matrix(q) @ v, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(quat.rotate(q, v)), np.linalg.norm(v), atol=1e-9)


def test_rotate_quarter_turn_about_y():
    q = quat.from_angle_axis(np.pi / 2, quat.AXES["y"])
    np.testing.assert_allclose(quat.rotate(q, [0.0, 0.0, 1.0]), [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(quat.rotate(q, [1.0, 0.0, 0.0]), [0.0, 0.0, -1.0], atol=1e-15)


@given(quats)
def test_matrix_round_trip(q):
    m = quat.to_matrix(q)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    r = quat.from_matrix(m)
    assert r[0] >= 0.0
    assert rotation_distance(r, q) < 1e-9


def test_matrix_round_trip_half_turns_and_batches():
    """Half turns (w = 0) are where a trace-only conversion breaks down."""
    half_turns = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0.6, 0.8, 0], [0, 0.48, 0.6, 0.64]], float)
    q = np.concatenate([half_turns, random_quats(10000)])
    m = quat.to_matrix(q)
    assert m.shape == (len(q), 3, 3)
    assert rotation_distance(quat.from_matrix(m), q).max() < 1e-9
    # Matrices built by hand: 180 degrees about y is diag(-1, 1, -1).
    assert rotation_distance(quat.from_matrix(np.diag([-1.0, 1.0, -1.0])), np.array([0, 0, 1.0, 0])) < 1e-12


# -- normalisation, hemisphere ------------------------------------------------------------

@given(st.integers(1, 6), st.sampled_from([0, 1, 5, 3000]), st.sampled_from([np.float64, np.float32, np.int64]),
       st.integers(0, 2**32 - 1))
def test_length_is_numpys_norm_bit_for_bit(k, n, dtype, seed):
    """``quat.length`` is a faster ``np.linalg.norm(v, axis=-1)``: the same bits, at every
    scale (squares that overflow to inf or underflow to zero included), dtype and size
    (small arrays and large ones take different paths)."""
    rng = np.random.default_rng(seed)
    scales = {np.float64: [1e-200, 1e-160, 1e-8, 1.0, 3.0, 1e20, 1e160], np.float32: [1e-25, 1e-20, 1e-4, 1.0, 1e20],
              np.int64: [1.0, 1e3, 1e9]}[dtype]  # each dtype's ordinary, overflowing and underflowing squares
    v = (rng.normal(size=(n, k)) * rng.choice(scales, size=(n, 1))).astype(dtype)
    with np.errstate(over="ignore", under="ignore"):
        want, got = np.linalg.norm(v, axis=-1), quat.length(v)
        kept = quat.length(v, keepdims=True)
    assert got.dtype == want.dtype and got.shape == want.shape and kept.shape == (n, 1)
    assert np.array_equal(got, want) and np.array_equal(kept[:, 0], want)


def test_length_of_special_values_and_shapes():
    v = np.array([[np.nan, 0.0, 1.0], [np.inf, 0.0, 0.0], [0.0, 0.0, 0.0], [-3.0, 4.0, 0.0]])
    np.testing.assert_array_equal(quat.length(v), [np.nan, np.inf, 0.0, 5.0])
    assert quat.length(np.zeros((2, 0, 3))).shape == (2, 0)
    assert quat.length(np.zeros((2, 0))).tolist() == [0.0, 0.0]
    assert quat.length([3, 4]) == 5.0 and quat.length([3, 4]).dtype == np.float64


def test_exp_is_its_formula_bit_for_bit():
    """``quat.exp`` writes ``(cos |v|, sin |v| / |v| v)`` into one array: the values of
    the plain formula, in every dtype, the tiny vectors' limit (``v`` itself) included."""
    rng = np.random.default_rng(3)
    for dtype in (np.float64, np.float32):
        v = (rng.normal(size=(7, 5, 3)) * rng.choice([0.0, 1e-12, 1e-4, 1.0, 10.0], size=(7, 5, 1))).astype(dtype)
        half = np.linalg.norm(v, axis=-1, keepdims=True)
        sinc = np.where(half > quat.EPS, np.sin(half) / np.maximum(half, quat.EPS), 1.0)
        want = np.concatenate([np.cos(half), v * sinc], axis=-1)
        got = quat.exp(v)
        assert got.dtype == want.dtype == dtype and np.array_equal(got, want)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_zero_norm_normalize_gives_identity(dtype):
    q = np.zeros((2, 3, 4), dtype)
    q[0, 1] = [0.0, 3.0, 0.0, 4.0]
    n = quat.normalize(q)
    assert n.shape == q.shape and n.dtype == dtype
    expected = np.zeros((2, 3, 4))
    expected[..., 0] = 1.0
    expected[0, 1] = [0.0, 0.6, 0.0, 0.8]
    np.testing.assert_allclose(n, expected, atol=1e-7)
    assert np.all(np.isfinite(quat.normalize(np.zeros(4))))


@pytest.mark.parametrize("dtype, scale", [(np.float64, 1e-300), (np.float64, 1e-160), (np.float64, 1e160),
                                          (np.float64, 1e300), (np.float32, 1e-30), (np.float32, 1e-20),
                                          (np.float32, 1e20), (np.float32, 1e35)])
def test_normalize_takes_quaternions_of_any_scale(dtype, scale):
    # Squares of 1e300 overflow and of 1e-300 underflow: a plain q / |q| gives 0 or the
    # identity there; the rotation must come out the same at every scale.
    q = np.array([[0.5, -1.0, 2.0, 0.25], [0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]], dtype)
    expected = quat.normalize(q)
    assert np.isclose(np.linalg.norm(expected[0]), 1.0) and expected[1, 0] == 1.0
    with np.errstate(all="raise"):
        out = quat.normalize(q * dtype(scale))
    assert out.dtype == dtype
    np.testing.assert_allclose(out, expected, rtol=0, atol=4 * np.finfo(dtype).eps)


def test_normalize_rounding_of_ordinary_quaternions_is_a_plain_division():
    q = np.random.default_rng(0).normal(size=(64, 4))
    assert np.array_equal(quat.normalize(q), q / np.linalg.norm(q, axis=-1, keepdims=True))


@given(raw_quats)
def test_normalize_gives_unit_norm(q):
    np.testing.assert_allclose(np.linalg.norm(quat.normalize(q)), 1.0, atol=1e-12)


@given(st.integers(0, 2 ** 32 - 1), st.sampled_from([0, 1]))
def test_unroll_keeps_rotations_and_makes_neighbours_agree(seed, axis):
    rng = np.random.default_rng(seed)
    # A smooth motion (small steps) with random sign flips, time on ``axis``.
    steps = rng.normal(scale=0.2, size=(40, 3, 3))
    smooth = quat.from_scaled_angle_axis(np.cumsum(steps, axis=0))
    flipped = smooth * rng.choice([-1.0, 1.0], size=(40, 3, 1))
    q = np.moveaxis(flipped, 0, axis)
    u = quat.unroll(q, axis=axis)
    assert u.shape == q.shape
    assert rotation_distance(u, q).max() < 1e-15, "unroll changed a rotation"
    assert np.all(np.abs(np.abs(u) - np.abs(q)) < 1e-15), "unroll must only flip signs"
    ut = np.moveaxis(u, axis, 0)
    assert np.all(np.sum(ut[1:] * ut[:-1], axis=-1) >= 0.0)
    np.testing.assert_array_equal(ut[0], np.moveaxis(q, axis, 0)[0])
    # The smooth input is recovered up to one sign per joint.
    sign = np.sign(np.sum(ut[:1] * smooth[:1], axis=-1, keepdims=True))
    np.testing.assert_allclose(ut * sign, smooth, atol=1e-15)


def test_abs_takes_w_non_negative():
    q = np.array([[-0.5, 0.5, 0.5, 0.5], [0.5, -0.5, 0.5, 0.5]])
    np.testing.assert_array_equal(quat.abs(q), [[0.5, -0.5, -0.5, -0.5], [0.5, -0.5, 0.5, 0.5]])


# -- slerp --------------------------------------------------------------------------------

@given(quats, quats)
def test_slerp_end_points(a, b):
    np.testing.assert_allclose(quat.slerp(a, b, 0.0), a, atol=1e-9)
    assert rotation_distance(quat.slerp(a, b, 1.0), b) < 1e-9


@given(quats, quats, st.floats(0.0, 1.0))
def test_slerp_takes_the_shortest_path_at_constant_speed(a, b, t):
    total = angle_between(a, b)  # the shortest angle, in [0, pi]
    s = quat.slerp(a, b, t)
    np.testing.assert_allclose(np.linalg.norm(s), 1.0, atol=1e-12)
    np.testing.assert_allclose(angle_between(a, s), t * total, atol=1e-7)
    np.testing.assert_allclose(angle_between(s, b), (1.0 - t) * total, atol=1e-7)
    # b and -b are one rotation: the same path.
    assert rotation_distance(quat.slerp(a, -b, t), s) < 1e-9


@given(st.lists(quats, min_size=1, max_size=6), st.lists(quats, min_size=1, max_size=6),
       st.lists(st.floats(0.0, 1.0), min_size=1, max_size=5))
def test_slerp_path_is_slerp_at_each_fraction(a, b, s):
    n = min(len(a), len(b))
    a, b, s = np.array(a[:n]), np.array(b[:n]), np.array(s)
    b[0] = a[0] if n > 1 else b[0]  # a zero arc ...
    b[-1] = -a[-1] if n > 2 else b[-1]  # ... and the same rotation's other sign
    path = quat.slerp_path(a, b, s)
    assert path.shape == (n, len(s), 4)
    np.testing.assert_allclose(path, quat.slerp(a[:, None], b[:, None], np.broadcast_to(s, (n, len(s)))), atol=1e-12)


def test_slerp_shortest_path_by_hand():
    """From identity to a 270 degree turn about y (= -90 degrees): halfway is -45 degrees."""
    y = quat.AXES["y"]
    a = quat.identity()
    b = quat.from_angle_axis(1.5 * np.pi, y)  # w < 0: the long way round if not flipped
    mid = quat.slerp(a, b, 0.5)
    assert rotation_distance(mid, quat.from_angle_axis(-np.pi / 4, y)) < 1e-12
    # Broadcasting over a time axis.
    t = np.linspace(0.0, 1.0, 5)
    path = quat.slerp(a[None], b[None], t)
    assert path.shape == (5, 4)
    assert rotation_distance(path, quat.from_angle_axis(-np.pi / 2 * t, y)).max() < 1e-12


# -- Euler angles -------------------------------------------------------------------------

@pytest.mark.parametrize("order", ORDERS)
@given(q=quats)
def test_euler_round_trip_from_quaternion(order, q):
    e = quat.to_euler(q, order)
    assert e.shape == (3,)
    assert np.all(np.abs(e) <= np.pi + 1e-12)
    if order[0] == order[2]:
        assert -1e-12 <= e[1] <= np.pi + 1e-12
    else:
        assert abs(e[1]) <= np.pi / 2 + 1e-12
    assert rotation_distance(quat.from_euler(e, order), q) < 1e-9


def _middle_angle(order, offset, end):
    """A middle angle at (``offset`` = 0) or near gimbal lock."""
    if order[0] == order[2]:
        return (0.0 + offset) if end == 0 else (np.pi - offset)
    return (np.pi / 2 - offset) if end == 0 else (-np.pi / 2 + offset)


@pytest.mark.parametrize("order", ORDERS)
@given(a=angles, c=angles, offset=st.sampled_from([0.0, 1e-12, 1e-9, 1e-7, 1e-6, 1e-5, 3e-5, 1e-4, 1e-3]),
       end=st.sampled_from([0, 1]))
def test_euler_round_trip_at_and_near_gimbal_lock(order, a, c, offset, end):
    angles_in = np.array([a, _middle_angle(order, offset, end), c])
    q = quat.from_euler(angles_in, order)
    e = quat.to_euler(q, order)
    assert rotation_distance(quat.from_euler(e, order), q) < 1e-9
    if offset == 0.0:
        assert e[2] == 0.0, "at gimbal lock the last angle is zero"


@pytest.mark.parametrize("order", ORDERS)
@given(a=st.floats(-3.1, 3.1), b=st.floats(0.01, 3.13), c=st.floats(-3.1, 3.1))
def test_euler_angles_recovered_away_from_lock(order, a, b, c):
    """Inside the canonical ranges the angles are unique, so they come back exactly."""
    if order[0] != order[2]:
        b = b - np.pi / 2  # Tait-Bryan middle angle in (-pi/2, pi/2)
    angles_in = np.array([a, b, c])
    np.testing.assert_allclose(quat.to_euler(quat.from_euler(angles_in, order), order), angles_in, atol=1e-8)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_batches_and_degrees_of_bvh(order):
    q = random_quats(5000, seed=1).reshape(50, 100, 4)
    e = quat.to_euler(q, order)
    assert e.shape == (50, 100, 3)
    assert rotation_distance(quat.from_euler(e, order), q).max() < 1e-9
    # Upper case orders (as BVH channel names give them) mean the same.
    np.testing.assert_array_equal(quat.from_euler(e, order.upper()), quat.from_euler(e, order))


@given(angles, angles, angles)
def test_from_euler_zxy_is_rz_rx_ry(z, x, y):
    """BVH semantics: channels 'Zrotation Xrotation Yrotation' mean R = Rz Rx Ry."""
    by_hand = quat.mul(quat.mul(quat.from_angle_axis(z, quat.AXES["z"]), quat.from_angle_axis(x, quat.AXES["x"])),
                       quat.from_angle_axis(y, quat.AXES["y"]))
    q = quat.from_euler(np.array([z, x, y]), "zxy")
    np.testing.assert_allclose(q, by_hand, atol=1e-12)
    np.testing.assert_allclose(quat.to_matrix(q), rot_z(z) @ rot_x(x) @ rot_y(y), atol=1e-12)


@pytest.mark.parametrize("order", ORDERS)
def test_from_euler_matches_matrix_products(order):
    e = np.random.default_rng(2).uniform(-np.pi, np.pi, size=(100, 3))
    m = np.stack([HAND[order[0]](a) @ HAND[order[1]](b) @ HAND[order[2]](c) for a, b, c in e])
    np.testing.assert_allclose(quat.to_matrix(quat.from_euler(e, order)), m, atol=1e-12)


def test_euler_rejects_unknown_order():
    with pytest.raises(ValueError, match="xxy"):
        quat.to_euler(quat.identity(), "xxy")
    with pytest.raises(ValueError, match="abc"):
        quat.from_euler(np.zeros(3), "abc")
    with pytest.raises(ValueError, match="shape"):
        quat.from_euler(np.zeros(2), "xyz")


# -- log / exp, angle-axis ----------------------------------------------------------------

@given(quats)
def test_exp_of_log_is_identity_map(q):
    v = quat.log(q)
    assert v.shape == (3,)
    assert rotation_distance(quat.exp(v), q) < 1e-9
    if q[0] > 1e-6:  # away from the half turn the sign is kept as well
        np.testing.assert_allclose(quat.exp(v), q, atol=1e-9)


@given(directions, st.floats(0.0, np.pi - 1e-3))
def test_log_of_exp_is_identity_map(axis, half_angle):
    v = axis * half_angle
    np.testing.assert_allclose(quat.log(quat.exp(v)), v, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(quat.exp(v)), 1.0, atol=1e-12)


def test_log_exp_by_hand():
    # 90 degrees about z: q = (cos 45, 0, 0, sin 45), log q = (0, 0, pi/4).
    q = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(quat.log(q), [0.0, 0.0, np.pi / 4], atol=1e-15)
    np.testing.assert_allclose(quat.exp(np.zeros((2, 3))), [[1, 0, 0, 0]] * 2)
    np.testing.assert_allclose(quat.to_scaled_angle_axis(q), [0.0, 0.0, np.pi / 2], atol=1e-15)


@given(directions, st.floats(1e-3, np.pi - 1e-3))
def test_angle_axis_round_trip(axis, angle):
    q = quat.from_angle_axis(angle, axis)
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-12)
    a, ax = quat.to_angle_axis(q)
    np.testing.assert_allclose(a, angle, atol=1e-9)
    np.testing.assert_allclose(ax, axis, atol=1e-9)
    # Rotation vectors.
    v = angle * axis
    np.testing.assert_allclose(quat.to_scaled_angle_axis(quat.from_scaled_angle_axis(v)), v, atol=1e-9)


@given(quats)
def test_quaternion_to_angle_axis_and_back(q):
    a, ax = quat.to_angle_axis(q)
    assert 0.0 <= a <= np.pi + 1e-12
    np.testing.assert_allclose(np.linalg.norm(ax), 1.0, atol=1e-9)
    assert rotation_distance(quat.from_angle_axis(a, ax), q) < 1e-9
    assert rotation_distance(quat.from_scaled_angle_axis(quat.to_scaled_angle_axis(q)), q) < 1e-9


def test_angle_axis_of_identity():
    a, ax = quat.to_angle_axis(quat.identity((3,)))
    np.testing.assert_array_equal(a, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(ax, axis=-1), 1.0)


# -- between ------------------------------------------------------------------------------

@given(directions, directions)
def test_between_takes_a_to_b(a, b):
    q = quat.between(a, b)
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-12)
    np.testing.assert_allclose(quat.rotate(q, a), b, atol=1e-7)


@pytest.mark.parametrize("a", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0], [0.3, -0.4, 0.5]])
def test_between_opposite_directions_is_a_half_turn(a):
    a = np.array(a)
    q = quat.between(a, -a)
    np.testing.assert_allclose(quat.rotate(q, a), -a, atol=1e-12)
    np.testing.assert_allclose(q[0], 0.0, atol=1e-12)
