"""The output form of a QTG transition, shared by the training side and the runtime.

A transition of ``N`` frames is ``blend + window * correction``, or with the safety
gate ``line + gate * (blend + window * correction - line)``: the gate scales everything
the model adds to ``line`` (:func:`interpolation_line`), the classical interpolation
from the last past frame to the first target frame (root lerp, rotations slerp), so at
``gate = 0`` the result *is* :func:`qtg_runtime.baselines.interpolation`:

* ``blend`` (:func:`blend_matrix`): the classical curve through the context, a weighted
  sum of the 4 context frames ``[past0, past1, target0, target1]``. The network only
  learns what to add to it; an untrained network *is* the blend.
* ``window`` (:func:`seam_window`): the correction's scale per frame, small next to the
  seams so the first and last frames continue the context's velocity.
* ``gate`` (:func:`gate_features`, :func:`gate`): the safety mechanism, one weight in
  ``[0, 1]`` per transition on the whole correction. It falls towards 0 (the blend) when
  the correction looks unlike the ones that helped on motion held out from training.
  Its few parameters are calibrated after training on held-out kinds of motion
  (``qtg_export.calibrate``); without them the gate is 1.

The network is told how far it is from the target by the *time to arrival*
(:func:`time_to_arrival`): ``(N - t) / scale`` at step ``t = 0 .. N - 1``. It is
affine in ``t`` (the runtime's fold relies on that) and, with ``scale = 30``, equal to
the fraction ``1 - t / 30`` a 30-frame-only model was given.

Arrays are NumPy; the torch model computes the same formulas on tensors
(``qtg_export.model``) and the tests check that they agree.
"""

import numpy as np

BASES = ("hermite", "lerp", "none")
WINDOWS = ("sine", "none")
# Gate features, in the order of the gate's weights (see gate_features).
GATE_FEATURES = ("corr_rot", "corr_root", "vel_rot", "vel_root", "gap_rot", "novelty", "length")
GATE_EPS = 1e-6


def blend_matrix(kind, n):
    """``(n, 4)`` weights that make the classical blend from the 4 context frames
    ``[past0, past1, target0, target1]``: ``blend = W @ context``.

    Frame ``t = 1..n`` sits at ``s = t / (n + 1)`` between past1 (s = 0) and target0
    (s = 1). ``"lerp"``: linear interpolation of past1 and target0. ``"hermite"``: the
    cubic Hermite curve whose end tangents are the context's velocities,
    ``(past1 - past0) (n + 1)`` and ``(target1 - target0) (n + 1)``. ``"none"``: zeros
    (the paper's form, no blend)."""
    s = np.arange(1, n + 1) / (n + 1)
    W = np.zeros((n, 4))
    if kind == "lerp":
        W[:, 1], W[:, 2] = 1 - s, s
    elif kind == "hermite":
        h00 = 2 * s ** 3 - 3 * s ** 2 + 1
        h10 = s ** 3 - 2 * s ** 2 + s
        h01 = -2 * s ** 3 + 3 * s ** 2
        h11 = s ** 3 - s ** 2
        W[:, 0] = -h10 * (n + 1)
        W[:, 1] = h00 + h10 * (n + 1)
        W[:, 2] = h01 - h11 * (n + 1)
        W[:, 3] = h11 * (n + 1)
    elif kind != "none":
        raise ValueError(f"unknown blend {kind!r}: use one of {', '.join(BASES)}")
    return W


def seam_window(kind, n):
    """``(n,)`` scale of the correction per frame: ``"sine"`` is ``sin(pi t / (n + 1))``
    for ``t = 1..n``; ``"none"`` is ones."""
    if kind == "none":
        return np.ones(n)
    if kind == "sine":
        return np.sin(np.pi * np.arange(1, n + 1) / (n + 1))
    raise ValueError(f"unknown seam window {kind!r}: use one of {', '.join(WINDOWS)}")


