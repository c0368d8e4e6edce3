"""Transition quality metrics over predicted and true sequences, in NumPy.

Shapes: positions ``(..., T, J, 3)`` (cm), global quaternions ``(..., T, J, 4)``,
pose vectors ``(..., T, D)``; ``T`` is time (axis ``-3`` of positions and
quaternions, ``-2`` of pose vectors). Per-frame metrics return ``(..., T)``, one
value per sequence and frame, to be averaged by the caller; :func:`npss` and
:func:`foot_skate_cm` pool a whole batch as their definitions do.

L2P, L2Q and NPSS follow the LaFAN1 benchmark (Harvey et al. 2020,
``ubisoft-laforge-animation-dataset/lafan1/benchmarks.py``): per frame, the
Euclidean norm over all joints' normalised global positions (L2P) or global
quaternions (L2Q), averaged over frames and sequences; NPSS on the global
quaternions flattened to ``(batch, time, 4 J)``.
"""

import numpy as np

from . import quat, space

FEET = ("Foot_L", "Toes_L", "Foot_R", "Toes_R")
CONTACT_HEIGHT_CM = 2.0
SKATE_SPEED_CM = 1.0
PLANTED_SPEED_CM = 2.0  # a low foot slower than this (cm per frame) is planted, for the contact metrics
FLOOR_PERCENTILE = 1.0
UP = 1  # index of the vertical axis (Y up)


def _same_shape(pred, true, what):
    pred, true = np.asarray(pred, np.float64), np.asarray(true, np.float64)
    if pred.shape != true.shape:
        raise ValueError(f"{what}: predicted shape {pred.shape} differs from the true shape {true.shape}")
    return pred, true


def _check_last(a, name, size, ndim, want):
    if a.ndim < ndim or a.shape[-1] != size:
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")


def joint_errors(pred_pos, true_pos):
    """Euclidean distance of every joint, ``(..., T, J)``, from positions ``(..., T, J, 3)``."""
    pred, true = _same_shape(pred_pos, true_pos, "positions")
    _check_last(pred, "positions", 3, 3, "(..., T, J, 3)")
    return quat.length(pred - true)


def mpjpe_cm(pred_pos, true_pos, joints=None):
    """Mean per-joint position error ``(..., T)`` of global positions ``(..., T, J, 3)``
    in cm, averaged over ``joints`` (indices; default all joints: the model joints of
    a prepared dataset are its moving joints). ``.mean()`` of the result is the MPJPE."""
    err = joint_errors(pred_pos, true_pos)
    if joints is not None:
        err = err[..., list(joints)]
    return err.mean(axis=-1)


def mae(pred_pose, true_pose):
    """Mean absolute error of pose vectors ``(..., T, D)`` per frame, ``(..., T)``
    (the QTG paper's loss when the vectors are the model's normalised pose vectors)."""
    pred, true = _same_shape(pred_pose, true_pose, "pose vectors")
    if pred.ndim < 2:
        raise ValueError(f"pose vectors: expected shape (..., T, D), got {pred.shape}")
    return np.abs(pred - true).mean(axis=-1)


def l2q(pred_rot, true_rot):
    """LaFAN1's L2Q per frame, ``(..., T)``: the Euclidean norm over all joints and
    components of the difference of global quaternions ``(..., T, J, 4)``.

    Both are unit quaternions; each predicted one is signed nearest its true one, so
    the value does not depend on the (arbitrary) sign of either; for truth made
    hemisphere-consistent with :func:`qtg_runtime.space.canonical_signs` this is
    LaFAN1's computation."""
    pred, true = _same_shape(pred_rot, true_rot, "quaternions")
    _check_last(pred, "quaternions", 4, 3, "(..., T, J, 4)")
    pred, true = quat.normalize(pred), quat.normalize(true)
    pred = quat.align_signs(pred, true)
    return np.sqrt(np.sum((pred - true) ** 2, axis=(-2, -1)))


def position_stats(pos):
    """Mean and standard deviation ``(J, 3)`` of global positions ``(..., T, J, 3)`` over
    every sequence and frame: LaFAN1's ``x_mean``, ``x_std`` for :func:`l2p`."""
    pos = np.asarray(pos, np.float64)
    _check_last(pos, "positions", 3, 3, "(..., T, J, 3)")
    flat = pos.reshape(-1, pos.shape[-2], 3)
    return flat.mean(axis=0), flat.std(axis=0)


