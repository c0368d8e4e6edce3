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

A caller that plants many transitions of one rig computes the rig's constants once::

    rig = feet.prepare(offsets, parents, feet.find_feet(names, parents))  # a FootRig, or None
    root, rot = feet.plant(root, rot, offsets, parents, rig, context=(past_root, past_rot,
                                                                      target_root, target_rot))

``plant`` runs the legs' forward kinematics only (from the root, both legs stacked),
labels the contacts of both feet in one pass, finds the contact runs with running
maxima and minima of frame indices, and solves the IK of every leg and frame that
moves in one set of array operations; with no foot planted it stops after the
contacts. tests/feet_reference.py keeps the previous implementation, which gives
the same frames two to three times as slowly (benchmarks/feet_plant.py --reference).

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


# ----------------------------------------------------------------------------- small kernels
# At batch 1 the cost of :func:`plant` is the number of NumPy calls; at batch 64 it is
# NumPy's overhead on tiny trailing axes and its large temporaries. So the kernels below work on arrays
# whose components come first (``(3, ...)`` vectors, ``(3, 3, ...)`` matrices, ``(4, ...)``
# quaternions (w, x, y, z)) and whose long item axes come last, in few calls each.

# Rotation matrix (row-major) and squared norm of a quaternion from its products q_i q_j.
_QI, _QJ = np.array([[0, 1, 2, 3, 0, 0, 0, 1, 1, 2], [0, 1, 2, 3, 1, 2, 3, 2, 3, 3]])
_QQ = np.zeros((10, 10))  # (entry, product)
for _row, _terms in enumerate([{0: 1, 1: 1, 2: -1, 3: -1}, {7: 2, 6: -2}, {8: 2, 5: 2},
                               {7: 2, 6: 2}, {0: 1, 1: -1, 2: 1, 3: -1}, {9: 2, 4: -2},
                               {8: 2, 5: -2}, {9: 2, 4: 2}, {0: 1, 1: -1, 2: -1, 3: 1}, {0: 1, 1: 1, 2: 1, 3: 1}]):
    for _p, _v in _terms.items():
        _QQ[_row, _p] = _v
# Hamilton product: (a * b)_k = sum_i a_i (_QMUL[i, k] @ b), each _QMUL[i, k] a signed pick.
_QMUL = np.zeros((4, 4, 4))
for _i, (_perm, _sign) in enumerate(zip([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]],
                                        [[1, 1, 1, 1], [-1, 1, -1, 1], [-1, 1, 1, -1], [-1, -1, 1, 1]])):
    _QMUL[_i, range(4), _perm] = _sign
_QMUL = _QMUL.reshape(16, 4)
_EYE = np.eye(3)


def _matrices(q):
    """Rotation matrices ``(3, 3, ...)`` of quaternions ``q (4, ...)`` of any nonzero
    norm (those of ``q / |q|``), and the squared norms ``(...)``."""
    products = q[_QI] * q[_QJ]
    r = (_QQ @ products.reshape(10, -1)).reshape(products.shape)
    return (r[:9] / r[9]).reshape((3, 3) + q.shape[1:]), r[9]


def _mul(a, b, out=None):
    """Matrix products ``(3, 3, ...)`` of matrices ``(3, 3, ...)`` (broadcasting)."""
    return (a[:, :, None] * b[None]).sum(axis=1, out=out)


def _apply(m, v):
    """Matrices ``(3, 3, ...)`` times vectors ``(3, ...)``."""
    return (m * v[None]).sum(axis=1)


def _qmul(a, b, out=None):
    """Hamilton products ``(4, ...)`` of quaternions ``(4, ...)`` (same shapes)."""
    signed = (_QMUL @ b.reshape(4, -1)).reshape((4, 4) + b.shape[1:])
    return (a[:, None] * signed).sum(axis=0, out=out)


_NEXT, _LAST = np.array([1, 2, 0]), np.array([2, 0, 1])  # (index arrays: faster than lists)


def _cross(a, b):
    """Cross products ``(3, ...)`` of vectors ``(3, ...)`` (broadcasting)."""
    return a[_NEXT] * b[_LAST] - a[_LAST] * b[_NEXT]


def _norm(v):
    return np.sqrt((v * v).sum(axis=0))