def interpolation_line(context, n):
    """``(B, n, D)``: linear interpolation of the root and slerp of every quaternion from
    the last past frame to the first target frame of model-space context ``(B, 4, D)``
    (whose target quaternions are signed nearest the past's, :mod:`qtg_runtime.space`),
    at ``s = t / (n + 1)``, ``t = 1..n``."""
    context = np.asarray(context)
    a, b = context[:, 1], context[:, 2]  # (B, D)
    s = (np.arange(1, n + 1) / (n + 1))[None, :, None]  # (1, n, 1)
    B, D = a.shape
    qa, qb = a[:, 3:].reshape(B, 1, -1, 4), b[:, 3:].reshape(B, 1, -1, 4)
    theta = np.arccos(np.clip(np.sum(qa * qb, axis=-1), -1.0, 1.0))  # (B, 1, J)
    sin = np.sin(theta)
    near = sin < 1e-6
    sin = np.where(near, 1.0, sin)
    wa = np.where(near, 1.0 - s, np.sin((1.0 - s) * theta) / sin)  # (B, n, J)
    wb = np.where(near, s, np.sin(s * theta) / sin)
    q = wa[..., None] * qa + wb[..., None] * qb  # (B, n, J, 4)
    root = a[:, None, :3] * (1.0 - s) + b[:, None, :3] * s
    return np.concatenate([root, q.reshape(B, n, -1)], axis=-1)


def time_to_arrival(n, scale):
    """``(n,)`` time input of steps ``t = 0 .. n - 1``: ``(n - t) / scale``."""
    return (n - np.arange(n)) / float(scale)


def _log_rms(x, axes):
    return 0.5 * np.log(np.mean(np.square(x), axis=axes) + GATE_EPS)


def gate_features(context, correction, codes, root_std, code_mean, code_std, scale):
    """The gate's inputs ``(B, 7)``, in :data:`GATE_FEATURES` order.

    context ``(B, 4, D)`` model-space context frames; correction ``(B, n, D)`` the
    network's correction in model-space units (before the seam window); codes
    ``(B, 4, L)`` the encoder's latent codes of the context; root_std ``(3,)`` the root
    normaliser; code_mean, code_std ``(L,)`` the codes' statistics on the training
    windows; scale: the time scale (:func:`time_to_arrival`).

    Each is a log of a root-mean-square (so the gate sees ratios): the correction of
    the rotations and of the root (in root-std units), the context's velocity at both
    seams (rotations, root), the gap between the last past and the first target
    frame (rotations), how far the context's codes lie from the training codes (mean
    squared z-score), and the length."""
    context = np.asarray(context, np.float64)
    correction = np.asarray(correction, np.float64)
    vel = np.concatenate([context[:, 1:2] - context[:, :1], context[:, 3:] - context[:, 2:3]], axis=1)
    gap = context[:, 2] - context[:, 1]
    z = (np.asarray(codes, np.float64) - code_mean) / code_std
    n = correction.shape[1]
    return np.stack([
        _log_rms(correction[..., 3:], (1, 2)),
        _log_rms(correction[..., :3] / root_std, (1, 2)),
        _log_rms(vel[..., 3:], (1, 2)),
        _log_rms(vel[..., :3] / root_std, (1, 2)),
        _log_rms(gap[..., 3:], 1),
        0.5 * np.log(np.mean(z * z, axis=(1, 2)) + GATE_EPS),
        np.full(len(context), np.log(n / float(scale))),
    ], axis=1)


def gate(features, weight, bias):
    """The gate ``(B,)`` in ``[0, 1]``: ``sigmoid(features @ weight + bias)``;
    features ``(B, F)``, weight ``(F,)``, bias a number."""
    a = np.asarray(features, np.float64) @ np.asarray(weight, np.float64) + float(bias)
    return 0.5 * (1.0 + np.tanh(0.5 * a))  # sigmoid, without overflow