def l2p(pred_pos, true_pos, mean, std, eps=1e-8):
    """LaFAN1's L2P per frame, ``(..., T)``: the Euclidean norm over all joints of the
    difference of global positions ``(..., T, J, 3)`` normalised per coordinate by
    ``(pos - mean) / std`` (``mean``, ``std`` ``(J, 3)`` from :func:`position_stats` of the
    training data). The mean cancels in the difference; it is taken for fidelity."""
    pred, true = _same_shape(pred_pos, true_pos, "positions")
    _check_last(pred, "positions", 3, 3, "(..., T, J, 3)")
    mean, std = np.asarray(mean, np.float64), np.asarray(std, np.float64)
    for name, a in (("mean", mean), ("std", std)):
        try:
            np.broadcast_shapes(a.shape, pred.shape[-2:])
        except ValueError:
            raise ValueError(f"l2p {name}: expected shape (J, 3) = {pred.shape[-2:]}, got {a.shape}") from None
    std = np.maximum(std, eps)
    d = (pred - mean) / std - (true - mean) / std
    return np.sqrt(np.sum(d * d, axis=(-2, -1)))


def npss(pred, true):
    """Normalised Power Spectrum Similarity (Gopalakrishnan et al. 2019) as LaFAN1's
    ``fast_npss``: a single value for the batch.

    ``pred``, ``true`` ``(N, T, F)`` sequences, or ``(N, T, J, 4)`` quaternions
    (flattened to ``F = 4 J``; pass global quaternions with the prediction signed
    nearest the truth, see :func:`qtg_runtime.quat.align_signs` and
    :func:`qtg_runtime.space.canonical_signs`). Per sequence and
    feature: the power spectrum (squared real part of the FFT over time) normalised to
    sum 1, its cumulative sum, and the L1 distance between the two cumulative sums
    (an earth mover's distance); averaged with the true total power as weights. A
    feature with zero true power has zero weight; a prediction with zero power is
    taken as a flat spectrum."""
    pred, true = _same_shape(pred, true, "sequences")
    if pred.ndim < 3:
        raise ValueError(f"npss: expected (N, T, F) or (N, T, J, 4) sequences, got {pred.shape}")
    pred = pred.reshape(pred.shape[0], pred.shape[1], -1)
    true = true.reshape(true.shape[0], true.shape[1], -1)
    tp = np.real(np.fft.fft(true, axis=1)) ** 2
    pp = np.real(np.fft.fft(pred, axis=1)) ** 2
    t_total = tp.sum(axis=1)
    p_total = pp.sum(axis=1)
    T = true.shape[1]
    tn = tp / np.where(t_total > 0, t_total, 1.0)[:, None, :]
    pn = np.where(p_total[:, None, :] > 0, pp / np.where(p_total > 0, p_total, 1.0)[:, None, :], 1.0 / T)
    emd = np.abs(np.cumsum(pn, axis=1) - np.cumsum(tn, axis=1)).sum(axis=1)
    if t_total.sum() <= 0:
        return 0.0
    return float(np.average(emd, weights=t_total))


def floor_heights(pos, feet, percentile=FLOOR_PERCENTILE):
    """Per foot joint, the height it rests at on the floor: the ``percentile``-th
    percentile of its height over all frames of ``pos`` ``(..., T, J, 3)`` (the ground
    truth), ``(len(feet),)``. Ankles rest above the floor (about 12 cm in the Bandai
    data, toes about 4 cm), so contact is measured from this level, not from zero."""
    pos = np.asarray(pos, np.float64)
    _check_last(pos, "positions", 3, 3, "(..., T, J, 3)")
    h = pos[..., list(feet), UP].reshape(-1, len(feet))
    return np.percentile(h, percentile, axis=0)


def foot_contacts(pos, feet, floor, height=CONTACT_HEIGHT_CM, speed=None):
    """Contact and horizontal speed of the foot joints between consecutive frames.

    pos ``(..., T, J, 3)``; feet: joint indices; floor ``(len(feet),)`` from
    :func:`floor_heights`, or ``(..., len(feet))``, one floor per sequence. A foot
    joint is in contact over the step ``t-1 -> t`` when its height is below
    ``floor + height`` cm at both frames and, when ``speed`` is given, its horizontal
    speed over the step is below ``speed`` cm per frame (a planted foot; the
    default, None, labels by height alone). Returns
    ``(contact (..., T-1, len(feet)) bool, speed (..., T-1, len(feet)) cm per frame)``.
    """
    pos = np.asarray(pos, np.float64)
    _check_last(pos, "positions", 3, 3, "(..., T, J, 3)")
    f = pos[..., list(feet), :]
    floor = np.asarray(floor, np.float64)
    if floor.ndim > 1:
        floor = floor[..., None, :]  # one floor per sequence, the same over its frames
    low = f[..., UP] < floor + height
    v = horizontal_speed(f)
    contact = low[..., 1:, :] & low[..., :-1, :]
    if speed is not None:
        contact &= v < speed
    return contact, v


def horizontal_speed(f):
    """Horizontal (ground-plane) speed ``(..., T-1, K)`` in cm per frame of points
    ``(..., T, K, 3)`` between consecutive frames."""
    step = np.diff(f, axis=-3)
    return np.hypot(*(step[..., i] for i in range(3) if i != UP))


