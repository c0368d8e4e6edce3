"""The one check of a transition's world-space context, shared by every entry point
(:meth:`qtg_runtime.Model.generate_transition` and :mod:`qtg_runtime.baselines`), so
that they accept and refuse exactly the same arguments.

The context: ``past_root`` ``(..., 2, 3)`` root positions of the 2 frames before the
gap, ``past_rot`` ``(..., 2, J, 4)`` their rotations (w, x, y, z), and ``target_root``,
``target_rot`` the same for the 2 frames after it. Every array real (float, int or
unsigned), with the same leading (batch) dimensions, finite, no quaternion of
(near) zero norm, and every root within :data:`MAX_DISTANCE_CM` of the first past frame's
ground point (:func:`check_distance`). A failure is a ``ValueError`` naming the argument,
the expected shape and, for values, where the bad one is.
"""

import math

import numpy as np

from .space import PAST, TARGET
# Squared norms under this are zero-norm quaternions: no rotation can be read from them.
MIN_NORM2 = 1e-12
# Longest transition the baselines generate, in frames (5.5 minutes at 30 fps).
MAX_LENGTH = 10_000
# Context roots farther than this (cm, 10 km) from the first past frame's ground point are
# refused: float32 model space would lose the motion (and overflow towards 1e38).
MAX_DISTANCE_CM = 1e6
_HALF_GROUND = np.array([0.5, 0.0, 0.5])  # a position times this: half its ground point
_SURE_HALF = 0.5 * MAX_DISTANCE_CM / math.sqrt(3.0)  # halved components all within this: within the distance

NAMES = ("past_root", "past_rot", "target_root", "target_rot")


def check_context(past_root, past_rot, target_root, target_rot, joint_names=None):
    """Check a world-space context; returns its leading (batch) shape.

    ``joint_names`` (J names) fixes the number of joints and names them in errors;
    without it ``past_rot`` gives ``J``. Inputs may be any array-likes.
    """
    arrays = [as_array(name, a) for name, a in zip(NAMES, (past_root, past_rot, target_root, target_rot))]
    pr, qp, tr, qt = arrays
    lead = lead_shape("past_root", pr, (PAST, 3), None)
    if joint_names is None:  # past_rot gives the number of joints
        check_dtype("past_rot", qp)
        if qp.ndim < 3:
            raise ValueError(f"past_rot: expected shape (..., {PAST}, J, 4) ((w, x, y, z) quaternions of "
                             f"{PAST} frames x J joints), got {qp.shape}")
        joint_names = [f"joint {j}" for j in range(qp.shape[-2])]
    J = len(joint_names)
    lead_shape("past_rot", qp, (PAST, J, 4), lead, joint_names)
    lead_shape("target_root", tr, (TARGET, 3), lead)
    lead_shape("target_rot", qt, (TARGET, J, 4), lead, joint_names)
    check_all_finite(zip(NAMES, arrays))
    for name, q in (("past_rot", qp), ("target_rot", qt)):
        check_nonzero_quaternions(q, name, joint_names, lead)
    B = math.prod(lead)
    check_distance(np.concatenate((pr.reshape(B, PAST, 3), tr.reshape(B, TARGET, 3)), axis=1, dtype=np.float64), lead)
    return lead


def as_array(name, a):
    """``np.asarray(a)``, or a ``ValueError`` naming ``name`` where ``a`` is no array
    (a ragged list, say)."""
    try:
        return np.asarray(a)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{name}: not an array of numbers ({e})") from None


def lead_shape(name, a, tail, lead, joint_names=None):
    """Check ``a``'s dtype (real numbers), its trailing shape ``tail`` and its leading
    shape (``lead``, or any when None); returns the leading shape."""
    check_dtype(name, a)
    n = a.ndim - len(tail)
    if n < 0 or a.shape[n:] != tail:
        what = ("root positions (cm) of 2 frames" if tail[-1] == 3 else
                f"(w, x, y, z) quaternions of 2 frames x {tail[1]} joints: {', '.join(joint_names[:3])}, ...")
        raise ValueError(f"{name}: expected shape (..., {', '.join(map(str, tail))}) ({what}), got {a.shape}")
    if lead is not None and a.shape[:n] != lead:
        raise ValueError(f"{name}: leading (batch) dimensions {a.shape[:n]} differ from past_root's {lead}")
    return a.shape[:n]


