"""Classical transition baselines, in NumPy, with the inputs and outputs of
``generate_transition`` so that a game can swap them for the network.

Every function takes the world-space context of one or many transitions, exactly
as :meth:`qtg_runtime.Model.generate_transition` does:

* ``past_root`` ``(..., 2, 3)`` and ``past_rot`` ``(..., 2, J, 4)``: the last
  2 frames before the transition (the last one is used, and both for velocities),
* ``target_root`` ``(..., 2, 3)`` and ``target_rot`` ``(..., 2, J, 4)``: the
  first 2 frames after it (the first, and both for velocities),

where ``rot[..., 0, :]`` is the root's global rotation and the other joints'
rotations are local (quaternions ``(w, x, y, z)``, :mod:`qtg_runtime.quat`, any
scale), and returns ``(root (..., length, 3), rot (..., length, J, 4))``: float64
if an input is float64, else float32. The arguments are checked by the model's own
check (:func:`qtg_runtime.validate.check_context`: real dtypes, shapes, the same
leading dimensions, finite values, no zero-norm quaternion, roots within
:data:`qtg_runtime.validate.MAX_DISTANCE_CM` of the first past frame's ground point), and ``length`` is a
whole number of frames from 1 to :data:`qtg_runtime.validate.MAX_LENGTH`; anything
else is a ``ValueError`` naming the argument.

Time is counted in frames: ``t = 0`` is the last past frame, ``t = length + 1``
the first target frame, and generated frame ``t = 1 .. length`` sits at the
fraction ``s = t / (length + 1)`` of the way between them. The output
quaternions are sign-continuous with the last past frame.
"""

import math

import numpy as np

from . import quat, validate

LENGTH = 30


def zero_velocity(past_root, past_rot, target_root, target_rot, length=LENGTH):
    """The last past frame, held for ``length`` frames."""
    dtype = _dtype(past_root, past_rot, target_root, target_rot)
    past_root, past_rot, target_root, target_rot, lead, length = _check(past_root, past_rot, target_root, target_rot, length)
    root = np.broadcast_to(past_root[..., -1:, :], lead + (length, 3))
    rot = np.broadcast_to(past_rot[..., -1:, :, :], lead + (length,) + past_rot.shape[-2:])
    return _out(root, rot, dtype)


def interpolation(past_root, past_rot, target_root, target_rot, length=LENGTH):
    """Linear interpolation of the root position and shortest-path slerp of every
    joint rotation (the root's global one included) from the last past frame to
    the first target frame. Exact for a root moving at constant velocity and
    joints turning at constant angular velocity about fixed axes."""
    dtype = _dtype(past_root, past_rot, target_root, target_rot)
    past_root, past_rot, target_root, target_rot, lead, length = _check(past_root, past_rot, target_root, target_rot, length)
    s = _times(length) / (length + 1.0)
    a, b = past_root[..., -1:, :], target_root[..., :1, :]
    root = a + (b - a) * s[:, None]
    # Per joint, the arc's frames (..., J, length, 4). The shortest path from the last past
    # frame turns by at most 90 degrees (half angle), so the frames are already
    # sign-continuous with it and with each other.
    rot = quat.slerp_path(past_rot[..., -1, :, :], target_rot[..., 0, :, :], s)
    return _out(root, np.swapaxes(rot, -2, -3), dtype)