# ----------------------------------------------------------------------------- two-bone IK

# Of the dot products (lab^2, lcb^2, lac^2, lat^2, ac.ab, ab.bc, ac.at): the numerators of
# the cosines of (ac_ab_0, ba_bc_0, ac_ab_1, ba_bc_1, swing), halved where the
# denominator has a 2, less the lat^2 terms (_LAT2).
_DOTS = np.array([[0, 1, 2, 3, 2, 0, 2], [0, 1, 2, 3, 0, 1, 3]])  # (ab, bc, ac, at) pairs
_COS = np.array([[0, 0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 0, -1, 0], [0.5, -0.5, 0, 0, 0, 0, 0],
                 [0.5, 0.5, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 1]])
_LAT2 = np.array([0.0, 0.0, 0.5, -0.5, 0.0])[:, None]
# The denominators: products of (lab, lcb, lac, lat0, lat), clamped away from 0.
_DEN = np.array([[2, 0, 0, 0, 2], [0, 1, 4, 1, 3]])
_FRAME = np.array([2, 1, 3, 0, 2])  # of (n_hip, m_hip, n_knee, m_knee): the five rotations' axes
# The dot products and the cross products ac x ab (bend axis), ac x at (swing axis) of
# the leg's vectors u = (ab, bc, ac, at) (flat (12, n)) as _PRODUCTS[2] @ ((_PRODUCTS[0] @ u)
# * (_PRODUCTS[1] @ u)): rows (7 dots, then the axes (3, 2) components first).
_TERMS = [(3 * p + i, 3 * q + i, row, 1.0) for row, (p, q) in enumerate(_DOTS.T) for i in range(3)] + [
    (6 + i, 3 * v + j, 7 + 2 * (t % 3) + axis, 1.0 if t < 3 else -1.0) for axis, v in enumerate((0, 3))
    for t, (i, j) in enumerate([(1, 2), (2, 0), (0, 1), (2, 1), (0, 2), (1, 0)])]
_PRODUCTS = np.zeros((3, len(_TERMS), 13))
for _t, (_i, _j, _row, _sign) in enumerate(_TERMS):
    _PRODUCTS[0, _t, _i] = _PRODUCTS[1, _t, _j] = 1.0
    _PRODUCTS[2, _t, _row] = _sign
_PICK_A, _PICK_B, _SUM = _PRODUCTS[0, :, :12], _PRODUCTS[1, :, :12], _PRODUCTS[2].T.copy()
# The rotations' angles (-(hip bend + knee bend), swing, -swing, hip bend, knee bend) from
# the five angles (ac_ab_0, ba_bc_0, ac_ab_1, ba_bc_1, swing).
_ANGLES = np.array([[1, 1, -1, -1, 0], [0, 0, 0, 0, 1], [0, 0, 0, 0, -1], [-1, 0, 1, 0, 0], [0, -1, 0, 1, 0]], float)


def _bend_axis(ac, ab, n, forward):
    """The knee's bend axes ``(3, n)`` where the leg hip->knee ``ab``, hip->ankle ``ac``
    ``(3, n)`` is straight (their cross product ``n`` vanishes): across ``forward``
    ``(3, n)`` (the character's facing), then any axis across the leg."""
    scale = _norm(ac) * _norm(ab)
    for other in (forward, np.array([1.0, 0.0, 0.0])[:, None], np.array([0.0, 0.0, 1.0])[:, None]):
        bad = _norm(n) <= 1e-4 * scale
        if not bad.any():
            break
        n = np.where(bad, _cross(ac, other), n)
    return n


