"""The classical baselines on hand-made motions whose transitions are known exactly."""

import math
import re
import warnings

import numpy as np
import pytest
from hypothesis import given, strategies as st

from qtg_runtime import baselines, quat

L = 30
T = L + 1  # frames from the last past frame to the first target frame


def smootherstep(u):
    return 6 * u ** 5 - 15 * u ** 4 + 10 * u ** 3


def rotation_about(axis, angle):
    """Unit quaternions ``(..., 4)`` of ``angle`` ``(...)`` radians about a fixed ``axis`` (3,)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    angle = np.asarray(angle, float)
    return np.concatenate([np.cos(angle / 2)[..., None], np.sin(angle / 2)[..., None] * axis], axis=-1)


def constant_motion(v, speeds, axes, start_rot, p0=(10.0, 90.0, -5.0)):
    """Frames t = -1 .. L + 2 of a root moving at velocity ``v`` per frame and joints
    turning at constant angular speeds about fixed axes (applied after ``start_rot``)."""
    t = np.arange(-1, L + 3, dtype=float)
    root = np.asarray(p0) + t[:, None] * np.asarray(v, float)
    rot = np.stack([quat.mul(rotation_about(a, s * t), np.broadcast_to(q, (len(t), 4)))
                    for s, a, q in zip(speeds, axes, start_rot)], axis=1)
    return root, rot  # (L + 4, 3), (L + 4, J, 4)


def split(root, rot):
    return (root[:2], rot[:2], root[-2:], rot[-2:]), (root[2:-2], rot[2:-2])


def same_rotation(a, b, atol=1e-9):
    """|dot| == 1 for every pair of unit quaternions."""
    return np.allclose(np.abs(np.sum(a * b, axis=-1)), 1.0, atol=atol)


def fixed_motion():
    axes = [(0, 1, 0), (1, 0, 0), (0.3, -0.5, 0.8)]
    start = [quat.from_angle_axis(0.4, np.array([0.0, 0.0, 1.0])), quat.identity(), rotation_about((1, 1, 0), 2.0)]
    return constant_motion((1.5, 0.0, 3.0), (0.05, -0.08, 0.09), axes, start)


METHODS = {
    "interpolation": baselines.interpolation,
    "quintic": baselines.METHODS["inertialization"],
    "spring": baselines.METHODS["inertialization_spring"],
}


@pytest.mark.parametrize("name", sorted(METHODS))
def test_constant_motion_is_reproduced_exactly(name):
    context, (true_root, true_rot) = split(*fixed_motion())
    root, rot = METHODS[name](*context)
    assert root.shape == (L, 3) and rot.shape == (L, 3, 4)
    np.testing.assert_allclose(root, true_root, atol=1e-9)
    assert same_rotation(rot, true_rot)


unit_axis = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda a: np.linalg.norm(a) > 0.1)


@given(v=st.tuples(*[st.floats(-5, 5)] * 3), speeds=st.lists(st.floats(-0.09, 0.09), min_size=2, max_size=2),
       axes=st.lists(unit_axis, min_size=2, max_size=2), start=st.lists(unit_axis, min_size=2, max_size=2),
       angle=st.floats(-3, 3))
def test_constant_motion_property(v, speeds, axes, start, angle):
    # Under pi of rotation from the last past frame to the first target frame, the
    # shortest path is the motion's own: every method reproduces it.
    start_rot = [rotation_about(a, angle) for a in start]
    context, (true_root, true_rot) = split(*constant_motion(v, speeds, axes, start_rot))
    for fn in METHODS.values():
        root, rot = fn(*context)
        np.testing.assert_allclose(root, true_root, atol=1e-7)
        assert same_rotation(rot, true_rot, atol=1e-7)


def rest_to_rest(d=12.0, theta=1.2):
    """Past at rest at the origin with identity rotations, target at rest at (d, 0, 0)
    with one joint turned ``theta`` about Y."""
    root = np.zeros((L + 4, 3))
    root[-2:, 0] = d
    rot = np.zeros((L + 4, 2, 4))
    rot[..., 0] = 1.0
    rot[-2:, 1] = rotation_about((0, 1, 0), theta)
    return split(root, rot)[0]


def test_rest_to_rest_quintic_is_smootherstep():
    # x0 = -d, v0 = 0: the offset is -d (1 - smootherstep(t / T)), so the root goes d * smootherstep.
    d, theta = 12.0, 1.2
    root, rot = baselines.inertialization(*rest_to_rest(d, theta))
    s = smootherstep(np.arange(1, L + 1) / T)
    np.testing.assert_allclose(root[:, 0], d * s, atol=1e-9)
    np.testing.assert_allclose(root[:, 1:], 0.0, atol=1e-12)
    assert same_rotation(rot[:, 1], rotation_about((0, 1, 0), theta * s))
    assert same_rotation(rot[:, 0], quat.identity((L,)))


def test_rest_to_rest_interpolation_is_linear():
    d, theta = 12.0, 1.2
    root, rot = baselines.interpolation(*rest_to_rest(d, theta))
    s = np.arange(1, L + 1) / T
    np.testing.assert_allclose(root[:, 0], d * s, atol=1e-12)
    assert same_rotation(rot[:, 1], rotation_about((0, 1, 0), theta * s))


def test_rest_to_rest_spring():
    # x0 = -d, v0 = 0: offset -d (1 + y t) exp(-y t) (1 - smootherstep(t / T)), y = 2 ln 2 / halflife.
    d, h = 12.0, 5.0
    root, _ = baselines.inertialization(*rest_to_rest(d), method="spring", halflife=h)
    t = np.arange(1, L + 1)
    y = 2 * math.log(2) / h
    np.testing.assert_allclose(root[:, 0], d - d * (1 + y * t) * np.exp(-y * t) * (1 - smootherstep(t / T)), atol=1e-9)


def test_zero_velocity_holds_the_last_past_frame():
    (pr, pq, tr, tq), _ = split(*fixed_motion())
    root, rot = baselines.zero_velocity(pr, pq, tr, tq)
    np.testing.assert_array_equal(root, np.broadcast_to(pr[1], (L, 3)))
    np.testing.assert_allclose(rot, np.broadcast_to(pq[1], (L, 3, 4)), atol=1e-12)


def derivative(f, t, h=1e-3):
    return (f(t + h) - f(t - h)) / (2 * h)


@pytest.mark.parametrize("x0,v0", [(-3.0, 0.7), (2.0, 0.0), (0.0, -1.5)])
def test_quintic_offset_boundary_conditions(x0, v0):
    D = 31.0
    # Six samples inside [0, D) determine the quintic; its derivatives come from the fit.
    t = np.linspace(0.0, D - 1.0, 6)
    poly = np.poly1d(np.polyfit(t, baselines.quintic_offset(x0, v0, t, D), 5))
    d1, d2 = poly.deriv(1), poly.deriv(2)
    assert poly(0.0) == pytest.approx(x0, abs=1e-9)
    assert d1(0.0) == pytest.approx(v0, abs=1e-9)
    assert d2(0.0) == pytest.approx(0.0, abs=1e-9)
    assert poly(D) == pytest.approx(0.0, abs=1e-9)
    assert d1(D) == pytest.approx(0.0, abs=1e-9)
    assert d2(D) == pytest.approx(0.0, abs=1e-9)
    assert np.all(baselines.quintic_offset(x0, v0, np.array([D, D + 5]), D) == 0.0)


@pytest.mark.parametrize("x0,v0", [(-3.0, 0.7), (2.0, 0.0)])
def test_spring_offset_boundary_conditions(x0, v0):
    D = 31.0
    f = lambda t: baselines.spring_offset(x0, v0, t, D, halflife=6.0)  # noqa: E731
    assert f(0.0) == pytest.approx(x0, abs=1e-12)
    assert derivative(f, 0.0) == pytest.approx(v0, abs=1e-5)
    assert f(D) == pytest.approx(0.0, abs=1e-12)
    assert derivative(f, D - 1e-3, 1e-3) == pytest.approx(0.0, abs=1e-6)


def test_seams_match_value_and_velocity():
    # A past moving at 2 cm/frame, a still target: the quintic output leaves the last past
    # frame with the past's velocity and arrives at the target with zero velocity.
    root = np.zeros((L + 4, 3))
    root[:2, 2] = [-2.0, 0.0]
    root[-2:, 2] = 40.0
    rot = np.tile(quat.identity(), (L + 4, 1, 1))
    (pr, pq, tr, tq), _ = split(root, rot)
    out, _ = baselines.inertialization(pr, pq, tr, tq)
    # x0 = -40, v0 = 2: by the quintic's coefficients the first step is 2 + C + B + A = 2.0008.
    assert out[0, 2] == pytest.approx(2.0, abs=2e-3)
    long_out, _ = baselines.inertialization(pr, pq, tr, tq, length=300)
    assert long_out[0, 2] == pytest.approx(2.0, abs=0.05)  # velocity kept at the start
    assert 40.0 - long_out[-1, 2] == pytest.approx(0.0, abs=1e-3)  # arrives at rest


def test_batches_broadcast_and_match_single_calls():
    context, _ = split(*fixed_motion())
    other, _ = split(*constant_motion((0, 1, -2), (0.01, 0.02, -0.03), [(1, 0, 0)] * 3, [quat.identity()] * 3))
    batch = [np.stack([a, b]) for a, b in zip(context, other)]
    for fn in METHODS.values():
        root, rot = fn(*batch)
        assert root.shape == (2, L, 3) and rot.shape == (2, L, 3, 4)
        for i, ctx in enumerate((context, other)):
            r, q = fn(*ctx)
            np.testing.assert_allclose(root[i], r, atol=1e-12)
            np.testing.assert_allclose(rot[i], q, atol=1e-12)
    # Leading dimensions must be the same, as for the model: no broadcasting.
    with pytest.raises(ValueError, match=r"target_root: leading \(batch\) dimensions \(\) differ from past_root's \(2,\)"):
        baselines.interpolation(batch[0], batch[1], context[2], context[3])


def test_outputs_are_unit_and_sign_continuous_with_the_past():
    (pr, pq, tr, tq), _ = split(*fixed_motion())
    tq = -tq  # the other sign of the same target rotations
    for fn in METHODS.values():
        _, rot = fn(pr, pq, tr, tq)
        np.testing.assert_allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-9)
        seq = np.concatenate([pq[1:], rot])
        assert np.all(np.sum(seq[1:] * seq[:-1], axis=-1) > 0)


def test_dtype_and_length():
    context, _ = split(*fixed_motion())
    root, rot = baselines.interpolation(*[c.astype(np.float32) for c in context], length=10)
    assert root.dtype == np.float32 and rot.dtype == np.float32
    assert root.shape == (10, 3) and rot.shape == (10, 3, 4)


@pytest.mark.parametrize("bad,match", [
    (lambda c: (c[0][..., :2], *c[1:]), "past_root"),
    (lambda c: (c[0], c[1][..., :3], *c[2:]), "past_rot"),
    (lambda c: (*c[:3], c[3][:, :2]), "joints"),
    (lambda c: (c[0][:1], *c[1:]), r"past_root: expected shape \(\.\.\., 2, 3\)"),
    (lambda c: (np.stack([c[0]] * 2), np.stack([c[1]] * 3), *c[2:]), r"past_rot: leading \(batch\) dimensions \(3,\)"),
    (lambda c: (c[0], c[1].astype(str), *c[2:]), "past_rot"),
])
def test_bad_shapes_raise_clear_errors(bad, match):
    context, _ = split(*fixed_motion())
    with pytest.raises(ValueError, match=match):
        baselines.inertialization(*bad(context))


def test_bad_options_raise():
    context, _ = split(*fixed_motion())
    with pytest.raises(ValueError, match="method"):
        baselines.inertialization(*context, method="cubic")
    with pytest.raises(ValueError, match="length"):
        baselines.interpolation(*context, length=0)
    with pytest.raises(ValueError, match="halflife"):
        baselines.inertialization(*context, method="spring", halflife=0.0)
    # Two frames on each side for every method, as for the model.
    for fn in (baselines.inertialization, baselines.interpolation, baselines.zero_velocity):
        with pytest.raises(ValueError, match=r"past_rot: expected shape \(\.\.\., 2, 3, 4\)"):
            fn(context[0], context[1][1:], *context[2:])


# -- one validation for every entry point (issue 14, item 13) -----------------------------

import qtg_runtime  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

from qtg_runtime import validate  # noqa: E402

ALL = {"interpolation": baselines.interpolation, "inertialization": baselines.inertialization,
       "spring": lambda *a, **k: baselines.inertialization(*a, method="spring", **k),
       "zero_velocity": baselines.zero_velocity}


def spoil(context, index, where, value):
    arrays = [np.array(c, dtype=np.float64) for c in context]
    arrays[index][where] = value
    return arrays


@pytest.mark.parametrize("name", sorted(ALL))
@pytest.mark.parametrize("index,where,value,match", [
    (0, (1, 2), np.nan, r"past_root: NaN or inf at index \(1, 2\)"),
    (1, (0, 1, 3), np.inf, r"past_rot: NaN or inf at index \(0, 1, 3\)"),
    (2, (0, 0), -np.inf, r"target_root: NaN or inf at index \(0, 0\)"),
    (3, (1, 2), 0.0, r"target_rot: zero-norm quaternion at frame 1, joint 2"),
    (1, (0, 0), 1e-7, r"past_rot: zero-norm quaternion at frame 0, joint 0"),
], ids=["nan root", "inf rot", "-inf target", "zero target quaternion", "tiny past quaternion"])
def test_bad_values_are_refused_as_by_the_model(name, index, where, value, match):
    """Item 13: NaN in gave NaN out, a zero quaternion was accepted."""
    context, _ = split(*fixed_motion())
    with pytest.raises(ValueError, match=match):
        ALL[name](*spoil(context, index, where, value))


@pytest.mark.parametrize("name", sorted(ALL))
@pytest.mark.parametrize("length", [0, -1, 1.5, 30.0, True, "30", 10_001, None])
def test_bad_length_is_refused(name, length):
    context, _ = split(*fixed_motion())
    with pytest.raises(ValueError, match=r"length must be a whole number of frames from 1 to 10000, not "):
        ALL[name](*context, length=length)


def test_length_bounds_are_inclusive():
    context, _ = split(*fixed_motion())
    assert baselines.interpolation(*context, length=1)[0].shape == (1, 3)
    assert baselines.zero_velocity(*context, length=np.int64(10_000))[0].shape == (10_000, 3)


def test_dtypes_follow_the_model():
    context, _ = split(*fixed_motion())
    f32 = [c.astype(np.float32) for c in context]
    ints = [np.round(c * 100).astype(np.int64) for c in context]
    for fn in ALL.values():
        assert fn(*f32)[0].dtype == np.float32
        assert fn(*context)[0].dtype == np.float64
        assert fn(*ints)[1].dtype == np.float32
        assert fn(f32[0], context[1], *f32[2:])[1].dtype == np.float64  # one float64 input: float64
        with pytest.raises(ValueError, match=r"past_rot: expected real numbers, got dtype complex128"):
            fn(context[0], context[1].astype(complex), *context[2:])
        with pytest.raises(ValueError, match=r"target_root: expected real numbers, got dtype bool"):
            fn(*context[:2], context[2] > 0, context[3])


def model_error(context):
    model = qtg_runtime.load_model()
    try:
        model.generate_transition(*context)
    except ValueError as e:
        return str(e)
    return None


def error(fn, context):
    try:
        fn(*context)
    except ValueError as e:
        return str(e)
    return None


def unnamed(message):
    """``message`` without joint names (the model knows its joints' names, the baselines do not)."""
    if message is None:
        return None
    message = re.sub(r"np\.int64\((\d+)\)", r"\1", message)  # the model's batch index is printed as NumPy ints
    message = re.sub(r"joints: [^)]*\)", "joints: ...)", message)
    return re.sub(r"joint (\d+) \([^)]*\)", r"joint \1", message)


J_MODEL = 21
shapes = st.sampled_from(["ok", "frames", "joints", "lead", "ndim"])
values = st.sampled_from(["ok", "nan", "inf", "zero", "huge", "far"])


@given(data=st.data(), shape=shapes, value=values, batch=st.sampled_from([(), (1,), (3,), (2, 2)]))
def test_baselines_accept_and_refuse_exactly_what_the_model_does(data, shape, value, batch):
    """Generated contexts, good and bad: every baseline raises the model's ValueError, with
    the model's message, or (when the model accepts the context) returns finite unit
    quaternions of the model's shapes."""
    rng = np.random.default_rng(data.draw(st.integers(0, 2 ** 32 - 1), label="seed"))
    J = J_MODEL
    arrays = [rng.normal(0, 50, batch + (2, 3)), rng.normal(size=batch + (2, J, 4)),
              rng.normal(0, 50, batch + (2, 3)), rng.normal(size=batch + (2, J, 4))]
    k = data.draw(st.integers(0, 3), label="which array")
    a = arrays[k]
    if shape == "frames":
        arrays[k] = a[..., :1, :] if k % 2 == 0 else a[..., :1, :, :]
    elif shape == "joints" and k % 2:
        arrays[k] = a[..., :-1, :]
    elif shape == "lead":
        arrays[k] = np.stack([a, a])
    elif shape == "ndim":
        arrays[k] = a.reshape(-1)
    if value != "ok" and arrays[k].size:
        flat = arrays[k].reshape(-1).copy()
        i = data.draw(st.integers(0, flat.size - 1), label="index")
        if value == "zero" and k % 2 and arrays[k].ndim >= 2 and arrays[k].shape[-1] == 4:
            flat[i - i % 4:i - i % 4 + 4] = 0.0
        else:
            flat[i] = {"nan": np.nan, "inf": -np.inf, "zero": 0.0, "huge": 1e6, "far": -1e300}[value]
        arrays[k] = flat.reshape(arrays[k].shape)
    expected = unnamed(model_error(arrays))
    for name, fn in ALL.items():
        got = unnamed(error(fn, arrays))
        if shape in ("joints", "ndim") and k == 1:  # the baselines take J from past_rot (the model knows it)
            assert re.match(r"(past|target)_rot: expected shape \(\.\.\., 2, (J|20), 4\)", got), got
            assert expected.startswith("past_rot: expected shape"), expected
            continue
        assert got == expected, (name, got, expected)
        if expected is None:
            root, rot = fn(*arrays)
            assert root.shape == batch + (L, 3) and rot.shape == batch + (L, J, 4)
            assert np.isfinite(root).all() and np.isfinite(rot).all()
            np.testing.assert_allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-6)


