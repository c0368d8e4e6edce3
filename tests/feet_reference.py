"""The previous, slower implementation of :func:`qtg_runtime.feet.plant` (commit 3992d39,
qtg_runtime/feet.py), kept verbatim as a reference: tests/test_feet.py checks that the
fast ``plant`` gives the same frames. Not part of the package; no tests of its own. Its
one change since: the contact speed threshold is the runtime's at 30 frames (a setting, not
the algorithm; the tests compare 30-frame windows).
"""

import numpy as np

from qtg_runtime import feet, metrics

HEIGHT_CM = metrics.CONTACT_HEIGHT_CM
SPEED_CM = feet.SPEED_CM
BLEND = 3
EPS = 1e-6


def _planted_steps(foot_pos, floor, height_cm, speed_cm):
    """``(contact (..., F-1, K), step (..., F-1, K, 3))`` of :func:`foot_contacts`."""
    f = np.asarray(foot_pos, np.float64)
    if f.ndim < 3 or f.shape[-1] != 3:
        raise ValueError(f"foot_pos: expected shape (..., F, K, 3), got {f.shape}")
    if floor is None:
        floor = f[..., 1].min(axis=-2)
    contact, _ = metrics.foot_contacts(f, range(f.shape[-2]), floor, height_cm, speed_cm)
    return contact, np.diff(f, axis=-3)


def _frames(steps):
    """Frame labels ``(..., F, K)`` from step labels ``(..., F-1, K)``: a frame is
    labelled where a labelled step starts or ends."""
    pad = np.zeros(steps.shape[:-2] + (1, steps.shape[-1]), bool)
    return np.concatenate([steps, pad], axis=-2) | np.concatenate([pad, steps], axis=-2)


# ----------------------------------------------------------------------------- small vector kernels
# A few matrix products instead of many element-wise operations: at batch 1 the cost
# of :func:`plant` is the number of NumPy calls, not the arithmetic.

# Rotation matrix entries as a linear map of the products q_i q_j (unit q).
_QQ = np.zeros((4, 4, 3, 3))
for (_r, _c), _terms in {
    (0, 0): {(0, 0): 1, (1, 1): 1, (2, 2): -1, (3, 3): -1}, (1, 1): {(0, 0): 1, (1, 1): -1, (2, 2): 1, (3, 3): -1},
    (2, 2): {(0, 0): 1, (1, 1): -1, (2, 2): -1, (3, 3): 1},
    (0, 1): {(1, 2): 2, (0, 3): -2}, (1, 0): {(1, 2): 2, (0, 3): 2},
    (0, 2): {(1, 3): 2, (0, 2): 2}, (2, 0): {(1, 3): 2, (0, 2): -2},
    (1, 2): {(2, 3): 2, (0, 1): -2}, (2, 1): {(2, 3): 2, (0, 1): 2},
}.items():
    for (_i, _j), _v in _terms.items():
        _QQ[_i, _j, _r, _c] = _v
_QQ = _QQ.reshape(16, 9)
# Hamilton product a * b = (a @ _MUL).reshape(4, 4) @ b.
_MUL = np.zeros((4, 4, 4))
for _i, _j, _k, _s in [(0, 0, 0, 1), (1, 1, 0, -1), (2, 2, 0, -1), (3, 3, 0, -1),
                       (0, 1, 1, 1), (1, 0, 1, 1), (2, 3, 1, 1), (3, 2, 1, -1),
                       (0, 2, 2, 1), (1, 3, 2, -1), (2, 0, 2, 1), (3, 1, 2, 1),
                       (0, 3, 3, 1), (1, 2, 3, 1), (2, 1, 3, -1), (3, 0, 3, 1)]:
    _MUL[_i, _k, _j] = _s  # a_i b_j contributes _s to component k
_MUL = _MUL.reshape(4, 16)
# Cross product a x b = (a outer b).reshape(9) @ _CROSS.
_CROSS = np.zeros((3, 3, 3))
for _i, _j, _k in [(1, 2, 0), (2, 0, 1), (0, 1, 2)]:
    _CROSS[_i, _j, _k], _CROSS[_j, _i, _k] = 1.0, -1.0