def _two_bone(u, forward, eps=1e-4):
    """The two-bone IK of the legs ``u (4, 3, n)``: hip->knee, knee->ankle, hip->ankle and
    hip->target vectors. Returns the rotations' angles ``(5, n)`` (-(hip bend + knee bend),
    swing, -swing, hip bend, knee bend) and the unit bend and swing axes ``(3, 2, n)``
    (see :func:`two_bone_ik`); ``forward () -> (3, n)`` is called where a leg is straight."""
    flat = u.reshape(12, -1)
    products = _SUM @ ((_PICK_A @ flat) * (_PICK_B @ flat))
    dots, axes = products[:7], products[7:].reshape(3, 2, -1)  # axes: ac x ab (bend), ac x at (swing)
    lengths = np.sqrt(dots[:4])  # lab, lcb, lac, lat0
    lab, lcb, lat0 = lengths[0], lengths[1], lengths[3]
    lo = np.abs(lab - lcb) + eps
    lat = np.minimum(np.maximum(lat0, lo), np.maximum(lab + lcb - eps, lo))
    den = np.concatenate([np.maximum(lengths, 1e-12), lat[None]])  # lab_, lcb_, lac_, lat0_, lat
    cos = (_COS @ dots + _LAT2 * (lat * lat)) / (den[_DEN[0]] * den[_DEN[1]])
    angles = np.arccos(np.minimum(np.maximum(cos, -1.0), 1.0))
    angles[4] *= lat0 > eps
    norms = _norm(axes)
    if (norms[0] <= 1e-4 * lengths[2] * lab).any():
        axes[:, 0] = _bend_axis(u[2], u[0], axes[:, 0], forward())
        norms[0] = _norm(axes[:, 0])
    axes /= np.maximum(norms, 1e-300)
    swing_ok = norms[1] > 1e-9 * den[2] * den[3]
    if not swing_ok.all():  # parallel (no swing) or opposite (swing pi about the bend axis)
        axes[:, 1] = np.where(swing_ok, axes[:, 1], axes[:, 0])
    return _ANGLES @ angles, axes


def _leg_ik(local, globals_, u, forward):
    """:func:`leg_ik` of ``n`` legs: local ``(4, 3, n)`` unit quaternions, globals_
    ``(2, 3, 3, n)``, u ``(4, 3, n)`` (as :func:`_two_bone`): ``(4, 3, n)``."""
    angles, axes = _two_bone(u, forward)
    # The axes in the hip's and the knee's frames: (n_knee, m_hip, m_knee, n_hip, n_knee).
    frame = (globals_[:, None] * np.swapaxes(axes, 0, 1)[None, :, :, None]).sum(axis=2)  # (joint, axis, 3, n)
    frame = frame.reshape(4, 3, -1)[_FRAME]
    half = 0.5 * angles
    r = np.empty((4,) + half.shape)
    np.cos(half, out=r[0])
    np.multiply(np.sin(half), np.swapaxes(frame, 0, 1), out=r[1:])
    # hip * swing * bend; knee * bend; the ankle undoes the knee's new global change:
    # (hip, knee, -(bend + bend) * -swing) times (swing * bend, knee bend, ankle).
    z = np.empty((4, 6) + half.shape[1:])
    z[:, :2] = local[:, :2]
    _qmul(r[:, 0:2], r[:, 2:4], out=z[:, 2:4])
    z[:, 4] = r[:, 4]
    z[:, 5] = local[:, 2]
    new = _qmul(z[:, :3], z[:, 3:])
    return new * np.copysign(1.0, (new * local).sum(axis=0))


def _soa(x, tail):
    """``x (..., *tail)`` as ``(*tail, n)``: components first, one item axis."""
    x = np.asarray(x, np.float64)
    flat = x.reshape((-1,) + tail)
    return np.moveaxis(flat, 0, -1)


def _leg_vectors(a, b, c, target):
    """``(4, 3, n)``: hip->knee, knee->ankle, hip->ankle, hip->target of ``(3, n)`` points."""
    u = np.empty((4,) + a.shape)
    np.subtract(b, a, out=u[0])
    np.subtract(c, b, out=u[1])
    np.subtract(c, a, out=u[2])
    np.subtract(target, a, out=u[3])
    return u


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
    shape = np.broadcast_shapes(*(np.shape(x) for x in (a, b, c, target, forward)))[:-1]
    a, b, c, target, forward = (_soa(np.broadcast_to(x, shape + (3,)), (3,)) for x in (a, b, c, target, forward))
    angles, axes = _two_bone(_leg_vectors(a, b, c, target), lambda: forward, eps)
    angles, axes = np.moveaxis(angles, 0, -1).reshape(shape + (5,)), axes.transpose(2, 1, 0).reshape(shape + (2, 3))
    return angles[..., 3], angles[..., 4], angles[..., 1], axes[..., 0, :], axes[..., 1, :]