EXTREMES = [0.0, float(np.float32(1e30)), float(np.float32(-1e-30))]


@st.composite
def contexts(draw):
    """Four arrays of nearly the context's shapes (a few are off), of any float values
    (NaN, inf, zeros, 1e30 included)."""
    lead = draw(hnp.array_shapes(min_dims=0, max_dims=2, max_side=3))
    J = draw(st.integers(1, 3))
    tails = [(2, 3), (2, J, 4), (2, 3), (2, J, 4)]
    arrays = []
    for tail in tails:
        shape = lead + tail if draw(st.integers(0, 9)) else draw(hnp.array_shapes(max_dims=4, max_side=4))
        dtype = draw(st.sampled_from([np.float64, np.float32]))
        # The extremes as float32 values (1e30 itself is not one: hypothesis refuses a value the dtype rounds).
        elements = st.floats(width=32, allow_nan=True, allow_infinity=True) | st.sampled_from(EXTREMES)
        arrays.append(draw(hnp.arrays(dtype, shape, elements=elements)))
    return arrays


@given(arrays=contexts())
def test_arbitrary_arrays_give_a_value_error_or_a_finite_result(arrays):
    """Any arrays: a ValueError naming an argument (the shared check), or finite output of
    unit quaternions."""
    for fn in ALL.values():
        try:
            root, rot = fn(*arrays)
        except ValueError as e:
            assert str(e).split(":")[0] in validate.NAMES, str(e)
            continue
        assert np.isfinite(root).all() and np.isfinite(rot).all()