_CROSS = _CROSS.reshape(9, 3)


def _matrix(q):
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)``."""
    return ((q[..., :, None] * q[..., None, :]).reshape(q.shape[:-1] + (16,)) @ _QQ).reshape(q.shape[:-1] + (3, 3))


def _qmul(a, b):
    """Hamilton product ``a * b`` of ``(..., 4)`` quaternions (broadcasting)."""
    return ((a @ _MUL).reshape(a.shape[:-1] + (4, 4)) @ b[..., None])[..., 0]


def _cross(a, b):
    return (a[..., :, None] * b[..., None, :]).reshape(np.broadcast_shapes(a.shape, b.shape)[:-1] + (9,)) @ _CROSS


def _apply(m, v):
    """Matrices ``(..., 3, 3)`` times vectors ``(..., 3)``."""
    return (m @ v[..., None])[..., 0]


def _norm(v):
    return np.sqrt(np.sum(v * v, axis=-1))


def _angle_axis(angle, axis):
    """Quaternions ``(..., 4)`` of angles ``(...)`` about unit axes ``(..., 3)``."""
    half = 0.5 * angle[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def _unit(q):
    n = np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    return q / np.maximum(n, 1e-12)


# ----------------------------------------------------------------------------- two-bone IK


def _bend_axis(ac, ab, forward):
    """The normal ``(..., 3)`` of the leg's plane (hip->ankle ``ac``, hip->knee ``ab``):
    the knee bends about it. A straight leg has no plane; it bends towards
    ``forward`` (the character's facing), then any axis across the leg."""
    scale = _norm(ac) * _norm(ab)
    n = _cross(ac, ab)
    for other in (forward, np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])):
        bad = _norm(n) <= 1e-4 * scale
        if not bad.any():  # the usual case: every leg bent
            break
        n = np.where(bad[..., None], _cross(ac, other), n)
    return n / np.maximum(_norm(n), 1e-300)[..., None]


def two_bone_ik(a, b, c, target, forward=np.array([0.0, 0.0, 1.0]), eps=1e-4):
    """World rotations that carry the ankle ``c`` of the leg hip ``a`` -> knee ``b`` ->
    ankle ``c`` (positions ``(..., 3)``) to ``target`` ``(..., 3)`` (law of cosines).

    The knee bends about the leg's current plane (:func:`_bend_axis`; a straight leg
    bends towards ``forward``), the bone lengths stay. An unreachable target (further
    than the leg's length, or nearer the hip than the bones allow) is clamped: the
    ankle goes as near it as it can, on the line from the hip. Returns
    ``(hip_bend, knee_bend, swing, bend_axis, swing_axis)``: angles ``(...)`` and unit
    axes ``(..., 3)``. The new leg is: the lower leg turned about the knee by
    ``knee_bend`` about ``bend_axis``, then the whole leg about the hip by ``hip_bend``
    about ``bend_axis``, then by ``swing`` about ``swing_axis``.
    """
    ab, ac, at, bc = b - a, c - a, target - a, c - b
    lab, lac, lat0, lcb = _norm(ab), _norm(ac), _norm(at), _norm(bc)
    lo, hi = np.abs(lab - lcb) + eps, lab + lcb - eps
    lat = np.minimum(np.maximum(lat0, lo), np.maximum(hi, lo))

    def angle(cos):
        return np.arccos(np.minimum(np.maximum(cos, -1.0), 1.0))

    lab_, lcb_, lac_ = (np.maximum(x, 1e-12) for x in (lab, lcb, lac))
    ac_ab_0 = angle(np.sum(ac * ab, -1) / (lac_ * lab_))
    ba_bc_0 = angle(-np.sum(ab * bc, -1) / (lab_ * lcb_))
    ac_ab_1 = angle((lab * lab + lat * lat - lcb * lcb) / (2.0 * lab_ * lat))
    ba_bc_1 = angle((lab * lab + lcb * lcb - lat * lat) / (2.0 * lab_ * lcb_))
    n = _bend_axis(ac, ab, forward)
    m = _cross(ac, at)
    lm = _norm(m)
    swing = np.where(lat0 > eps, angle(np.sum(ac * at, -1) / (lac_ * np.maximum(lat0, 1e-12))), 0.0)
    # Parallel (no swing) or opposite (swing pi about any normal of ac: the bend axis).
    m = np.where((lm > 1e-9 * lac_ * np.maximum(lat0, 1e-12))[..., None], m / np.maximum(lm, 1e-300)[..., None], n)
    return ac_ab_1 - ac_ab_0, ba_bc_1 - ba_bc_0, swing, n, m


