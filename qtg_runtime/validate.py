"""The one check of a transition's world-space context, shared by every entry point
(:meth:`qtg_runtime.Model.generate_transition` and :mod:`qtg_runtime.baselines`), so
that they accept and refuse exactly the same arguments.

The context: ``past_root`` ``(..., 2, 3)`` root positions of the 2 frames before the
gap, ``past_rot`` ``(..., 2, J, 4)`` their rotations (w, x, y, z), and ``target_root``,
``target_rot`` the same for the 2 frames after it. Every array real (float, int or
unsigned), with the same leading (batch) dimensions, finite, and no quaternion of
(near) zero norm. A failure is a ``ValueError`` naming the argument, the expected shape
and, for values, where the bad one is.
"""

import math

import numpy as np

from .space import PAST, TARGET
# Squared norms under this are zero-norm quaternions: no rotation can be read from them.
MIN_NORM2 = 1e-12
# Longest transition the baselines generate, in frames (5.5 minutes at 30 fps).
MAX_LENGTH = 10_000

NAMES = ("past_root", "past_rot", "target_root", "target_rot")


def check_context(past_root, past_rot, target_root, target_rot, joint_names=None):
    """Check a world-space context; returns its leading (batch) shape.

    ``joint_names`` (J names) fixes the number of joints and names them in errors;
    without it ``past_rot`` gives ``J``. Inputs may be any array-likes.
    """
    arrays = [np.asarray(a) for a in (past_root, past_rot, target_root, target_rot)]
    pr, qp, tr, qt = arrays
    lead = lead_shape("past_root", pr, (PAST, 3), None)
    if joint_names is None:  # past_rot gives the number of joints
        _check_dtype("past_rot", qp)
        if qp.ndim < 3:
            raise ValueError(f"past_rot: expected shape (..., {PAST}, J, 4) ((w, x, y, z) quaternions of "
                             f"{PAST} frames x J joints), got {qp.shape}")
        joint_names = [f"joint {j}" for j in range(qp.shape[-2])]
    J = len(joint_names)
    lead_shape("past_rot", qp, (PAST, J, 4), lead, joint_names)
    lead_shape("target_root", tr, (TARGET, 3), lead)
    lead_shape("target_rot", qt, (TARGET, J, 4), lead, joint_names)
    with np.errstate(over="ignore", invalid="ignore"):  # one sum per array: finite unless a value is not (or it overflows)
        sums = [np.add.reduce(a, None, dtype=np.float64) for a in arrays]
    if not all(math.isfinite(x) for x in sums):
        for name, a in zip(NAMES, arrays):
            check_finite(a, name)
    for name, q in (("past_rot", qp), ("target_rot", qt)):
        check_nonzero_quaternions(q, name, joint_names, lead)
    return lead


def lead_shape(name, a, tail, lead, joint_names=None):
    """Check ``a``'s dtype (real numbers), its trailing shape ``tail`` and its leading
    shape (``lead``, or any when None); returns the leading shape."""
    _check_dtype(name, a)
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


def check_nonzero_quaternions(q, name, joint_names, lead):
    """``ValueError`` at the first quaternion of ``q`` ``(..., F, J, 4)`` whose squared
    norm is under :data:`MIN_NORM2`."""
    q = np.asarray(q, dtype=np.float64)
    norm2 = np.einsum("...i,...i->...", q, q)
    if norm2.size and norm2.min() < MIN_NORM2:
        where = tuple(int(i) for i in np.argwhere(norm2 < MIN_NORM2)[0])
        *b, f, j = where
        text = f"frame {f}, joint {j} ({joint_names[j]})" + (f", batch item {tuple(b)}" if lead else "")
        raise ValueError(f"{name}: zero-norm quaternion at {text}")


def check_length(length, name="length"):
    """A transition length: a whole number of frames, 1 to :data:`MAX_LENGTH`."""
    if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or not 1 <= length <= MAX_LENGTH:
        raise ValueError(f"{name} must be a whole number of frames from 1 to {MAX_LENGTH}, not {length!r}")
    return int(length)


def _check_dtype(name, a):
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{name}: expected real numbers, got dtype {a.dtype}")