def leg_ik(local, globals_, a, b, c, target, forward=np.array([0.0, 0.0, 1.0])):
    """New local rotations ``(..., 3, 4)`` of a leg's hip, knee and ankle that bring the
    ankle to ``target`` (:func:`two_bone_ik`) and keep the foot's global orientation.

    local ``(..., 3, 4)``: the hip's, knee's and ankle's unit local quaternions;
    globals_ ``(..., 2, 3, 3)``: the hip's and knee's global rotation matrices;
    a, b, c, target ``(..., 3)``: hip, knee, ankle and target positions. The hip's
    parent and the joints below the ankle keep their rotations; each result is
    signed nearest its input.
    """
    shape = np.broadcast_shapes(np.shape(local)[:-2], np.shape(globals_)[:-3],
                                *(np.shape(x)[:-1] for x in (a, b, c, target, forward)))

    def soa(x, tail):
        return _soa(np.broadcast_to(x, shape + tail), tail)

    a, b, c, target, forward = (soa(x, (3,)) for x in (a, b, c, target, forward))
    local = np.swapaxes(soa(local, (3, 4)), 0, 1)  # (4, 3, n)
    new = _leg_ik(local, soa(globals_, (2, 3, 3)), _leg_vectors(a, b, c, target), lambda: forward)
    return np.moveaxis(new, -1, 0).swapaxes(1, 2).reshape(shape + (3, 4))


# ----------------------------------------------------------------------------- pinning


@functools.lru_cache(maxsize=64)
def _frame_index(N):
    """``(N,)`` frame indices and ``(N,)`` fractions ``k / max(N - 1, 1)``."""
    k = np.arange(N)
    return k, k / max(N - 1, 1)


@functools.lru_cache(maxsize=64)
def _row_base(shape, N):
    """``shape + (1,)``: the flat index of frame 0 of each sequence in an array of
    ``shape + (N + 2,)`` rows, whose first and last entry per row are padding."""
    base = np.arange(int(np.prod(shape))).reshape(shape + (1,)) * (N + 2) + 1
    base.flags.writeable = False
    return base


def _runs(pad):
    """Of contact frames ``pad (..., N + 2)`` (padded with a frame out of contact at both
    ends), per frame: the start of the run it is in or of the last before (-1: none), the
    end of the last run before (-1), the start of the next run (N: none) and the end of
    the run it is in or of the next (N)."""
    N = pad.shape[-1] - 2
    k, _ = _frame_index(N)
    c = pad[..., 1:-1]
    flags = np.empty((2,) + c.shape, bool)  # run starts, run ends
    np.greater(c, pad[..., :-2], out=flags[0])
    np.greater(c, pad[..., 2:], out=flags[1])
    start, prev_end = np.maximum.accumulate(np.where(flags, k, -1), axis=-1)
    next_start, end = np.minimum.accumulate(np.where(flags, k, N)[..., ::-1], axis=-1)[..., ::-1]
    return start, prev_end, next_start, end