def leg_ik(local, globals_, a, b, c, target, forward=np.array([0.0, 0.0, 1.0])):
    """New local rotations ``(..., 3, 4)`` of a leg's hip, knee and ankle that bring the
    ankle to ``target`` (:func:`two_bone_ik`) and keep the foot's global orientation.

    local ``(..., 3, 4)``: the hip's, knee's and ankle's unit local quaternions;
    globals_ ``(..., 2, 3, 3)``: the hip's and knee's global rotation matrices;
    a, b, c, target ``(..., 3)``: hip, knee, ankle and target positions. The hip's
    parent and the joints below the ankle keep their rotations; each result is
    signed nearest its input.
    """
    hip_bend, knee_bend, swing, n, m = two_bone_ik(a, b, c, target, forward)
    # The world rotations as local ones: in the hip's frame (hip), the knee's (knee, ankle).
    axes = np.stack([n, m], axis=-1)  # (..., 3, 2)
    frame = np.swapaxes(globals_, -1, -2) @ axes[..., None, :, :]  # (..., 2, 3, 2)
    nh, mh, nk, mk = frame[..., 0, :, 0], frame[..., 0, :, 1], frame[..., 1, :, 0], frame[..., 1, :, 1]
    angles = np.stack([swing, hip_bend, knee_bend, -(hip_bend + knee_bend), -swing], axis=-1)
    r = _angle_axis(angles, np.stack([mh, nh, nk, nk, mk], axis=-2))  # (..., 5, 4)
    # hip * swing * bend; knee * bend; the ankle undoes the knee's new global change.
    hip = _qmul(local[..., 0, :], _qmul(r[..., 0, :], r[..., 1, :]))
    knee = _qmul(local[..., 1, :], r[..., 2, :])
    ankle = _qmul(_qmul(r[..., 3, :], r[..., 4, :]), local[..., 2, :])
    new = np.stack([hip, knee, ankle], axis=-2)
    return np.where(np.sum(new * local, axis=-1, keepdims=True) < 0.0, -new, new)


# ----------------------------------------------------------------------------- the clean-up


def _leg_arrays(feet):
    legs = np.array([[leg.hip, leg.knee, leg.ankle, leg.toe] for leg in feet])
    return legs, legs[:, 3] >= 0


def _chain_globals(root, rot, offsets, parents, joint):
    """Global rotation matrix ``(..., 3, 3)`` and position ``(..., 3)`` of ``joint``,
    walking down from the root: ``rot (..., J, 4)`` unit quaternions."""
    chain = [joint]
    while parents[chain[-1]] >= 0:
        chain.append(int(parents[chain[-1]]))
    chain = chain[::-1]
    g = _matrix(rot[..., chain[0], :])
    pos = root
    for j in chain[1:]:
        pos = pos + _apply(g, offsets[j])
        g = g @ _matrix(rot[..., j, :])
    return g, pos