def inertialization(past_root, past_rot, target_root, target_rot, length=LENGTH, method="quintic", halflife=6.0):
    """Inertialization (Bollo, "Inertialization: High-Performance Animation
    Transitions in Gears of War", GDC 2018).

    Source: the past extrapolated with its last velocity, ``src(t) = p1 + t (p1 - p0)``.
    Destination: the target extrapolated backwards in time with its own velocity,
    ``dst(t) = g0 + (t - T) (g1 - g0)``, ``T = length + 1`` (so ``dst(T) = g0``).
    The offset ``x(t)`` starts at ``x0 = src(0) - dst(0)`` with velocity
    ``v0 = (p1 - p0) - (g1 - g0)`` and decays to zero by ``t = T``; the output is
    ``dst(t) + x(t)``.

    Rotations, per joint (the root's global rotation included), are the same in the
    tangent space: angular velocities ``w = log(q1 q0^-1)`` as scaled angle-axis
    vectors, ``src(t) = exp(t wp) p1``, ``dst(t) = exp((t - T) wg) g0``, the offset
    ``x0 = log(p1 dst(0)^-1)`` (shortest path) with velocity ``v0 = wp - wg``,
    output ``exp(x(t)) dst(t)``. (Taking ``wp - wg`` as the offset's velocity is the
    usual first-order approximation: it is exact when the axes coincide.)

    method ``"quintic"`` (Bollo's; the one the evaluation table uses): ``x(t)`` is the
    quintic with ``x(0) = x0``, ``x'(0) = v0``, ``x''(0) = 0`` and
    ``x(T) = x'(T) = x''(T) = 0`` (:func:`quintic_offset`), componentwise, with no
    clamping of the blend time: the transition must land on the target frame.

    method ``"spring"`` (spring inertialization, as in Holden's "Spring-It-On"
    articles): the offset follows a critically damped spring of half-life
    ``halflife`` frames, ``(x0 + (v0 + y x0) t) e^(-y t)`` with ``y = 2 ln 2 / halflife``,
    times the window ``1 - smootherstep(t / T)``, which keeps the spring's value,
    velocity and acceleration at ``t = 0`` and brings the offset exactly to zero,
    with zero velocity, at the target (:func:`spring_offset`).

    Both are exact, on every frame, for a motion whose past and target are the same
    constant-velocity movement (the offset is then zero), and match the context's
    value and velocity at both seams.
    """
    if method not in ("quintic", "spring"):
        raise ValueError(f"inertialization method must be 'quintic' or 'spring', not {method!r}")
    if method == "spring":
        halflife = _check_halflife(halflife)
    dtype = _dtype(past_root, past_rot, target_root, target_rot)
    past_root, past_rot, target_root, target_rot, lead, length = _check(past_root, past_rot, target_root, target_rot, length)
    T = length + 1.0
    t = _times(length)
    if method == "quintic":
        decay = lambda x0, v0, tt: quintic_offset(x0, v0, tt, T)  # noqa: E731
    else:
        decay = lambda x0, v0, tt: spring_offset(x0, v0, tt, T, halflife)  # noqa: E731

    # Root translation.
    p0, p1 = past_root[..., -2, :], past_root[..., -1, :]
    g0, g1 = target_root[..., 0, :], target_root[..., 1, :]
    vg = g1 - g0
    x0 = p1 - (g0 - T * vg)
    v0 = (p1 - p0) - vg
    dst = g0[..., None, :] + (t[:, None] - T) * vg[..., None, :]
    root = dst + decay(x0[..., None, :], v0[..., None, :], t[:, None])

    # Joint rotations, as offsets in scaled angle-axis form.
    q0, q1 = past_rot[..., -2, :, :], past_rot[..., -1, :, :]
    r0, r1 = target_rot[..., 0, :, :], target_rot[..., 1, :, :]
    wp = quat.to_scaled_angle_axis(quat.mul_inv(q1, q0))
    wg = quat.to_scaled_angle_axis(quat.mul_inv(r1, r0))
    dst0 = quat.mul(quat.from_scaled_angle_axis(-T * wg), r0)
    x0 = quat.to_scaled_angle_axis(quat.mul_inv(q1, dst0))
    v0 = wp - wg
    tt = t[:, None, None]
    dst = quat.mul(quat.from_scaled_angle_axis((tt - T) * wg[..., None, :, :]), r0[..., None, :, :])
    off = decay(x0[..., None, :, :], v0[..., None, :, :], tt)
    rot = quat.normalize(quat.mul(quat.from_scaled_angle_axis(off), dst))
    return _out(root, _continue_signs(q1, rot), dtype)