# -- findings 7, 28 and 15: any scale, the model's distances, clear errors --------------------


@pytest.mark.parametrize("name", sorted(ALL))
def test_quaternions_of_any_scale(name):
    """Finding 7: quaternions scaled by 1e200 gave [0, 0, 0, 0] (or the identity), with only
    a RuntimeWarning."""
    c, s = np.cos(0.3), np.sin(0.3)
    q = np.zeros((2, 1, 4))
    q[..., 0], q[..., 2] = c, s
    r = np.zeros((2, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, rot = ALL[name](r, q * 1e200, r + 10.0, q * 1e300, length=1)
    np.testing.assert_allclose(rot[0, 0], [c, 0.0, s, 0.0], atol=1e-12)
    context, _ = split(*fixed_motion())
    want = ALL[name](*context)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = ALL[name](context[0], context[1] * 1e250, context[2], context[3] * 1e-5)
    np.testing.assert_allclose(got[0], want[0], atol=1e-9)
    np.testing.assert_allclose(got[1], want[1], atol=1e-9)


def model_context(J=J_MODEL):
    q = np.zeros((2, J, 4))
    q[..., 0] = 1.0
    root = np.array([[0.0, 90.0, 0.0], [0.0, 90.0, 2.0]])
    return [root, q, root + [0.0, 0.0, 60.0], q]


@pytest.mark.parametrize("index, shift, accepted", [
    (2, (0.0, 0.0, 1e307), False),
    (0, (1e7, 0.0, 0.0), False),
    (2, (7.1e5, 0.0, 7.1e5), False),  # each component within 1e6 cm, the distance not
    (2, (0.0, 1e6, 0.0), False),  # heights count (from the ground point)
    (2, (6.9e5, 0.0, 6.9e5), True),
    (0, (0.0, 0.0, -9.9e5), True),
], ids=["1e307", "past 1e7", "diagonal", "height", "diagonal within", "within"])
def test_roots_too_far_apart_are_refused_as_by_the_model(index, shift, accepted):
    """Finding 28: roots 1e307 cm apart worked in the baselines, which the model refuses."""
    context = model_context()
    if index == 0:
        context[0] = context[0] + [[0.0, 0.0, 0.0], shift]  # the second past frame
    else:
        context[2] = context[2] + shift
    expected = model_error(context)
    assert (expected is None) == accepted, expected
    if not accepted:
        frame = "frame 1" if index == 0 else "frame 0"
        assert re.match(rf"{validate.NAMES[index]}: {frame} is .* cm from the first past frame's ground point", expected)
    for name, fn in ALL.items():
        assert error(fn, context) == expected, name
    batch = [np.stack([model_context()[k], c]) for k, c in enumerate(context)]
    if not accepted:
        assert "batch item (1,)" in model_error(batch)
        for fn in ALL.values():
            assert error(fn, batch) == model_error(batch)


def test_ragged_lists_and_bad_halflives_name_the_argument():
    """Finding 15: a ragged list gave NumPy's 'setting an array element with a sequence',
    halflife='a' a TypeError."""
    context = [c.tolist() for c in split(*fixed_motion())[0]]
    context[2] = [[0.0, 1.0, 2.0], [0.0, 1.0]]
    for fn in ALL.values():
        with pytest.raises(ValueError, match="^target_root: not an array of numbers"):
            fn(*context)
    context, _ = split(*fixed_motion())
    for halflife in ("a", None, np.nan, np.inf, -1.0, True, [6.0]):
        with pytest.raises(ValueError, match=r"^halflife must be a finite, positive number of frames"):
            baselines.inertialization(*context, method="spring", halflife=halflife)
        with pytest.raises(ValueError, match=r"^halflife must be"):
            baselines.spring_offset(1.0, 0.0, 1.0, 10.0, halflife)
    assert baselines.inertialization(*context, method="spring", halflife=np.float32(3))[0].shape == (L, 3)
