"""Planted feet: the legs of a rig, foot contacts, and a two-bone IK clean-up.

A generated transition's feet may slide while they should rest on the floor. This
module pins them, as a NumPy post-process of world-space frames (the network, and
its ONNX graph, know nothing of it):

- :func:`find_feet` finds the two legs (hip, knee, ankle, toe joint indices) of a
  rig from its joint names and parents;
- :func:`foot_contacts` labels, per foot joint and frame, whether it rests on the
  floor (low and slow; built on :func:`qtg_runtime.metrics.foot_contacts`);
- :func:`plant` pins each foot while it is in contact: the leg's hip and knee
  rotations are adjusted by :func:`two_bone_ik` so that the foot's contact point
  does not move horizontally, the foot keeping its global orientation; the
  correction is faded in and out over ``blend`` frames around every contact, and
  contacts that reach the context frames are pinned where the context has them,
  so neither the seams nor the ends of a contact pop.

Frames are ``root (..., F, 3)`` root positions (cm, Y up) and ``rot (..., F, J, 4)``
quaternions (w, x, y, z), the root's global and the others local to their parent,
on the skeleton ``offsets (J, 3)``, ``parents (J,)``, as
:func:`qtg_runtime.space.global_positions` takes them. Every function broadcasts
over leading (batch) dimensions.
"""

import functools
import re
from typing import NamedTuple

import numpy as np

from . import metrics

HEIGHT_CM = metrics.CONTACT_HEIGHT_CM  # a foot joint below floor + this is low
SPEED_CM = 2.0  # ... and one slower than this (cm per frame, horizontal) is planted (see benchmarks/feet_plant.py)
BLEND = 3  # frames over which a correction fades in and out around a contact
EPS = 1e-6


class Leg(NamedTuple):
    """Joint indices of one leg; ``toe`` is -1 where the rig has none."""

    hip: int
    knee: int
    ankle: int
    toe: int = -1


class Feet(NamedTuple):
    """The two legs of a rig, from :func:`find_feet`."""

    left: Leg
    right: Leg

    def foot_joints(self):
        """The foot joints (ankle, then toe where there is one, left leg first):
        the joints contacts are measured on, as :data:`qtg_runtime.metrics.FEET`."""
        return [j for leg in self for j in (leg.ankle, leg.toe) if j >= 0]


# ----------------------------------------------------------------------------- finding the legs

_LEFT = re.compile(r"left|(^|[^a-z])l($|[^a-z])")
_RIGHT = re.compile(r"right|(^|[^a-z])r($|[^a-z])")
_CAMEL = re.compile(r"(^|[^A-Za-z])([LR])(?=[A-Z0-9]|$)")  # LFoot, Bip01 L Foot, L
_FOOT = re.compile(r"foot|ankle")
_TOE = re.compile(r"toe")
_END = re.compile(r"end|site|nub|tip")


def _base(name):
    """A joint name without its namespace (``mixamorig:``, ``Beta:``, ``rig|``)."""
    return re.split(r"[:|]", str(name))[-1]


def side(name):
    """``"left"``, ``"right"`` or None: the side of the body a joint name says, from
    ``Left``/``left``/``_L``/``L_``/``.L``/``l_``/``LFoot``-style markings."""
    base = _base(name)
    low = base.lower()
    sides = {s for s, pattern in (("left", _LEFT), ("right", _RIGHT)) if pattern.search(low)}
    m = _CAMEL.search(base)
    if m:
        sides.add("left" if m.group(2) == "L" else "right")
    return sides.pop() if len(sides) == 1 else None


def _children(parents, j):
    return [k for k, p in enumerate(parents) if p == j]


def _leg_of(names, parents, ankle, what):
    """The :class:`Leg` above the ankle ``ankle``; a ValueError (naming ``what``) when the
    ankle has no knee and hip below the root."""
    knee = int(parents[ankle])
    hip = int(parents[knee]) if knee >= 0 else -1
    if knee <= 0 or hip <= 0:
        raise ValueError(f"{what}: joint {names[ankle]!r} needs a knee and a hip joint above it "
                         f"(its parent chain, below the root), got parents {knee} and {hip}")
    toes = [k for k in _children(parents, ankle) if _TOE.search(_base(names[k]).lower())] or _children(parents, ankle)
    toes = [k for k in toes if not _END.search(_base(names[k]).lower())] or toes
    return Leg(hip, knee, ankle, toes[0] if toes else -1)


def _auto_feet(names, parents):
    found = {}
    for s in ("left", "right"):
        cands = [j for j, n in enumerate(names)
                 if side(n) == s and _FOOT.search(_base(n).lower()) and not _TOE.search(_base(n).lower())]
        # The highest candidate in the chain: a foot joint none of whose ancestors is one.
        for j in cands:
            p, top = int(parents[j]), True
            while p >= 0:
                top &= p not in cands
                p = int(parents[p])
            if top:
                try:
                    found[s] = _leg_of(names, parents, j, "find_feet")
                except ValueError:
                    continue
                break
    return Feet(found["left"], found["right"]) if len(found) == 2 else None