def _pins(foot, floor, height_cm, speed_cm, blend, fixed_start, fixed_end, toes, pin):
    """:func:`pin_offsets` with components first and frames last: foot ``(2, 3, S, B, N)``
    (ankle, toe), floor ``(2, S, B)``, toes ``(S,)`` or None: ``(3, S, B, N)``, or None
    when no foot is planted anywhere."""
    N = foot.shape[-1]
    low = foot[:, 1] < (floor + height_cm)[..., None]  # (2, S, B, N)
    step = foot[..., 1:] - foot[..., :-1]
    planted = low[..., 1:] & low[..., :-1] & (np.hypot(step[:, 0], step[:, 2]) < speed_cm)
    if toes is not None:
        planted[1] &= toes[:, None, None]
    if not planted.any():
        return None
    # The anchor's horizontal motion over planted steps (the ankle's, else the toe's), summed.
    moved = np.where(planted[0], step[0], np.where(planted[1], step[1], 0.0))  # (3, S, B, N - 1)
    moved[1] = 0.0
    total = np.zeros(moved.shape[:-1] + (N,))
    np.cumsum(moved, axis=-1, out=total[..., 1:])
    # Contact frames, padded with a frame out of contact at both ends; run starts and ends.
    pad = np.zeros(planted.shape[1:-1] + (N + 2,), bool)
    contact = planted[0] | planted[1]
    pad[..., 1:N] = contact
    pad[..., 2:N + 1] |= contact
    c = pad[..., 1:-1]
    start, prev_end, next_start, end = _runs(pad)
    # Per-frame values gathered from rows (3, S, B, N + 2) padded with zeros.
    rows = np.zeros(total.shape[:-1] + (N + 2,))
    flat = rows.reshape(3, -1)
    base = _row_base(c.shape[:-1], N)
    if pin == "mean":  # a free run pinned at the anchor's mean position over the run
        np.cumsum(np.where(c, total, 0.0), axis=-1, out=rows[..., 1:-1])
        anchor = (flat[:, end + base] - flat[:, start + (base - 1)]) / (end - start + 1)
    else:  # where it touched down
        rows[..., 1:-1] = total
        anchor = flat[:, start + base]
    if fixed_start or fixed_end:
        # Runs reaching a fixed end are pinned where that frame has the foot (total is 0
        # at frame 0); one reaching both moves as the context does, evenly over the run.
        _, frac = _frame_index(N)
        reach = end == N - 1 if fixed_end else False
        held = start == 0 if fixed_start else False
        weight = np.where(reach, np.where(held, frac, 1.0), 0.0)
        anchor = np.where(reach | held, total[..., -1:] * weight, anchor)
    in_run = anchor - total
    # Outside runs: the neighbouring runs' end and start displacements fade out and in,
    # over blend + 1 frames or the room there is (a fixed end counts as a run).
    rows[..., 1:-1] = in_run
    k, _ = _frame_index(N)
    room = next_start - prev_end
    if fixed_end:
        room -= next_start == N
    if fixed_start:
        room -= prev_end < 0
    length = np.maximum(np.minimum(room, blend + 1), 1)
    fade_out = np.maximum(length - (k - prev_end), 0) / length
    fade_in = np.maximum(length - (next_start - k), 0) / length
    out = flat[:, prev_end + base] * fade_out + flat[:, next_start + base] * fade_in
    return np.where(c, in_run, out)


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
    f = f.reshape((-1, N, S, 2, 3)).transpose(3, 4, 2, 0, 1)  # (2, 3, S, B, N)
    if floor is None:
        floor = f[:, 1].min(axis=-1)
    else:
        floor = np.broadcast_to(np.asarray(floor, np.float64), lead + (S, 2)).reshape(-1, S, 2).transpose(2, 1, 0)
    if toes is not None:
        toes = np.asarray(toes, bool)
    d = _pins(f, floor, height_cm, speed_cm, blend, fixed_start, fixed_end, toes, pin) if N > 1 else None
    return np.zeros(lead + (N, S, 3)) if d is None else d.transpose(2, 3, 1, 0).reshape(lead + (N, S, 3))


# ----------------------------------------------------------------------------- the clean-up


class FootRig(NamedTuple):
    """What :func:`plant` needs of a skeleton, from :func:`prepare` (compute it once).

    The legs' ancestors shared by both (the trunk: the root, ...) and each leg's own
    chain down to the ankle, padded at its top with identity joints to a common length
    ``L``; the last three levels are the hip, the knee and the ankle."""

    feet: Feet
    num_joints: int
    joints: np.ndarray  # (U + L * S,): the trunk's U joints, then level by level the legs' chains
    trunk_offsets: np.ndarray  # (U - 1, 3, 1, 1): the offsets of the trunk's joints below the root
    leg_offsets: np.ndarray  # (L + 1, 3, S, 1, 1): per level the legs' joints' offsets, then the toes' (0: none)
    pad: object  # (L, S, 1, 1) bool where a chain is padded, or None


def _ancestors(parents, j):
    chain = [j]
    while parents[chain[-1]] >= 0:
        chain.append(parents[chain[-1]])
    return chain[::-1]