def foot_skate_cm(pos, feet, floor, height=CONTACT_HEIGHT_CM, speed=SKATE_SPEED_CM):
    """Foot skating of positions ``(..., T, J, 3)``: ``(mean speed, fraction)``.

    mean speed: the mean horizontal speed, in cm per frame, of the foot joints over
    the steps they are in contact (:func:`foot_contacts`: height below
    ``floor + height`` cm at both ends of the step); NaN when no step is.
    fraction: the fraction of those contact steps faster than ``speed`` cm per frame
    (a planted foot moves less), NaN when none is in contact.
    """
    contact, v = foot_contacts(pos, feet, floor, height)
    n = contact.sum()
    if n == 0:
        return float("nan"), float("nan")
    return float(v[contact].sum() / n), float((v[contact] > speed).sum() / n)


def feet_in_windows(R, Q, transitions, offsets, parents, feet):
    """Foot skate and MPJPE of transitions put back into their windows, with the truth's.

    ``R (B, F, 3)``, ``Q (B, F, J, 4)``: the true windows (``space.PAST`` context frames,
    the ``n`` transition frames, ``space.TARGET`` frames); ``transitions``: a dict of
    name -> ``(root (B, n, 3), rot (B, n, J, 4))`` that replace the window's transition
    frames; ``feet``: foot joint indices. Skate (:func:`foot_skate_cm`) is over the last
    past frame and the transition, on the floors of the truth's windows
    (:func:`floor_heights`); MPJPE over the transition. Returns a dict of name -> dict
    with ``positions`` ``(B, F, J, 3)`` (the whole window), ``skate_cm``,
    ``skate_fraction``, ``skate_ratio`` (over the truth's) and ``mpjpe_cm``, ``"truth"``
    first (its MPJPE 0)."""
    P, E = space.PAST, R.shape[1] - space.TARGET

    def whole(root, rot):
        return space.global_positions(np.concatenate([R[:, :P], root, R[:, E:]], 1),
                                      np.concatenate([Q[:, :P], rot, Q[:, E:]], 1), offsets, parents)

    truth = whole(R[:, P:E], Q[:, P:E])
    floor = floor_heights(truth, feet)
    true_skate = foot_skate_cm(truth[:, P - 1:E], feet, floor)[0]
    out = {}
    for name, pos in dict(truth=truth, **{k: whole(*v) for k, v in transitions.items()}).items():
        skate, fraction = foot_skate_cm(pos[:, P - 1:E], feet, floor)
        out[name] = dict(positions=pos, skate_cm=skate, skate_fraction=fraction, skate_ratio=skate / true_skate,
                         mpjpe_cm=float(mpjpe_cm(pos[:, P:E], truth[:, P:E]).mean()))
    return out


def seam_jumps(pos, past=2, target=2):
    """Velocity and acceleration jumps at the two seams of whole windows.

    pos ``(..., F, J, 3)``: ``past`` context frames, the transition, ``target`` frames
    (``past``, ``target`` >= 2). With ``x_k`` the positions and differences per frame:

    * start, velocity: ``|(x_P - x_{P-1}) - (x_{P-1} - x_{P-2})|``, the change from the
      last past velocity to the velocity into the first generated frame;
    * start, acceleration: ``|x_{P+1} - 3 x_P + 3 x_{P-1} - x_{P-2}|``, the change of
      acceleration across the seam (the past has only one acceleration-free velocity,
      so the second generated frame is used);
    * end, the mirror image at the first target frame ``E = F - target``: velocity
      ``|(x_{E+1} - x_E) - (x_E - x_{E-1})|``, acceleration
      ``|x_{E+1} - 3 x_E + 3 x_{E-1} - x_{E-2}|``.

    Each is averaged over joints: returns a dict of ``(...)`` arrays, keys
    ``velocity_start``, ``velocity_end``, ``acceleration_start``, ``acceleration_end``
    (cm per frame, cm per frame squared). Apply it to the ground truth for reference.
    """
    x = np.asarray(pos, np.float64)
    _check_last(x, "positions", 3, 3, "(..., F, J, 3)")
    F = x.shape[-3]
    if past < 2 or target < 2 or F < past + target + 2:
        raise ValueError(f"seam_jumps: need past >= 2, target >= 2 and at least 2 transition frames, "
                         f"got past={past}, target={target}, {F} frames")
    P, E = past, F - target

    def at(k):
        return x[..., k, :, :]

    def size(d):
        return quat.length(d).mean(axis=-1)

    return {
        "velocity_start": size(at(P) - 2 * at(P - 1) + at(P - 2)),
        "acceleration_start": size(at(P + 1) - 3 * at(P) + 3 * at(P - 1) - at(P - 2)),
        "velocity_end": size(at(E + 1) - 2 * at(E) + at(E - 1)),
        "acceleration_end": size(at(E + 1) - 3 * at(E) + 3 * at(E - 1) - at(E - 2)),
    }