def _leg_fk(root, rot, offsets, parents, legs):
    """Both legs' global matrices ``(..., 2, 3, 3, 3)`` (hip, knee, ankle) and positions
    ``(..., 2, 4, 3)`` (hip, knee, ankle, toe; the ankle's again where no toe), and the
    hips' parents' matrices ``(..., 2, 3, 3)``."""
    pg, pp = [], []
    cache = {}
    for hip in legs[:, 0]:
        p = int(parents[hip])
        if p not in cache:
            cache[p] = _chain_globals(root, rot, offsets, parents, p)
        pg.append(cache[p][0])
        pp.append(cache[p][1])
    pg, pp = np.stack(pg, axis=-3), np.stack(pp, axis=-2)
    m = _matrix(_unit(rot[..., legs[:, :3], :]))  # (..., 2, 3, 3, 3)
    off = offsets[legs]  # (2, 4, 3)
    off[legs[:, 3] < 0, 3] = 0.0
    hip = pg @ m[..., 0, :, :]
    knee = hip @ m[..., 1, :, :]
    ankle = knee @ m[..., 2, :, :]
    g = np.stack([hip, knee, ankle], axis=-3)
    a = pp + _apply(pg, off[:, 0])
    steps = _apply(g, off[:, 1:])  # (..., 2, 3, 3): hip->knee, knee->ankle, ankle->toe
    pos = np.concatenate([a[..., None, :], a[..., None, :] + np.cumsum(steps, axis=-2)], axis=-2)
    return g, pos, pg


def _runs(c):
    """For contact frames ``c (..., N, S)``: the start and end frame of the run each
    frame is in (its own frame index for a frame in no run), and for frames outside
    runs the end of the run before (-1: none) and the start of the run after (N: none)."""
    N = c.shape[-2]
    idx = np.arange(N)[:, None]
    before = np.concatenate([np.zeros_like(c[..., :1, :]), c[..., :-1, :]], axis=-2)
    after = np.concatenate([c[..., 1:, :], np.zeros_like(c[..., :1, :])], axis=-2)
    start = np.maximum.accumulate(np.where(c & ~before, idx, -1), axis=-2)
    end = np.flip(np.minimum.accumulate(np.flip(np.where(c & ~after, idx, N), -2), axis=-2), -2)
    prev_end = np.maximum.accumulate(np.where(c & ~after, idx, -1), axis=-2)
    next_start = np.flip(np.minimum.accumulate(np.flip(np.where(c & ~before, idx, N), -2), axis=-2), -2)
    return start, end, prev_end, next_start


def _take(a, i):
    """``a (..., N, S, C)`` at frame indices ``i (..., N, S)``, clipped to the frames."""
    N, S, C = a.shape[-3:]
    lead = int(np.prod(a.shape[:-3], dtype=np.int64))
    flat = np.minimum(np.maximum(i, 0), N - 1).reshape(lead, N, S) * S + _flat_base(lead, N, S)
    return a.reshape(-1, C)[flat.reshape(i.shape)]


def _flat_base(lead, N, S):
    """Flat row offsets ``(lead, 1, S)`` of the (batch, side) pairs of a ``(lead, N, S)`` array."""
    return (np.arange(lead)[:, None, None] * (N * S) + np.arange(S)[None, None, :])