def prepare(offsets, parents, feet):
    """The :class:`FootRig` of the skeleton ``offsets (J, 3)``, ``parents (J,)`` and its
    legs ``feet`` (:func:`find_feet`); None when ``feet`` is None. Pass it to
    :func:`plant` as ``feet`` to skip this set-up on every call."""
    if feet is None or isinstance(feet, FootRig):
        return feet
    offsets = np.asarray(offsets, np.float64)
    parents = [int(p) for p in np.asarray(parents).reshape(-1)]
    if offsets.shape != (len(parents), 3):
        raise ValueError(f"prepare: expected offsets ({len(parents)}, 3) for {len(parents)} parents, "
                         f"got {offsets.shape}")
    chains = []
    for leg in feet:
        if not all(-1 <= j < len(parents) for j in leg):
            raise ValueError(f"prepare: leg {leg} has joints outside 0..{len(parents) - 1}")
        chain = _ancestors(parents, leg.ankle)
        if len(chain) < 4 or chain[-3:] != [leg.hip, leg.knee, leg.ankle]:
            raise ValueError(f"prepare: leg {leg} is not a hip -> knee -> ankle chain below the root")
        chains.append(chain)
    U = 0
    while all(len(c) > U + 3 and c[U] == chains[0][U] for c in chains):
        U += 1
    trunk, legs = chains[0][:U], [c[U:] for c in chains]
    L = max(map(len, legs))
    pad = np.array([[i < L - len(c) for c in legs] for i in range(L)])  # (L, S)
    levels, steps = [], []  # per level the legs' joints (the root where padded) and offsets
    for i in range(L):
        levels += [trunk[0] if pad[i, s] else c[i - (L - len(c))] for s, c in enumerate(legs)]
        steps.append([np.zeros(3) if pad[i, s] else offsets[levels[-len(legs) + s]] for s in range(len(legs))])
    steps.append([offsets[leg.toe] if leg.toe >= 0 else np.zeros(3) for leg in feet])
    return FootRig(Feet(*feet), len(parents), np.array(trunk + levels), offsets[trunk[1:]].reshape(-1, 3, 1, 1),
                   np.swapaxes(np.array(steps), 1, 2)[..., None, None].copy(),
                   pad[:, :, None, None] if pad.any() else None)


def _leg_fk(rig, root, q):
    """Forward kinematics of the legs from root positions ``root (3, B, F)`` and the
    rig's joints' quaternions ``q (4, U + L * S, B, F)``: the hip's and the knee's
    global matrices ``(2, 3, 3, S, B, F)``, the positions ``(4, 3, S, B, F)`` of hip,
    knee, ankle and toe, the root's global matrices ``(3, 3, B, F)`` and the squared
    norms ``(U + L * S, B, F)`` of ``q``."""
    m, norm2 = _matrices(q)
    U, L, S = len(rig.trunk_offsets) + 1, len(rig.leg_offsets) - 1, rig.leg_offsets.shape[2]
    g, pos = m[:, :, 0], root
    for i in range(1, U):  # down the trunk
        pos = pos + _apply(g, rig.trunk_offsets[i - 1])
        g = _mul(g, m[:, :, i])
    g, pos = g[:, :, None], pos[:, None]  # both legs, level by level
    legs = m[:, :, U:].reshape((3, 3, L, S) + q.shape[2:])
    if rig.pad is not None:
        legs = np.where(rig.pad, _EYE[:, :, None, None, None, None], legs)
    globals_ = np.empty((2, 3, 3, S) + q.shape[2:])
    positions = np.empty((4, 3, S) + q.shape[2:])
    for i in range(L):
        at = i - (L - 3)  # 0, 1, 2 at the hip, knee, ankle
        pos = np.add(pos, _apply(g, rig.leg_offsets[i]), out=positions[at] if at >= 0 else None)
        if i < L - 1:
            g = _mul(g, legs[:, :, i], out=globals_[at] if at >= 0 else None)
    # The toe: the ankle's rotation only turns its offset (no ankle matrix needed).
    np.add(pos, _apply(g, _apply(legs[:, :, L - 1], rig.leg_offsets[L])), out=positions[3])
    return globals_, positions, m[:, :, 0], norm2