def _named(names, name, what):
    try:
        return list(names).index(name)
    except ValueError:
        raise ValueError(f"{what}: no joint named {name!r} (joints: {', '.join(map(str, names))})") from None


def _override_leg(names, parents, spec, what):
    """A :class:`Leg` from an override: the ankle's name, or (hip, knee, ankle[, toe]) names."""
    if isinstance(spec, str):
        return _leg_of(names, parents, _named(names, spec, what), what)
    spec = list(spec)
    if len(spec) not in (3, 4):
        raise ValueError(f"{what}: expected an ankle name or (hip, knee, ankle[, toe]) names, got {spec!r}")
    idx = [_named(names, n, what) for n in spec]
    for child, parent in zip(idx[1:], idx):
        if parents[child] != parent:
            raise ValueError(f"{what}: joint {names[child]!r} is not a child of {names[parent]!r} "
                             f"(its parent is {names[parents[child]] if parents[child] >= 0 else None!r})")
    if idx[0] <= 0:
        raise ValueError(f"{what}: the hip {names[idx[0]]!r} cannot be the root")
    return Leg(*idx)


def find_feet(names, parents, override=None):
    """The legs of a rig: :class:`Feet` ``(left, right)`` of :class:`Leg` ``(hip, knee,
    ankle, toe)`` joint indices, or None when the names show no pair of feet.

    names ``(J,)`` joint names, parents ``(J,)`` parent indices (parents first). The
    ankle of each side is the highest joint whose name holds ``foot`` or ``ankle``
    (not ``toe``; case does not matter) and a side (:func:`side`); the knee is its
    parent, the hip its grandparent; the toe its child named ``toe`` (else its first
    child that is not an end site), -1 when it has none. Works on names such as
    ``Foot_L``, ``LeftFoot``/``LeftToeBase``/``LeftUpLeg``, ``mixamorig:LeftFoot``,
    ``l_ankle``, ``foot.L``, ``Bip01 L Foot``.

    override: ``{"left": spec, "right": spec}`` (or a pair), each spec the ankle's name
    or the names ``(hip, knee, ankle[, toe])``; a ValueError names any joint that does
    not exist or does not make a parent chain.
    """
    names = [str(n) for n in names]
    parents = [int(p) for p in np.asarray(parents).reshape(-1)]
    if len(parents) != len(names):
        raise ValueError(f"find_feet: {len(names)} names but {len(parents)} parents")
    if override is None:
        return _auto_feet(names, parents)
    if isinstance(override, dict):
        missing = {"left", "right"} - set(override)
        if missing:
            raise ValueError(f"find_feet override: missing {', '.join(sorted(missing))} (keys 'left' and 'right')")
        override = (override["left"], override["right"])
    if len(override) != 2:
        raise ValueError(f"find_feet override: expected (left, right), got {override!r}")
    return Feet(*(_override_leg(names, parents, spec, f"find_feet override ({s})")
                  for s, spec in zip(("left", "right"), override)))


# ----------------------------------------------------------------------------- contacts


def foot_contacts(foot_pos, floor=None, height_cm=HEIGHT_CM, speed_cm=SPEED_CM):
    """Per frame, whether each foot joint rests on the floor: ``(..., F, K)`` bool.

    foot_pos ``(..., F, K, 3)``: positions of ``K`` foot joints (ankles, toes) over
    ``F`` frames. floor ``(K,)`` or ``(..., K)``: the height each joint has when it
    rests on the floor (:func:`qtg_runtime.metrics.floor_heights` of the data; None:
    its lowest height over the ``F`` frames, which suits windows where every foot
    touches down). A joint is planted over a step ``t-1 -> t`` when it is below
    ``floor + height_cm`` at both ends and its horizontal speed is below ``speed_cm``
    cm per frame (:func:`qtg_runtime.metrics.foot_contacts`); a frame is in contact
    when a planted step starts or ends at it.
    """
    f = np.asarray(foot_pos, np.float64)
    if f.ndim < 3 or f.shape[-1] != 3:
        raise ValueError(f"foot_pos: expected shape (..., F, K, 3), got {f.shape}")
    if floor is None:
        floor = f[..., 1].min(axis=-2)
    contact, _ = metrics.foot_contacts(f, range(f.shape[-2]), floor, height_cm, speed_cm)
    pad = np.zeros(contact.shape[:-2] + (1, contact.shape[-1]), bool)
    return np.concatenate([contact, pad], axis=-2) | np.concatenate([pad, contact], axis=-2)