def check_finite(a, name):
    """``ValueError`` naming ``name`` and the index of the first NaN or inf of ``a``."""
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        raise ValueError(f"{name}: NaN or inf at index {idx}")


def check_all_finite(named):
    """:func:`check_finite` of every ``(name, array)`` of ``named``, at the cost of one sum
    per array where all are finite (the sum is finite unless a value is not, or it overflows)."""
    named = list(named)
    with np.errstate(over="ignore", invalid="ignore"):
        sums = [np.add.reduce(a, None, dtype=np.float64) for _, a in named]
    if not all(math.isfinite(x) for x in sums):
        for name, a in named:
            check_finite(a, name)


def check_distance(roots, lead):
    """``ValueError`` when a root of the context frames ``roots`` ``(B, 4, 3)`` (finite
    float64: the 2 past frames, then the 2 target frames, ``B = prod(lead)``) lies more
    than :data:`MAX_DISTANCE_CM` (Euclidean) from the first past frame's ground point
    (its position at height 0): the one rule of every entry point. It names
    ``past_root`` or ``target_root``, the frame and the batch item."""
    if not roots.size:
        return
    half = roots * 0.5 - roots[:, :1] * _HALF_GROUND  # halves: no overflow, whatever the roots
    if np.maximum.reduce(np.abs(half), None) <= _SURE_HALF:  # the usual case: no norms needed
        return
    with np.errstate(over="ignore"):  # norms beyond 1e154 overflow to inf: far, as they should be
        far = np.einsum("...i,...i->...", half, half) > (0.5 * MAX_DISTANCE_CM) ** 2
    if far.any():
        b, f = (int(i) for i in np.argwhere(far)[0])
        name = "past_root" if f < PAST else "target_root"
        where = f"frame {f if f < PAST else f - PAST}" + (
            f", batch item {tuple(int(i) for i in np.unravel_index(b, lead))}" if lead else "")
        raise ValueError(f"{name}: {where} is {2.0 * math.hypot(*half[b, f].tolist()):.3g} cm from the first past "
                         f"frame's ground point; transitions work on context frames within {MAX_DISTANCE_CM:.0e} cm "
                         f"of each other")


def check_nonzero_quaternions(q, name, joint_names, lead):
    """``ValueError`` at the first quaternion of ``q`` ``(..., F, J, 4)`` whose squared
    norm is under :data:`MIN_NORM2`."""
    q = np.asarray(q, dtype=np.float64)
    with np.errstate(over="ignore"):  # quaternions of huge scale: inf, not zero
        norm2 = np.einsum("...i,...i->...", q, q)
    if norm2.size and norm2.min() < MIN_NORM2:
        where = tuple(int(i) for i in np.argwhere(norm2 < MIN_NORM2)[0])
        *b, f, j = where
        text = f"frame {f}, joint {j} ({joint_names[j]})" + (f", batch item {tuple(b)}" if lead else "")
        raise ValueError(f"{name}: zero-norm quaternion at {text}")


def check_length(length, name="length", lo=1):
    """A transition length: a whole number of frames, ``lo`` (1) to :data:`MAX_LENGTH`."""
    if not (is_whole(length) and lo <= length <= MAX_LENGTH):
        raise ValueError(f"{name} must be a whole number of frames from {lo} to {MAX_LENGTH}, not {length!r}")
    return int(length)


def is_number(x):
    """Whether ``x`` is one real number (a Python or NumPy int or float; not a bool, a string
    or an array): what a scalar argument must be before its range is checked."""
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def is_whole(x):
    """Whether ``x`` is one whole number (a Python or NumPy int; not a bool, a float such as
    ``2.0``, a string or an array)."""
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def check_dtype(name, a):
    """``ValueError`` naming ``name`` unless the array ``a`` holds real numbers (float, int
    or unsigned)."""
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{name}: expected real numbers, got dtype {a.dtype}")