def pin_offsets(foot_pos, floor=None, height_cm=HEIGHT_CM, speed_cm=SPEED_CM, blend=BLEND,
                fixed_start=True, fixed_end=True, toes=None, pin="mean"):
    """Horizontal displacements ``(..., N, S, 3)`` that pin planted feet.

    foot_pos ``(..., N, S, 2, 3)``: per frame and leg, the ankle and toe positions
    (the ankle's twice for a leg without toes; ``toes (S,)`` bool says which legs
    have them). Contacts as :func:`foot_contacts` (floor ``(..., S, 2)`` or None). A
    leg is planted over a step when its ankle is (the ankle then anchors it) or else
    its toe is (rolling over the toes); moving the foot by the displacement cancels
    the anchor's horizontal motion over every planted step, so the anchor stays put
    for the whole run of planted steps. Outside the runs the displacement fades
    linearly to zero over ``blend`` frames (or the frames there are before the next
    run or a fixed end).

    fixed_start, fixed_end: frame 0 / frame N-1 is a context frame, which is not
    moved: the displacement there is zero. A run reaching a fixed end is pinned where
    that frame has the foot; one reaching both ends spreads the context's own motion
    evenly over the run.
    """
    f = np.asarray(foot_pos, np.float64)
    N, S = f.shape[-4], f.shape[-3]
    if floor is not None:
        floor = np.asarray(floor, np.float64).reshape(np.shape(floor)[:-2] + (2 * S,))
    planted, step = _planted_steps(f.reshape(f.shape[:-3] + (2 * S, 3)), floor, height_cm, speed_cm)
    planted = planted.reshape(planted.shape[:-1] + (S, 2))
    if toes is not None:
        planted[..., 1] &= np.asarray(toes, bool)
    step = step.reshape(step.shape[:-2] + (S, 2, 3)) * np.array([1.0, 0.0, 1.0])
    moved = np.where(planted[..., 0, None], step[..., 0, :], np.where(planted[..., 1, None], step[..., 1, :], 0.0))
    zero = np.zeros(moved.shape[:-3] + (1,) + moved.shape[-2:])
    total = np.concatenate([zero, np.cumsum(moved, axis=-3)], axis=-3)  # (..., N, S, 3)
    c = _frames(planted.any(axis=-1))
    if not c.any():
        return np.zeros(f.shape[:-4] + (N, S, 3))
    start, end, prev_end, next_start = _runs(c)
    idx = np.arange(N)[:, None]
    to_start, to_end = total - _take(total, start), _take(total, end) - _take(total, start)
    lam = np.zeros(c.shape)
    reach = np.zeros(c.shape, bool)
    if fixed_end:
        reach = end == N - 1
        span = np.maximum(end - start, 1)
        lam = np.where(reach, np.where((start == 0) & fixed_start, (idx - start) / span, 1.0), 0.0)
    in_run = to_end * lam[..., None] - to_start
    if pin == "mean":  # a free run pinned at the anchor's mean position over the run
        free = ~reach if fixed_end else np.ones(c.shape, bool)
        if fixed_start:
            free &= start > 0
        acc = np.cumsum(np.where(c[..., None], to_start, 0.0), axis=-3)
        before = np.where((start > 0)[..., None], _take(acc, start - 1), 0.0)
        mean = (_take(acc, end) - before) / (end - start + 1)[..., None]
        in_run = np.where(free[..., None], mean - to_start, in_run)
    # Outside runs: fade the neighbouring runs' end and start displacements out and in.
    room = next_start - prev_end
    if fixed_end:
        room = np.minimum(room, np.where(next_start >= N, N - 1 - prev_end, room))
    if fixed_start:
        room = np.minimum(room, np.where(prev_end < 0, next_start, room))
    length = np.maximum(np.minimum(blend + 1, room), 1).astype(np.float64)
    w_out = np.where(prev_end >= 0, np.minimum(np.maximum(1.0 - (idx - prev_end) / length, 0.0), 1.0), 0.0)
    w_in = np.where(next_start < N, np.minimum(np.maximum(1.0 - (next_start - idx) / length, 0.0), 1.0), 0.0)
    d_end = _take(in_run, prev_end)
    d_start = _take(in_run, next_start)
    out_run = d_end * w_out[..., None] + d_start * w_in[..., None]
    return np.where(c[..., None], in_run, out_run)