def _window(root, rot, context, joints, J):
    """The whole window (past, transition, target frames), components first: root
    positions ``(3, B, F)``, the quaternions ``(4, len(joints), B, F)`` of ``joints``,
    and the numbers of past and target frames."""
    lead = rot.shape[:-3]
    if context is None:
        roots, rots, P, K = [root], [rot], 0, 0
    else:
        if len(context) != 4:
            raise ValueError(f"plant context: expected (past_root, past_rot, target_root, target_rot), "
                             f"got {len(context)} arrays")
        pr, pq, tr, tq = (np.asarray(a) for a in context)
        P, K = (pq.shape[-3] if pq.ndim >= 3 else 0), (tq.shape[-3] if tq.ndim >= 3 else 0)
        for name, a, tail in (("past_root", pr, (P, 3)), ("past_rot", pq, (P, J, 4)),
                              ("target_root", tr, (K, 3)), ("target_rot", tq, (K, J, 4))):
            if a.shape != lead + tail:
                raise ValueError(f"plant context {name}: expected shape {lead + tail}, got {a.shape}")
        roots, rots = [pr, root, tr], [pq, rot, tq]
    R = np.concatenate(roots, axis=-2, dtype=np.float64)
    q = np.concatenate([r[..., joints, :] for r in rots], axis=-3, dtype=np.float64)
    R, q = R.reshape((-1,) + R.shape[-2:]), q.reshape((-1,) + q.shape[-3:])
    return R.transpose(2, 0, 1), np.ascontiguousarray(q.transpose(3, 2, 0, 1)), P, K


def plant(root, rot, offsets, parents, feet, context=None, floor=None, height_cm=HEIGHT_CM,
          speed_cm=SPEED_CM, blend=BLEND, pin="mean"):
    """Pin the planted feet of generated frames: returns ``(root, rot)``, new arrays of
    the input shapes and dtype.

    root ``(..., T, 3)``, rot ``(..., T, J, 4)``: world-space frames (root global,
    others local; nonzero quaternions of any scale); offsets ``(J, 3)``, parents ``(J,)``: the skeleton; feet: the legs,
    from :func:`find_feet`, or their :class:`FootRig` from :func:`prepare` of the same
    offsets and parents (cache it: it saves the set-up; None: nothing to do). context: ``(past_root (..., P, 3),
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
    R, q, P, K = _window(root, rot, context, rig.joints, J)
    if not np.abs(q).max() < 1e150:  # quaternions of any scale: keep their squares finite
        q /= np.abs(q).max(axis=0)
    B, F = q.shape[2:]
    globals_, positions, root_matrix, norm2 = _leg_fk(rig, R, q)
    S = positions.shape[2]
    foot = positions[2:]  # (2, 3, S, B, F): ankle, toe
    if floor is None:
        floor = foot[:, 1].min(axis=-1)
    else:
        floor = np.broadcast_to(np.asarray(floor, np.float64), lead + (S, 2)).reshape(B, S, 2).transpose(2, 1, 0)
    # The inner frames: the last past frame, the transition, the first target frame.
    lo, hi = max(P - 1, 0), P + T + (1 if K else 0)
    d = _pins(foot[..., lo:hi], floor, height_cm, speed_cm, blend, P > 0, K > 0, None, pin) if hi - lo > 1 else None
    if d is None:
        return out_root, out_rot
    # The displacements of the transition's frames, (3, S, B, F) as the legs.
    n = S * B * F
    shift = np.zeros((3, S, B, F))
    shift[..., P:P + T] = d[..., P - lo:P - lo + T]
    moved = np.flatnonzero(shift.any(axis=0))  # the (leg, sequence, frame) items to move
    if not len(moved):
        return out_root, out_rot
    # The leg IK of those, all at once.
    legs = q[:, -3 * S:].reshape(4, 3, n)  # hip, knee, ankle
    local = legs[..., moved] / np.sqrt(norm2[-3 * S:].reshape(3, n)[:, moved])
    a, b, c = positions[:3].reshape(3, 3, n)[..., moved]
    u = _leg_vectors(a, b, c, c + shift.reshape(3, n)[:, moved])
    new = legs.copy()
    new[..., moved] = _leg_ik(local, globals_.reshape(2, 3, 3, n)[..., moved], u,
                              lambda: np.broadcast_to(root_matrix[:, 2, None], (3, S, B, F)).reshape(3, n)[:, moved])
    new = new.reshape(4, 3 * S, B, F)[..., P:P + T]
    out_rot.reshape((B, T, J, 4))[:, :, rig.joints[-3 * S:]] = new.transpose(2, 3, 1, 0)
    return out_root, out_rot