def quintic_offset(x0, v0, t, duration):
    """Bollo's quintic offset decay at times ``t`` (broadcast with ``x0``, ``v0``).

    The polynomial ``x(t)`` of degree five with ``x(0) = x0``, ``x'(0) = v0``,
    ``x''(0) = 0`` and ``x = x' = x'' = 0`` at ``t = duration``; zero after it::

        x(t) = A t^5 + B t^4 + C t^3 + v0 t + x0
        A = -(6 v0 D + 12 x0) / (2 D^5),  B = (16 v0 D + 30 x0) / (2 D^4),
        C = -(12 v0 D + 20 x0) / (2 D^3).
    """
    D = float(duration)
    x0, v0, t = np.asarray(x0), np.asarray(v0), np.asarray(t)
    A = -(6.0 * v0 * D + 12.0 * x0) / (2.0 * D ** 5)
    B = (16.0 * v0 * D + 30.0 * x0) / (2.0 * D ** 4)
    C = -(12.0 * v0 * D + 20.0 * x0) / (2.0 * D ** 3)
    tc = np.minimum(t, D)
    x = (((A * tc + B) * tc + C) * tc * tc + v0) * tc + x0
    return np.where(t < D, x, 0.0)


def spring_offset(x0, v0, t, duration, halflife=6.0):
    """Critically damped spring decay of an offset, landing exactly at ``duration``.

    ``(x0 + (v0 + y x0) t) exp(-y t) * (1 - smootherstep(t / duration))`` with
    ``y = 2 ln 2 / halflife`` (Holden's ``halflife_to_damping / 2``) and
    ``smootherstep(u) = 6 u^5 - 15 u^4 + 10 u^3``; zero after ``duration``. The window's
    first two derivatives vanish at both ends, so the spring's value, velocity and
    acceleration at ``t = 0`` are kept, and the offset and its velocity are zero at
    ``t = duration``.
    """
    y = 2.0 * math.log(2.0) / _check_halflife(halflife)
    x0, v0, t = np.asarray(x0), np.asarray(v0), np.asarray(t)
    u = np.clip(t / float(duration), 0.0, 1.0)
    window = 1.0 - u * u * u * (u * (6.0 * u - 15.0) + 10.0)
    return (x0 + (v0 + y * x0) * t) * np.exp(-y * t) * window


# ----------------------------------------------------------------------------- helpers


def _check_halflife(halflife):
    """``halflife`` as a float: a finite number of frames > 0, or a ``ValueError``."""
    if not (validate.is_number(halflife) and 0 < halflife < math.inf):
        raise ValueError(f"halflife must be a finite, positive number of frames, not {halflife!r}")
    return float(halflife)


def _times(length):
    return np.arange(1, length + 1, dtype=np.float64)


def _continue_signs(last, rot):
    """``rot`` ``(..., F, J, 4)`` signed to be continuous in time after ``last`` ``(..., J, 4)``."""
    seq = np.concatenate([np.broadcast_to(last[..., None, :, :], rot.shape[:-3] + (1,) + rot.shape[-2:]), rot], axis=-3)
    return quat.unroll(seq, axis=-3)[..., 1:, :, :]


def _dtype(*arrays):
    """The output dtype, as :meth:`qtg_runtime.Model.generate_transition` chooses it:
    float64 if any input is float64, else float32."""
    return np.float64 if any(np.asarray(a).dtype == np.float64 for a in arrays) else np.float32


def _out(root, rot, dtype):
    return np.array(root, dtype=dtype), np.array(rot, dtype=dtype)


def _check(past_root, past_rot, target_root, target_rot, length):
    """The context checked as :meth:`qtg_runtime.Model.generate_transition` checks it
    (:func:`qtg_runtime.validate.check_context`), as float64 with unit quaternions, and
    its leading shape."""
    length = validate.check_length(length)
    lead = validate.check_context(past_root, past_rot, target_root, target_rot)
    pr, pq, tr, tq = (np.asarray(a, dtype=np.float64) for a in (past_root, past_rot, target_root, target_rot))
    return pr, quat.normalize(pq), tr, quat.normalize(tq), lead, length


def inertialization_spring(past_root, past_rot, target_root, target_rot, length=LENGTH, halflife=6.0):
    """:func:`inertialization` with the damped-spring offset (``method="spring"``)."""
    return inertialization(past_root, past_rot, target_root, target_rot, length, method="spring", halflife=halflife)


# The classical transitions by name: the one table every tool (evaluate, generate, demo,
# bench) takes its baselines from. Each takes the context of generate_transition and length=.
METHODS = {
    "interpolation": interpolation,
    "inertialization": inertialization,
    "inertialization_spring": inertialization_spring,
    "zero_velocity": zero_velocity,
}