# ----------------------------------------------------------------------------- constant matrices
# At batch 1 the cost of :func:`plant` is the number of NumPy calls, not the arithmetic:
# small products are done as one 2-D matrix product with a constant matrix each.


def _pairs_matrix(pairs, width):
    """``(width, 2 * len(pairs))``: ``x @ m`` lists ``x[i]`` then ``x[j]`` of each pair."""
    m = np.zeros((width, 2 * len(pairs)))
    for p, (i, j) in enumerate(pairs):
        m[i, p] = m[j, len(pairs) + p] = 1.0
    return m


# Rotation matrix (row-major) and squared norm of a quaternion from its products q_i q_j.
_QPAIRS = [(0, 0), (1, 1), (2, 2), (3, 3), (0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
_QPICK = _pairs_matrix(_QPAIRS, 4)
_QQ = np.zeros((10, 10))
for _col, _terms in enumerate([{0: 1, 1: 1, 2: -1, 3: -1}, {7: 2, 6: -2}, {8: 2, 5: 2},
                               {7: 2, 6: 2}, {0: 1, 1: -1, 2: 1, 3: -1}, {9: 2, 4: -2},
                               {8: 2, 5: -2}, {9: 2, 4: 2}, {0: 1, 1: -1, 2: -1, 3: 1}, {0: 1, 1: 1, 2: 1, 3: 1}]):
    for _p, _v in _terms.items():
        _QQ[_p, _col] = _v
# Hamilton product a * b = (a @ _MUL).reshape(4, 4) @ b.
_MUL = np.zeros((4, 4, 4))
for _i, _j, _k, _s in [(0, 0, 0, 1), (1, 1, 0, -1), (2, 2, 0, -1), (3, 3, 0, -1),
                       (0, 1, 1, 1), (1, 0, 1, 1), (2, 3, 1, 1), (3, 2, 1, -1),
                       (0, 2, 2, 1), (1, 3, 2, -1), (2, 0, 2, 1), (3, 1, 2, 1),
                       (0, 3, 3, 1), (1, 2, 3, 1), (2, 1, 3, -1), (3, 0, 3, 1)]:
    _MUL[_i, _k, _j] = _s  # a_i b_j contributes _s to component k
_MUL = _MUL.reshape(4, 16)
# The leg's vectors U = (ab, bc, ac, at), flat (12,): the cross products ac x ab, ac x at.
_XPAIRS = [(6 + i, 3 * v + j) for v in (0, 3) for i, j in ((1, 2), (2, 0), (0, 1), (2, 1), (0, 2), (1, 0))]
_XPICK = _pairs_matrix(_XPAIRS, 12)
_XSUM = np.zeros((12, 6))
for _p in range(12):
    _XSUM[_p, 3 * (_p // 6) + _p % 3] = 1.0 if _p % 6 < 3 else -1.0
# Of the Gram matrix of U, flat (16,): ac.ab, -ab.bc, (lab^2 - lcb^2) / 2, (lab^2 + lcb^2) / 2, ac.at.
_GRAM = np.zeros((16, 5))
for _col, _terms in enumerate([{8: 1}, {1: -1}, {0: 0.5, 5: -0.5}, {0: 0.5, 5: 0.5}, {11: 1}]):
    for _p, _v in _terms.items():
        _GRAM[_p, _col] = _v
_LAT2 = np.array([0.0, 0.0, 0.5, -0.5, 0.0])  # + lat^2 times this
# Of the five angles (ac_ab_0, ba_bc_0, ac_ab_1, ba_bc_1, swing): the rotations' angles
# (swing, hip bend, knee bend, -(hip bend + knee bend), -swing).
_ANGLES = np.array([[0, -1, 0, 1, 0], [0, 0, -1, 1, 0], [0, 1, 0, -1, 0], [0, 0, 1, -1, 0], [1, 0, 0, 0, -1]], float)
_EYE = np.eye(3)
_UP = np.array([1.0, 0.0, 1.0])  # keeps the horizontal part


def _matrices(q):
    """Rotation matrices ``(n, 3, 3)`` of quaternions ``q (n, 4)`` of any norm (those of
    ``q / |q|``), and the squared norms ``(n,)``."""
    p = q @ _QPICK
    r = (p[:, :10] * p[:, 10:]) @ _QQ
    return (r[:, :9] / r[:, 9:]).reshape(-1, 3, 3), r[:, 9]


# ----------------------------------------------------------------------------- two-bone IK


def _bend_axis(ac, ab, n, forward):
    """The knee's bend axes ``(n, 3)`` where the leg hip->knee ``ab``, hip->ankle ``ac``
    is straight (the cross product ``n`` vanishes): across ``forward`` (the character's
    facing), then any axis across the leg. Only called when some leg is straight."""
    scale = np.linalg.norm(ac, axis=-1) * np.linalg.norm(ab, axis=-1)
    for other in (forward, np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])):
        bad = np.linalg.norm(n, axis=-1) <= 1e-4 * scale
        if not bad.any():
            break
        n = np.where(bad[:, None], np.cross(ac, np.broadcast_to(other, ac.shape)), n)
    return n


def _two_bone(u, forward, eps=1e-4):
    """The two-bone IK of legs ``u (n, 4, 3)``: hip->knee, knee->ankle, hip->ankle and
    hip->target vectors. Returns the rotation angles ``(n, 5)`` (swing, hip bend, knee
    bend, -(hip bend + knee bend), -swing) and the unit bend and swing axes ``(n, 2, 3)``;
    see :func:`two_bone_ik`. ``forward (n, 3)`` is only used where a leg is straight."""
    gram = (u @ np.swapaxes(u, -1, -2)).reshape(-1, 16)
    lengths = np.sqrt(gram[:, ::5])  # lab, lcb, lac, lat0
    lab, lcb, lat0 = lengths[:, 0], lengths[:, 1], lengths[:, 3]
    lo = np.abs(lab - lcb) + eps
    lat = np.minimum(np.maximum(lat0, lo), np.maximum(lab + lcb - eps, lo))
    safe = np.maximum(lengths, 1e-12)  # lab_, lcb_, lac_, lat0_
    num = gram @ _GRAM + np.multiply.outer(lat * lat, _LAT2)
    den = np.concatenate([safe, lat[:, None]], axis=1)
    den = den[:, [2, 0, 0, 0, 2]] * den[:, [0, 1, 4, 1, 3]]
    angles = np.arccos(np.clip(num / den, -1.0, 1.0))
    angles[:, 4] *= lat0 > eps
    # The bend axis ac x ab and the swing axis ac x at.
    flat = u.reshape(-1, 12)
    p = flat @ _XPICK
    axes = ((p[:, :12] * p[:, 12:]) @ _XSUM).reshape(-1, 2, 3)
    norms = np.sqrt((axes * axes) @ np.ones(3))
    if (norms[:, 0] <= 1e-4 * lengths[:, 2] * lab).any():
        axes[:, 0] = _bend_axis(flat[:, 6:9], flat[:, 0:3], axes[:, 0], forward)
        norms[:, 0] = np.linalg.norm(axes[:, 0], axis=-1)
    axes /= np.maximum(norms, 1e-300)[:, :, None]
    swing_ok = norms[:, 1] > 1e-9 * safe[:, 2] * safe[:, 3]
    if not swing_ok.all():  # parallel (no swing) or opposite (swing pi about the bend axis)
        axes[:, 1] = np.where(swing_ok[:, None], axes[:, 1], axes[:, 0])
    return angles @ _ANGLES, axes


def _leg_vectors(a, b, c, target):
    """``(n, 4, 3)``: hip->knee, knee->ankle, hip->ankle, hip->target of ``(..., 3)`` points."""
    u = np.stack(np.broadcast_arrays(b - a, c - b, c - a, target - a), axis=-2)
    return u.reshape(-1, 4, 3)


def two_bone_ik(a, b, c, target, forward=np.array([0.0, 0.0, 1.0]), eps=1e-4):
    """World rotations that carry the ankle ``c`` of the leg hip ``a`` -> knee ``b`` ->
    ankle ``c`` (positions ``(..., 3)``) to ``target`` ``(..., 3)`` (law of cosines).

    The knee bends about the leg's current plane (a straight leg bends towards
    ``forward``, the character's facing, then about any axis across the leg), the bone
    lengths stay. An unreachable target (further than the leg's length, or nearer the
    hip than the bones allow) is clamped: the ankle goes as near it as it can, on the
    line from the hip. Returns ``(hip_bend, knee_bend, swing, bend_axis, swing_axis)``:
    angles ``(...)`` and unit axes ``(..., 3)``. The new leg is: the lower leg turned
    about the knee by ``knee_bend`` about ``bend_axis``, then the whole leg about the
    hip by ``hip_bend`` about ``bend_axis``, then by ``swing`` about ``swing_axis``.
    """
    a, b, c, target = (np.asarray(x, np.float64) for x in (a, b, c, target))
    shape = np.broadcast_shapes(a.shape, b.shape, c.shape, target.shape)[:-1]
    u = _leg_vectors(a, b, c, target)
    forward = np.broadcast_to(forward, shape + (3,)).reshape(-1, 3)
    angles, axes = _two_bone(u, forward, eps)
    angles, axes = angles.reshape(shape + (5,)), axes.reshape(shape + (2, 3))
    return angles[..., 1], angles[..., 2], angles[..., 0], axes[..., 0, :], axes[..., 1, :]


def _leg_ik(local, globals_, u, forward):
    """:func:`leg_ik` of ``n`` legs, flat: local ``(n, 3, 4)`` unit quaternions, globals_
    ``(n, 2, 3, 3)``, u ``(n, 4, 3)`` (:func:`_leg_vectors`), forward ``(n, 3)``."""
    angles, axes = _two_bone(u, forward)
    # The axes in the hip's and the knee's frames, rows (n_hip, m_hip, n_knee, m_knee).
    frame = (axes[:, None] @ globals_).reshape(-1, 4, 3)[:, [1, 0, 2, 2, 3]]
    half = 0.5 * angles
    # z: the locals, the five rotations about (m_hip, n_hip, n_knee, n_knee, m_knee), 1.
    z = np.empty((len(u), 9, 4))
    z[:, :3] = local
    z[:, 3:8, 0] = np.cos(half)
    np.multiply(np.sin(half)[:, :, None], frame, out=z[:, 3:8, 1:])
    z[:, 8] = (1.0, 0.0, 0.0, 0.0)
    left = (z.reshape(-1, 4) @ _MUL).reshape(-1, 9, 4, 4)
    # hip * swing * bend; knee * bend; the ankle undoes the knee's new global change.
    new = (left[:, [0, 1, 6]] @ (left[:, [3, 8, 7]] @ z[:, [4, 5, 2], :, None]))[..., 0]
    return new * np.copysign(1.0, (new * local).reshape(-1, 4) @ np.ones(4)).reshape(-1, 3, 1)


def leg_ik(local, globals_, a, b, c, target, forward=np.array([0.0, 0.0, 1.0])):
    """New local rotations ``(..., 3, 4)`` of a leg's hip, knee and ankle that bring the
    ankle to ``target`` (:func:`two_bone_ik`) and keep the foot's global orientation.

    local ``(..., 3, 4)``: the hip's, knee's and ankle's unit local quaternions;
    globals_ ``(..., 2, 3, 3)``: the hip's and knee's global rotation matrices;
    a, b, c, target ``(..., 3)``: hip, knee, ankle and target positions. The hip's
    parent and the joints below the ankle keep their rotations; each result is
    signed nearest its input.
    """
    local, globals_, forward = (np.asarray(x, np.float64) for x in (local, globals_, forward))
    a, b, c, target = (np.asarray(x, np.float64) for x in (a, b, c, target))
    shape = np.broadcast_shapes(local.shape[:-2], globals_.shape[:-3], forward.shape[:-1],
                                *(x.shape[:-1] for x in (a, b, c, target)))

    def flat(x, tail):
        return np.broadcast_to(x, shape + tail).reshape((-1,) + tail)

    u = _leg_vectors(*(flat(x, (3,)) for x in (a, b, c, target)))
    new = _leg_ik(flat(local, (3, 4)), flat(globals_, (2, 3, 3)), u, flat(forward, (3,)))
    return new.reshape(shape + (3, 4))


# ----------------------------------------------------------------------------- pinning


@functools.lru_cache(maxsize=64)
def _frame_index(N):
    """``(N, 1)`` frame indices and ``(N, 1)`` fractions ``k / max(N - 1, 1)``."""
    k = np.arange(N)[:, None]
    return k, k / max(N - 1, 1)


@functools.lru_cache(maxsize=64)
def _row_base(B, N, S):
    """``(B, 1, S)``: the flat row of frame 0 of each (batch, leg) sequence in a
    ``(B, S, N + 2)`` array of rows, whose first and last row per sequence are padding."""
    base = np.arange(B * S).reshape(B, 1, S) * (N + 2) + 1
    base.flags.writeable = False
    return base


def _runs(start, end):
    """Of run start and end flags ``(B, N, S)``: per frame, the start of the run it is in
    or the last before (-1: none), the end of the run it is in or the next (N: none), the
    end of the last run before (-1) and the start of the next (N)."""
    N = start.shape[1]
    k, _ = _frame_index(N)
    last = np.maximum.accumulate
    next_ = np.minimum.accumulate
    return (last(np.where(start, k, -1), axis=1), next_(np.where(end, k, N)[:, ::-1], axis=1)[:, ::-1],
            last(np.where(end, k, -1), axis=1), next_(np.where(start, k, N)[:, ::-1], axis=1)[:, ::-1])


def _pins(foot, floor, height_cm, speed_cm, blend, fixed_start, fixed_end, toes, pin):
    """:func:`pin_offsets` of ``foot (B, N, S, 2, 3)`` (one batch axis), floor
    ``(B, S, 2)``: ``(B, N, S, 3)``, or None when no foot is planted anywhere."""
    B, N, S = foot.shape[:3]
    low = foot[..., 1] < floor[:, None] + height_cm  # (B, N, S, 2)
    step = foot[:, 1:] - foot[:, :-1]
    planted = low[:, 1:] & low[:, :-1] & (np.hypot(step[..., 0], step[..., 2]) < speed_cm)
    if toes is not None:
        planted[..., 1] &= toes
    if not planted.any():
        return None
    # The anchor's horizontal motion over planted steps (the ankle's, else the toe's), summed.
    moved = np.where(planted[..., 0, None], step[..., 0, :], np.where(planted[..., 1, None], step[..., 1, :], 0.0))
    total = np.zeros((B, N, S, 3))
    np.cumsum(moved * _UP, axis=1, out=total[:, 1:])
    # Contact frames, padded with a frame out of contact at both ends; run starts and ends.
    pad = np.zeros((B, N + 2, S), bool)
    contact = planted[..., 0] | planted[..., 1]
    pad[:, 1:N] = contact
    pad[:, 2:N + 1] |= contact
    c = pad[:, 1:-1]
    start, end, prev_end, next_start = _runs(c > pad[:, :-2], c > pad[:, 2:])
    # Per-frame values gathered from rows (B, S, N + 2), padded with zero rows.
    rows = np.zeros((B, S, N + 2, 3))
    flat = rows.reshape(-1, 3)
    base = _row_base(B, N, S)
    if pin == "mean":  # a free run pinned at the anchor's mean position over the run
        np.cumsum(np.where(c[..., None], total, 0.0).swapaxes(1, 2), axis=2, out=rows[:, :, 1:-1])
        anchor = (flat[end + base] - flat[start + (base - 1)]) / (end - start + 1)[..., None]
    else:  # where it touched down
        rows[:, :, 1:-1] = total.swapaxes(1, 2)
        anchor = flat[start + base]
    if fixed_start or fixed_end:
        # Runs reaching a fixed end are pinned where that frame has the foot (total is 0
        # at frame 0); one reaching both moves as the context does, evenly over the run.
        _, frac = _frame_index(N)
        reach = end == N - 1 if fixed_end else False
        held = start == 0 if fixed_start else False
        weight = np.where(reach, np.where(held, frac, 1.0), 0.0)
        anchor = np.where((reach | held)[..., None], total[:, -1:] * weight[..., None], anchor)
    in_run = anchor - total
    # Outside runs: the neighbouring runs' end and start displacements fade out and in,
    # over blend + 1 frames or the room there is (a fixed end counts as a run).
    rows[:, :, 1:-1] = in_run.swapaxes(1, 2)
    k, _ = _frame_index(N)
    room = next_start - prev_end
    if fixed_end:
        room -= next_start == N
    if fixed_start:
        room -= prev_end < 0
    length = np.maximum(np.minimum(room, blend + 1), 1)
    fade_out = np.maximum(length - (k - prev_end), 0) / length
    fade_in = np.maximum(length - (next_start - k), 0) / length
    out = flat[prev_end + base] * fade_out[..., None] + flat[next_start + base] * fade_in[..., None]
    return np.where(c[..., None], in_run, out)


def pin_offsets(foot_pos, floor=None, height_cm=HEIGHT_CM, speed_cm=SPEED_CM, blend=BLEND,
                fixed_start=True, fixed_end=True, toes=None, pin="mean"):
    """Horizontal displacements ``(..., N, S, 3)`` that pin planted feet.

    foot_pos ``(..., N, S, 2, 3)``: per frame and leg, the ankle and toe positions
    (the ankle's twice for a leg without toes; ``toes (S,)`` bool says which legs
    have them). Contacts as :func:`foot_contacts` (floor ``(..., S, 2)`` or None: the
    lowest heights over the frames). A leg is planted over a step when its ankle is
    (the ankle then anchors it) or else its toe is (rolling over the toes); moving the
    foot by the displacement cancels the anchor's horizontal motion over every planted
    step, so the anchor stays put for the whole run of planted steps: at its mean
    place over the run (``pin="mean"``, which moves the foot least) or where it touched
    down (``"start"``). Outside the runs the displacement fades linearly to zero over
    ``blend`` frames (or the frames there are before the next run or a fixed end).

    fixed_start, fixed_end: frame 0 / frame N-1 is a context frame, which is not
    moved: the displacement there is zero. A run reaching a fixed end is pinned where
    that frame has the foot; one reaching both ends spreads the context's own motion
    evenly over the run.
    """
    f = np.asarray(foot_pos, np.float64)
    if f.ndim < 4 or f.shape[-2:] != (2, 3):
        raise ValueError(f"pin_offsets foot_pos: expected shape (..., N, S, 2, 3), got {f.shape}")
    if pin not in ("mean", "start"):
        raise ValueError(f"pin_offsets pin: expected 'mean' or 'start', got {pin!r}")
    lead, (N, S) = f.shape[:-4], f.shape[-4:-2]
    f = f.reshape((-1, N, S, 2, 3))
    if floor is None:
        floor = f[..., 1].min(axis=1)
    else:
        floor = np.broadcast_to(np.asarray(floor, np.float64), lead + (S, 2)).reshape(-1, S, 2)
    if toes is not None:
        toes = np.asarray(toes, bool)
    d = _pins(f, floor, height_cm, speed_cm, blend, fixed_start, fixed_end, toes, pin) if N > 1 else None
    return np.zeros(lead + (N, S, 3)) if d is None else d.reshape(lead + (N, S, 3))


# ----------------------------------------------------------------------------- the clean-up


class FootRig(NamedTuple):
    """What :func:`plant` needs of a skeleton, from :func:`prepare` (compute it once)."""

    feet: Feet
    num_joints: int
    chain: np.ndarray  # (S, L): per leg the root, the hip's ancestors, hip, knee, ankle (padded after the root)
    steps: np.ndarray  # (S, L, 3, 1): per chain joint the offset of the next (the ankle's: the toe's, 0 if none)
    pad: object  # (S, L, 1, 1) bool where a chain is padded (an identity joint), or None


def _ancestors(parents, j):
    chain = [j]
    while parents[chain[-1]] >= 0:
        chain.append(parents[chain[-1]])
    return chain[::-1]


def prepare(offsets, parents, feet):
    """The :class:`FootRig` of the skeleton ``offsets (J, 3)``, ``parents (J,)`` and its
    legs ``feet`` (:func:`find_feet`); None when ``feet`` is None. Pass it to
    :func:`plant` as ``feet`` to skip this set-up on every call."""
    if feet is None:
        return None
    if isinstance(feet, FootRig):
        return feet
    offsets = np.asarray(offsets, np.float64)
    parents = [int(p) for p in np.asarray(parents).reshape(-1)]
    if offsets.shape != (len(parents), 3):
        raise ValueError(f"prepare: expected offsets ({len(parents)}, 3) for {len(parents)} parents, "
                         f"got {offsets.shape}")
    chains = []
    for leg in feet:
        chain = _ancestors(parents, leg.ankle)
        if chain[-3:] != [leg.hip, leg.knee, leg.ankle] or len(chain) < 4:
            raise ValueError(f"prepare: leg {leg} is not a hip -> knee -> ankle chain below the root")
        chains.append(chain)
    L = max(map(len, chains))
    pad = np.zeros((len(chains), L), bool)
    steps = np.zeros((len(chains), L, 3))
    for s, (chain, leg) in enumerate(zip(chains, feet)):
        n = L - len(chain)
        pad[s, 1:1 + n] = True
        chains[s] = chain[:1] + chain[:1] * n + chain[1:]
        below = chain[1:] + [leg.toe]
        steps[s, n:] = [offsets[j] if j >= 0 else 0.0 for j in below]
    return FootRig(Feet(*feet), len(parents), np.array(chains), steps[..., None],
                   pad[:, :, None, None] if pad.any() else None)


def _leg_fk(rig, root, q):
    """Global matrices ``(B, F, S, L, 3, 3)`` of the chain joints and positions
    ``(B, F, S, L, 3)`` of the joints below them (hip ... ankle, toe), from root
    positions ``(B, F, 3)`` and the chain's quaternions ``q (B, F, S, L, 4)``; and the
    squared norms ``(B, F, S, L)`` of ``q``."""
    shape = q.shape[:-1]
    m, norm2 = _matrices(q.reshape(-1, 4))
    g = m.reshape(shape + (3, 3))
    if rig.pad is not None:
        g = np.where(rig.pad, _EYE, g)
    for i in range(1, shape[-1]):
        np.matmul(g[..., i - 1, :, :], g[..., i, :, :], out=g[..., i, :, :])
    step = (g @ rig.steps)[..., 0]
    pos = np.empty(step.shape)
    np.add(root[:, :, None, :], step[..., 0, :], out=pos[..., 0, :])
    for i in range(1, shape[-1]):
        np.add(pos[..., i - 1, :], step[..., i, :], out=pos[..., i, :])
    return g, pos, norm2.reshape(shape)


def _context(root, rot, context, J):
    """The whole window ``(B, F, 3)``, ``(B, F, J, 4)`` and the number of past and target frames."""
    lead = rot.shape[:-3]
    if context is None:
        return root.reshape((-1,) + root.shape[-2:]), rot.reshape((-1,) + rot.shape[-3:]), 0, 0
    if len(context) != 4:
        raise ValueError(f"plant context: expected (past_root, past_rot, target_root, target_rot), "
                         f"got {len(context)} arrays")
    pr, pq, tr, tq = (np.asarray(a) for a in context)
    P, K = (pq.shape[-3] if pq.ndim >= 3 else 0), (tq.shape[-3] if tq.ndim >= 3 else 0)
    for name, a, tail in (("past_root", pr, (P, 3)), ("past_rot", pq, (P, J, 4)),
                          ("target_root", tr, (K, 3)), ("target_rot", tq, (K, J, 4))):
        if a.shape != lead + tail:
            raise ValueError(f"plant context {name}: expected shape {lead + tail}, got {a.shape}")
    R = np.concatenate([pr, root, tr], axis=-2, dtype=np.float64)
    Q = np.concatenate([pq, rot, tq], axis=-3, dtype=np.float64)
    return R.reshape((-1,) + R.shape[-2:]), Q.reshape((-1,) + Q.shape[-3:]), P, K


def plant(root, rot, offsets, parents, feet, context=None, floor=None, height_cm=HEIGHT_CM,
          speed_cm=SPEED_CM, blend=BLEND, pin="mean"):
    """Pin the planted feet of generated frames: returns ``(root, rot)``, new arrays of
    the input shapes and dtype.

    root ``(..., T, 3)``, rot ``(..., T, J, 4)``: world-space frames (root global,
    others local); offsets ``(J, 3)``, parents ``(J,)``: the skeleton; feet: the legs,
    from :func:`find_feet`, or their :class:`FootRig` from :func:`prepare` (cache it:
    it saves the set-up; None: nothing to do). context: ``(past_root (..., P, 3),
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
    ankle is brought to its pin by :func:`leg_ik`, changing the hip's and knee's
    local rotations, and the ankle's so that the foot keeps its global orientation;
    the root, the other joints and the frames without a displacement are untouched.
    """
    root, rot = np.asarray(root), np.asarray(rot)
    J = len(parents)
    if rot.ndim < 3 or rot.shape[-2:] != (J, 4) or root.shape != rot.shape[:-2] + (3,):
        raise ValueError(f"plant: expected root (..., T, 3) and rot (..., T, {J}, 4), got {root.shape} and {rot.shape}")
    if pin not in ("mean", "start"):
        raise ValueError(f"plant pin: expected 'mean' or 'start', got {pin!r}")
    out_root, out_rot = root.copy(), rot.copy()
    if feet is None or rot.size == 0:
        return out_root, out_rot
    rig = prepare(offsets, parents, feet)
    if rig.num_joints != J:
        raise ValueError(f"plant: the FootRig is of {rig.num_joints} joints, rot has {J}")
    lead, T = rot.shape[:-3], rot.shape[-3]
    R, Q, P, K = _context(root, rot, context, J)
    B, F = Q.shape[:2]
    g, pos, norm2 = _leg_fk(rig, R, Q[:, :, rig.chain])
    S = len(rig.chain)
    foot = pos[..., -2:, :]  # (B, F, S, 2, 3): ankle, toe
    if floor is None:
        floor = foot[..., 1].min(axis=1)
    else:
        floor = np.broadcast_to(np.asarray(floor, np.float64), lead + (S, 2)).reshape(B, S, 2)
    # The inner frames: the last past frame, the transition, the first target frame.
    lo, hi = max(P - 1, 0), P + T + (1 if K else 0)
    d = _pins(foot[:, lo:hi], floor, height_cm, speed_cm, blend, P > 0, K > 0, None, pin) if hi - lo > 1 else None
    if d is None:
        return out_root, out_rot
    d = d[:, P - lo:P - lo + T]  # (B, T, S, 3)
    active = d.any(axis=-1)
    if not active.any():
        return out_root, out_rot
    # The leg IK on the transition's frames, every leg and frame at once.
    sl = slice(P, P + T)
    abc = pos[:, sl, :, -4:-1]  # (B, T, S, 3, 3): hip, knee, ankle
    u = np.empty((B, T, S, 4, 3))
    np.subtract(abc[..., 1:, :], abc[..., :-1, :], out=u[..., :2, :])
    np.subtract(abc[..., 2, :], abc[..., 0, :], out=u[..., 2, :])
    np.add(u[..., 2, :], d, out=u[..., 3, :])
    q = Q[:, sl][:, :, rig.chain[:, -3:]]  # (B, T, S, 3, 4): hip, knee, ankle
    local = q / np.sqrt(norm2[:, sl, :, -3:, None])
    forward = g[:, sl, :, 0, :, 2]  # the root's z axis
    new = _leg_ik(local.reshape(-1, 3, 4), g[:, sl, :, -3:-1].reshape(-1, 2, 3, 3), u.reshape(-1, 4, 3),
                  forward.reshape(-1, 3)).reshape(q.shape)
    new = np.where(active[..., None, None], new, q)
    out_rot.reshape((-1,) + rot.shape[-3:])[:, :, rig.chain[:, -3:]] = new
    return out_root, out_rot