def plant(root, rot, offsets, parents, feet, context=None, floor=None, height_cm=HEIGHT_CM,
          speed_cm=SPEED_CM, blend=BLEND, pin="mean"):
    """Pin the planted feet of generated frames: returns ``(root, rot)``, new arrays of
    the input shapes and dtype.

    root ``(..., T, 3)``, rot ``(..., T, J, 4)``: world-space frames (root global,
    others local); offsets ``(J, 3)``, parents ``(J,)``: the skeleton; feet: the legs,
    from :func:`find_feet` (None: nothing to do). context: ``(past_root (..., P, 3),
    past_rot (..., P, J, 4), target_root (..., K, 3), target_rot (..., K, J, 4))``, the
    frames before and after (as :func:`qtg_runtime.generate_transition` takes them):
    contacts are labelled on the whole window, and a contact that reaches the last
    past or first target frame is pinned where that frame has the foot, so the seams
    do not pop; None: the frames alone.

    Contacts: :func:`foot_contacts` of the ankles and toes (floor ``(..., 2, 2)``,
    the rest heights of (left ankle, left toe), (right ankle, right toe); None: their
    lowest height over the window), thresholds ``height_cm``, ``speed_cm``.
    Displacements: :func:`pin_offsets` (``blend`` frames of fade; ``pin="mean"``: a
    contact away from the context is pinned at the foot's mean place over the contact,
    which moves the foot least, ``"start"``: where it touched down; on the shipped
    model's locomotion windows "start" raised the MPJPE by 5%, "mean" by under 1%). Each displaced
    ankle is brought to its pin by :func:`two_bone_ik`, changing the hip's and knee's
    local rotations, and the ankle's so that the foot keeps its global orientation;
    the root, the other joints and the frames without a displacement are untouched.
    """
    root, rot = np.asarray(root), np.asarray(rot)
    J = len(parents)
    if rot.ndim < 3 or rot.shape[-2:] != (J, 4) or root.shape != rot.shape[:-2] + (3,):
        raise ValueError(f"plant: expected root (..., T, 3) and rot (..., T, {J}, 4), got {root.shape} and {rot.shape}")
    out_root, out_rot = root.copy(), rot.copy()
    if feet is None or rot.shape[-3] == 0 or rot.size == 0:
        return out_root, out_rot
    T = rot.shape[-3]
    R, Q, P, K = np.asarray(root, np.float64), np.asarray(rot, np.float64), 0, 0
    if context is not None:
        pr, pq, tr, tq = (np.asarray(a, np.float64) for a in context)
        P, K = pq.shape[-3], tq.shape[-3]
        lead = rot.shape[:-3]
        for name, a, tail in (("past_root", pr, (P, 3)), ("past_rot", pq, (P, J, 4)),
                              ("target_root", tr, (K, 3)), ("target_rot", tq, (K, J, 4))):
            if a.shape != lead + tail:
                raise ValueError(f"plant context {name}: expected shape {lead + tail}, got {a.shape}")
        R = np.concatenate([pr, R, tr], axis=-2)
        Q = np.concatenate([pq, Q, tq], axis=-3)
    legs, toes = _leg_arrays(feet)
    offsets = np.asarray(offsets, np.float64)
    parents = [int(p) for p in parents]
    # The inner frames: the last past frame, the transition, the first target frame.
    lo, hi = max(P - 1, 0), P + T + (1 if K else 0)
    Qn = Q.copy()
    anc = sorted({a for hip in legs[:, 0] for a in _ancestors(parents, hip)})
    Qn[..., anc, :] = _unit(Q[..., anc, :])
    g, pos, pg = _leg_fk(R, Qn, offsets, parents, legs)  # over all F frames
    foot = pos[..., 2:, :]  # (..., F, 2, 2, 3): ankle, toe
    if floor is None:
        floor = foot[..., 1].min(axis=-3)
    d = pin_offsets(foot[..., lo:hi, :, :, :], floor, height_cm, speed_cm, blend,
                    fixed_start=P > 0, fixed_end=K > 0, toes=toes, pin=pin)
    gen = slice(P - lo, P - lo + T)  # the transition's frames among the inner ones
    d = d[..., gen, :, :]
    active = np.any(d != 0.0, axis=-1)  # (..., T, 2)
    if not active.any():
        return out_root, out_rot
    sl = slice(P, P + T)
    g, pos, pg = g[..., sl, :, :, :, :], pos[..., sl, :, :, :], pg[..., sl, :, :, :]
    a, b, c = pos[..., 0, :], pos[..., 1, :], pos[..., 2, :]
    forward = _apply(_matrix(_unit(Q[..., sl, 0, :])), np.array([0.0, 0.0, 1.0]))[..., None, :]
    old = _unit(Q[..., sl, :, :][..., legs[:, :3], :])  # (..., T, 2, 3, 4) hip, knee, ankle
    new = leg_ik(old, g[..., :2, :, :], a, b, c, c + d, forward)
    new = np.where(active[..., None, None], new, Q[..., sl, :, :][..., legs[:, :3], :])
    out_rot[..., legs[:, :3], :] = new.astype(rot.dtype)
    return out_root, out_rot


def _ancestors(parents, j):
    chain = [j]
    while parents[chain[-1]] >= 0:
        chain.append(parents[chain[-1]])
    return chain
