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

``plant`` works on the legs' chains from the root only: their global rotations as unit
quaternions (Hamilton products down the chains, both legs stacked) and the joints'
positions from those rotations; it labels the contacts of both feet in one pass, finds
the contact runs with running maxima of frame indices, and solves the IK of only the
(leg, sequence, frame) items that move, in one set of array operations, its turns
composed in world space (no joint frames needed); with no foot planted it stops after
the contacts. At batch 1 its cost is the number and kind of NumPy calls, so the arrays
keep the items on one long contiguous last axis and constant matrices mix their
components; at large batches its arrays would outgrow the cache, so it works on chunks
of at most :data:`CHUNK_FRAMES` window frames. tests/feet_reference.py keeps an earlier implementation, which gives the
same frames (to rounding) about three times as slowly (benchmarks/feet_plant.py
--reference).

Frames are ``root (..., F, 3)`` root positions (cm, Y up) and ``rot (..., F, J, 4)``
quaternions (w, x, y, z), the root's global and the others local to their parent,
on the skeleton ``offsets (J, 3)``, ``parents (J,)``, as
:func:`qtg_runtime.space.global_positions` takes them. Every function broadcasts
over leading (batch) dimensions.
"""

import functools
import math
import re
from typing import NamedTuple

import numpy as np

from . import metrics, skeleton, validate

HEIGHT_CM = metrics.CONTACT_HEIGHT_CM  # a foot joint below floor + this is low
# ... and one slower than this (cm per frame, horizontal) is planted, by transition length
# (frames, cm per frame; linear in between, constant beyond the ends: contact_speed). Chosen
# on the val split with the shipped model (benchmarks/feet_sweep.py,
# benchmarks/results/2026-12-18-feet-sweep-ac024951.txt): at 10, 30 and 60 frames, the smallest
# of 4-8 whose foot skate is at most the truth's (the MPJPE raised by at most 2.1% on val, at 10
# frames). Generated feet that should rest creep at 2-7 cm/frame (more in long transitions, where
# the gate leaves more of interpolation's sliding), where the truth's rest below 1.
SPEED_BY_LENGTH = ((10, 4.0), (30, 4.0), (60, 6.0))
BLEND = 3  # frames over which a correction fades in and out around a contact
EPS = 1e-6
# plant works on at most this many window frames (sequences x frames) at once: at batch 64
# and above its arrays outgrow the cache and each frame costs about twice as much
# (benchmarks/feet_plant.py --batch; benchmarks/README.md).
CHUNK_FRAMES = 1024


@functools.lru_cache(maxsize=None)
def contact_speed(length):
    """The contact speed threshold (cm per frame) of a transition of ``length`` frames:
    :data:`SPEED_BY_LENGTH`, linear in between, constant beyond its ends (cached: the
    table is a constant; to plant with another threshold, pass :func:`plant` a ``speed_cm``)."""
    lengths, speeds = zip(*SPEED_BY_LENGTH)
    return float(np.interp(length, lengths, speeds))


SPEED_CM = contact_speed(30)  # the default of the functions that see frames, not a transition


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

    names ``(J,)`` joint names, parents ``(J,)`` parent indices (parents first:
    :func:`qtg_runtime.skeleton.check_parents`, else a ``ValueError``). The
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
    parents = skeleton.check_parents(parents, "find_feet").tolist()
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
# At batch 1 the cost of :func:`plant` is the number of NumPy calls, and of those with
# many short inner loops (broadcasting over several small axes); at batch 64 it is the
# arithmetic. So the kernels below work on arrays whose components come first (``(3, ...)``
# vectors, ``(4, ...)`` quaternions (w, x, y, z)) and whose items (legs, sequences, frames)
# make one long last axis, and they mix components with constant matrices (one ``@``
# does many sums of products); sums over a component axis are ``np.add.reduce``
# (``ndarray.sum`` adds a Python layer).

# Rotation matrix (row-major) and squared norm of a quaternion from its 16 products q_i q_j
# (those with i < j weighted by 2, those with i > j unused).
_QQ = np.zeros((10, 4, 4))  # (entry, i, j)
for _row, _terms in enumerate([{(0, 0): 1, (1, 1): 1, (2, 2): -1, (3, 3): -1}, {(1, 2): 2, (0, 3): -2},
                               {(1, 3): 2, (0, 2): 2}, {(1, 2): 2, (0, 3): 2}, {(0, 0): 1, (1, 1): -1, (2, 2): 1, (3, 3): -1},
                               {(2, 3): 2, (0, 1): -2}, {(1, 3): 2, (0, 2): -2}, {(2, 3): 2, (0, 1): 2},
                               {(0, 0): 1, (1, 1): -1, (2, 2): -1, (3, 3): 1}, {(0, 0): 1, (1, 1): 1, (2, 2): 1, (3, 3): 1}]):
    for (_i, _j), _v in _terms.items():
        _QQ[_row, _i, _j] = _v
_QQ = _QQ.reshape(10, 16)
# Hamilton product: (a * b)_k = sum_ij _HAM[k, 4 i + j] a_i b_j; _HAM_CONJ: conj(a) * b.
_HAM = np.zeros((4, 4, 4))  # (k, i, j)
for _i, (_perm, _sign) in enumerate(zip([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]],
                                        [[1, 1, 1, 1], [-1, 1, -1, 1], [-1, 1, 1, -1], [-1, -1, 1, 1]])):
    _HAM[range(4), _i, _perm] = _sign
_HAM_CONJ = (_HAM * np.array([1.0, -1.0, -1.0, -1.0])[:, None]).reshape(4, 16)
_HAM = _HAM.reshape(4, 16)
_sum, _minimum, _dot = np.add.reduce, np.minimum.reduce, np.dot


def _products(q):
    """The products ``(16, ...)`` of quaternions ``q (4, ...)``: ``[4 i + j] = q_i q_j``."""
    return (q[:, None] * q[None]).reshape((16,) + q.shape[1:])


def _hamilton(a, b, table=_HAM, out=None):
    """Hamilton products ``(4, n)`` of quaternions ``a, b (4, n)`` (``table=_HAM_CONJ``:
    ``conj(a) * b``), into ``out`` if given."""
    return _dot(table, (a[:, None] * b[None]).reshape(16, -1), out=out)


_NEXT, _LAST = np.array([1, 2, 0]), np.array([2, 0, 1])  # (index arrays: faster than lists)


def _cross(a, b):
    """Cross products ``(3, ...)`` of vectors ``(3, ...)`` (broadcasting)."""
    return a[_NEXT] * b[_LAST] - a[_LAST] * b[_NEXT]


def _norm(v):
    return np.sqrt(_sum(v * v, axis=0))


# ----------------------------------------------------------------------------- two-bone IK

# The leg hip a -> knee b -> ankle c and its target t. Five angles, in this order:
# (ac_ab_0, swing, ba_bc_0, ac_ab_1, ba_bc_1): between hip->ankle and hip->knee now and
# after, between hip->ankle and hip->target, between knee->hip and knee->ankle now and after.
# Of the dot products (lab^2, lcb^2, lac^2, lat^2, ac.ab, ab.bc, ac.at) and lat^2 (the
# clamped target distance squared): the numerators of their cosines, halved where the
# denominator has a 2.
_DOTS = np.array([[0, 1, 2, 3, 2, 0, 2], [0, 1, 2, 3, 0, 1, 3]])  # (ab, bc, ac, at) pairs
_COS = np.array([[0, 0, 0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, -1, 0, 0],
                 [0.5, -0.5, 0, 0, 0, 0, 0, 0.5], [0.5, 0.5, 0, 0, 0, 0, 0, -0.5]])
# The denominators: products of (lab, lcb, lac, lat0, lat), clamped away from 0 (the
# first two, lac lab and lac lat0, also scale the tests for a straight leg and no swing).
_DEN = np.array([[2, 2, 0, 0, 0], [0, 3, 1, 4, 1]])
_STRAIGHT = np.array([1e-4, 1e-9])[:, None]  # |ac x ab| <= 1e-4 lac lab: straight; |ac x at| <= 1e-9 lac lat0: no swing
# The dot products and the cross products ac x ab (bend axis), ac x at (swing axis) of
# the leg's vectors u = (ab, bc, ac, at) (flat (12, n)) as _SUM @ (y[:_NT] * y[_NT:]),
# y = _PICK @ u: rows (7 dots, an empty row for lat^2, then the axes (3, 2) components
# first). The vectors are differences of the points (a, b, c, t), so _PICK takes those.
_TERMS = [(3 * p + i, 3 * q + i, row, 1.0) for row, (p, q) in enumerate(_DOTS.T) for i in range(3)] + [
    (6 + i, 3 * v + j, 8 + 2 * (t % 3) + axis, 1.0 if t < 3 else -1.0) for axis, v in enumerate((0, 3))
    for t, (i, j) in enumerate([(1, 2), (2, 0), (0, 1), (2, 1), (0, 2), (1, 0)])]
_NT = len(_TERMS)
_PRODUCTS = np.zeros((3, _NT, 14))
for _t, (_i, _j, _row, _sign) in enumerate(_TERMS):
    _PRODUCTS[0, _t, _i] = _PRODUCTS[1, _t, _j] = 1.0
    _PRODUCTS[2, _t, _row] = _sign
_VECTORS = np.kron(np.array([[-1, 1, 0, 0], [0, -1, 1, 0], [-1, 0, 1, 0], [-1, 0, 0, 1]]), np.eye(3))  # points -> u
_PICK = np.concatenate([_PRODUCTS[0, :, :12], _PRODUCTS[1, :, :12]]) @ _VECTORS
_SUM = _PRODUCTS[2].T.copy()
# The six turns of a leg's IK, half angles from the five angles (hip bend = ac_ab_1 -
# ac_ab_0, knee bend = ba_bc_1 - ba_bc_0) and the axis each turns about (0: the bend axis,
# 1: the swing axis): (swing, knee bend, -(hip bend + knee bend)) then (hip bend, none, -swing).
# The hip turns by swing * hip bend, the knee by knee bend, the ankle undoes the knee's turn.
_HALF = 0.5 * np.array([[0, 1, 0, 0, 0], [0, 0, -1, 0, 1], [1, 0, 1, -1, -1],
                        [-1, 0, 0, 1, 0], [0, 0, 0, 0, 0], [0, -1, 0, 0, 0]])
_TURN_AXES = np.array([1, 0, 0, 0, 0, 1])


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


def _two_bone(points, forward, eps=1e-4):
    """The two-bone IK of the legs ``points (4, 3, n)``: hip, knee, ankle and target
    positions. Returns the half angles ``(6, n)`` of the six turns (see :data:`_HALF`)
    and the unit bend and swing axes ``(3, 2, n)`` (see :func:`two_bone_ik`);
    ``forward () -> (3, n)`` is called where a leg is straight."""
    y = _dot(_PICK, points.reshape(12, -1))
    products = _dot(_SUM, y[:_NT] * y[_NT:])
    dots, axes = products[:8], products[8:].reshape(3, 2, -1)  # axes: ac x ab (bend), ac x at (swing)
    den = np.empty((5,) + dots.shape[1:])  # lab_, lcb_, lac_, lat0_ (clamped), lat
    lengths = np.sqrt(dots[:4])  # lab, lcb, lac, lat0
    lab, lcb, lat0 = lengths[0], lengths[1], lengths[3]
    lo = np.abs(lab - lcb) + eps
    lat = np.minimum(np.maximum(lat0, lo), np.maximum(lab + lcb - eps, lo), out=den[4])
    np.maximum(lengths, 1e-12, out=den[:4])
    np.multiply(lat, lat, out=dots[7])
    pairs = den[_DEN]
    scale = np.multiply(pairs[0], pairs[1], out=pairs[0])
    cos = _dot(_COS, dots) / scale
    angles = np.arccos(np.minimum(np.maximum(cos, -1.0), 1.0))
    angles[1] *= lat0 > eps
    norms = _norm(axes)  # (2, n)
    degenerate = norms <= _STRAIGHT * scale[:2]
    if degenerate.any():
        if degenerate[0].any():
            axes[:, 0] = _bend_axis(points[2] - points[0], points[1] - points[0], axes[:, 0], forward())
            norms[0] = _norm(axes[:, 0])
        axes /= np.maximum(norms, 1e-300)
        # parallel (no swing) or opposite (swing pi about the bend axis)
        axes[:, 1] = np.where(degenerate[1], axes[:, 0], axes[:, 1])
    else:
        axes /= np.maximum(norms, 1e-300)
    return _dot(_HALF, angles), axes


def _turns(half, axes):
    """Unit quaternions ``(4, 6, n)`` of the turns by half angles ``half (6, n)`` about
    unit axes ``axes (3, 6, n)``."""
    r = np.empty((4,) + half.shape)
    np.cos(half, out=r[0])
    np.multiply(np.sin(half), axes, out=r[1:])
    return r


def _leg_ik_chain(chain, local, points, forward):
    """New local rotations ``(4, 3, n)`` of ``n`` legs' hips, knees and ankles from their
    chains' global rotations ``chain (4, 4, n)`` (unit quaternions of the hip's parent, the
    hip, the knee and the ankle), their local ones ``local (4, 3, n)`` (which they sign
    nearest) and ``points (4, 3, n)`` (as :func:`_two_bone`). The turns are about axes in
    the world, so each joint's new local rotation is its parent's global one, inverted,
    times its turns, times its own global one: ``conj(parent) * turns * own``."""
    half, axes = _two_bone(points, forward)
    r = _turns(half, axes[:, _TURN_AXES])
    n = half.shape[-1]
    inner = _hamilton(chain[:, :3].reshape(4, -1), r[:, :3].reshape(4, -1), _HAM_CONJ)
    outer = _hamilton(r[:, 3:].reshape(4, -1), chain[:, 1:].reshape(4, -1))
    new = _hamilton(inner, outer).reshape(4, 3, n)
    return new * np.copysign(1.0, _sum(new * local, axis=0))


def _leg_ik(local, globals_, points, forward):
    """:func:`leg_ik` of ``n`` legs: local ``(4, 3, n)`` unit quaternions, globals_
    ``(2, 3, 3, n)``, points ``(4, 3, n)`` (as :func:`_two_bone`): ``(4, 3, n)``. The turns
    are about the axes in the hip's and the knee's frames (:func:`_leg_ik_chain` turns about
    those in the world)."""
    half, axes = _two_bone(points, forward)
    # The axes in the hip's and the knee's frames, (joint, axis, 3, n).
    frame = _sum(globals_[:, None] * np.swapaxes(axes, 0, 1)[None, :, :, None], axis=2)
    r = _turns(half, np.swapaxes(frame.reshape(4, 3, -1)[[1, 2, 2, 0, 0, 3]], 0, 1))  # (m, n) of the hip, then the knee's
    # (hip * swing, knee * knee bend, -(bend + bend) * -swing) times (hip bend, 1, ankle).
    n = half.shape[-1]
    left, right = np.empty((4, 3, n)), np.empty((4, 3, n))
    left[:, :2], left[:, 2] = local[:, :2], r[:, 2]
    right[:, :2], right[:, 2] = r[:, :2], r[:, 5]
    right = _hamilton(left.reshape(4, -1), right.reshape(4, -1))
    left[:, :2], left[:, 2] = r[:, 3:5], local[:, 2]
    new = _hamilton(right, left.reshape(4, -1)).reshape(4, 3, n)
    return new * np.copysign(1.0, _sum(new * local, axis=0))


def _soa(x, tail):
    """``x (..., *tail)`` as ``(*tail, n)``: components first, one item axis."""
    x = np.asarray(x, np.float64)
    flat = x.reshape((-1,) + tail)
    return np.moveaxis(flat, 0, -1)


def _points(a, b, c, target, shape):
    """Points ``(..., 3)`` broadcast to ``shape + (3,)``, as ``(4, 3, n)``."""
    return np.ascontiguousarray(_soa(np.stack([np.broadcast_to(x, shape + (3,)) for x in (a, b, c, target)], -2), (4, 3)))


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
    forward = _soa(np.broadcast_to(forward, shape + (3,)), (3,))
    half, axes = _two_bone(_points(a, b, c, target, shape), lambda: forward, eps)
    angles = 2.0 * np.moveaxis(half, 0, -1).reshape(shape + (6,))
    axes = axes.transpose(2, 1, 0).reshape(shape + (2, 3))
    return angles[..., 3], angles[..., 1], angles[..., 0], axes[..., 0, :], axes[..., 1, :]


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

    local = np.swapaxes(soa(local, (3, 4)), 0, 1)  # (4, 3, n)
    forward = soa(forward, (3,))
    new = _leg_ik(local, soa(globals_, (2, 3, 3)), _points(a, b, c, target, shape), lambda: forward)
    return np.moveaxis(new, -1, 0).swapaxes(1, 2).reshape(shape + (3, 4))


# ----------------------------------------------------------------------------- pinning


@functools.lru_cache(maxsize=64)
def _frame_index(N):
    """Read-only arrays of ``N`` frames: their indices ``k (N,)``, the same reversed, the
    fractions ``k / max(N - 1, 1)``, and ``(2, 1, 1, N)``: ``k + 1`` and ``1 - k``."""
    k = np.arange(N)
    arrays = k, k[::-1], k / max(N - 1, 1), np.stack([k + 1, 1 - k])[:, None, None]
    for a in arrays:
        a.flags.writeable = False
    return arrays


@functools.lru_cache(maxsize=64)
def _row_bounds(S, B, N):
    """``(2, 2, S, B, 1)``: in rows ``(2, S, B, N + 2)`` padded with an entry at both
    ends, the flat index of each row's frame 0, less 1 and plus 1 (read-only)."""
    start = np.arange(2 * S * B).reshape(2, S, B, 1) * (N + 2) + 1
    bounds = np.stack([start - 1, start + 1])
    bounds.flags.writeable = False
    return bounds


_SIGNS = np.array([-1, 1])[:, None, None, None]


def _runs(pad):
    """The contact runs of the frames ``pad (S, B, N + 2)`` (contact frames, padded with a
    frame out of contact at both ends): ``(2, S, B, N)``, per frame, in a run its first
    and its last frame; between runs the frame after the end of the run before (0: none)
    and the frame before the start of the run after (N - 1: none)."""
    N = pad.shape[-1] - 2
    k, back = _frame_index(N)[:2]
    change = pad[..., 1:] != pad[..., :-1]  # (S, B, N + 1): [k]: frame k differs from frame k - 1
    ends = np.empty((2,) + pad.shape[:-1] + (N,), np.intp)
    np.maximum.accumulate(np.where(change[..., :-1], k, 0), axis=-1, out=ends[0])
    np.minimum.accumulate(np.where(change[..., :0:-1], back, N - 1), axis=-1, out=ends[1, ..., ::-1])
    return ends


def _pins(foot, floor, height_cm, speed_cm, blend, fixed_start, fixed_end, toes, pin):
    """:func:`pin_offsets` of ``S`` legs of ``B`` sequences: foot ``(2, 3, S, B, N)``
    (ankle and toe positions, frames last), floor ``(2, S, B)``, toes ``(S,)`` or None:
    the horizontal (x, z) displacements ``(2, S, B, N)``, or None when no foot is
    planted anywhere."""
    S, B, N = foot.shape[2:]
    low = foot[:, 1] < (floor + height_cm)[..., None]  # (2, S, B, N)
    xz = foot[:, ::2]
    step = xz[..., 1:] - xz[..., :-1]  # (2, 2, S, B, N - 1): the ankle's and the toe's x and z
    planted = low[..., 1:] & low[..., :-1]
    planted &= np.hypot(step[:, 0], step[:, 1]) < speed_cm
    if toes is not None:
        planted[1] &= toes[:, None, None]
    if not planted.any():
        return None
    # The anchor's horizontal motion over planted steps (the ankle's, else the toe's), summed.
    moved = np.where(planted[0], step[0], step[1] * planted[1])  # (2, S, B, N - 1)
    total = np.zeros((2, S, B, N))
    np.add.accumulate(moved, axis=-1, out=total[..., 1:])
    # Contact frames (those a planted step starts or ends at), padded with a frame out of
    # contact at both ends, and their runs.
    steps = np.zeros((S, B, N + 1), bool)  # the planted steps, padded with one not planted at both ends
    np.logical_or(planted[0], planted[1], out=steps[..., 1:N])
    pad = np.zeros((S, B, N + 2), bool)
    c = np.logical_or(steps[..., :-1], steps[..., 1:], out=pad[..., 1:-1])
    ends = _runs(pad)
    first, last = ends
    size = last - first + 1  # in a run: its length; between runs: the frames between
    # Per-frame values gathered from rows (2, S, B, N + 2) padded with zeros: at frames
    # first - 1 and last + 1 (between runs: the end of the run before, the start of the next).
    rows = np.zeros((2, S, B, N + 2))
    flat = rows.reshape(-1)
    at = ends[:, None] + _row_bounds(S, B, N)  # (2, 2, S, B, N)
    if pin == "mean":  # a free run pinned at the anchor's mean position over the run
        np.add.accumulate(np.where(c, total, 0.0), axis=-1, out=rows[..., 1:-1])
        anchor = (flat[at[1] - 1] - flat[at[0]]) / size
    else:  # where it touched down
        rows[..., 1:-1] = total
        anchor = flat[at[0] + 1]
    # A fixed end: in a run, one reaching it; between runs, no run on that side.
    at_end = last == N - 1 if fixed_end else False
    at_start = first == 0 if fixed_start else False
    if fixed_start or fixed_end:
        # Runs reaching a fixed end are pinned where that frame has the foot (total is 0
        # at frame 0); one reaching both moves as the context does, evenly over the run.
        weight = np.where(at_end, np.where(at_start, _frame_index(N)[2], 1.0), 0.0)
        anchor = np.where(at_end | at_start, total[..., -1:] * weight, anchor)
    in_run = np.subtract(anchor, total, out=rows[..., 1:-1])
    # Between runs: the neighbouring runs' end and start displacements fade out and in,
    # over blend + 1 frames or the room there is (a fixed end counts as a run).
    length = np.maximum(np.minimum(size + 1 - at_end - at_start, blend + 1), 1)
    far = ends * _SIGNS + _frame_index(N)[3]  # (2, S, B, N): frames from the run before, to the next
    fades = np.maximum(length - far, 0) / length
    out = _sum(flat[at] * fades[:, None], axis=0)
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
    out = np.zeros((f.shape[3], N, S, 3))
    if d is not None:
        out[..., ::2] = d.transpose(2, 3, 1, 0)
    return out.reshape(lead + (N, S, 3))


# ----------------------------------------------------------------------------- the clean-up


class FootRig(NamedTuple):
    """What :func:`plant` needs of a skeleton, from :func:`prepare` (compute it once).

    The legs' ancestors shared by both (the trunk: the root, ...) and each leg's own
    chain down to the ankle, padded at its top with identity joints to a common length
    ``L``: ``D = U + L`` levels from the root, the last three the hip, the knee and the
    ankle."""

    feet: Feet
    num_joints: int
    trunk: int  # U
    joints: np.ndarray  # (U + L * S,): the trunk's U joints, then level by level the legs' chains
    pad: object  # (L, S, 1) bool where a chain is padded, or None
    turns: np.ndarray  # (D, S, 3, 16): per level, from its global rotation's products (_products), the offset
    #                    of the level below turned by it (at the ankle: the toe's; 0 where there is none)
    leg_joints: np.ndarray  # (3, S): the legs' hips, knees and ankles (the last 3 * S of joints)
    key: tuple  # (joints, leg_joints) as tuples: the rig in :func:`_layout`'s cache


def _ancestors(parents, j):
    chain = [j]
    while parents[chain[-1]] >= 0:
        chain.append(parents[chain[-1]])
    return chain[::-1]


def _check_feet(feet):
    """``feet`` (a pair of (hip, knee, ankle[, toe]) joint indices, as :func:`find_feet`
    gives) as :class:`Feet` of :class:`Leg`, or a ``ValueError``."""
    if not (isinstance(feet, (tuple, list)) and len(feet) == 2 and all(
            isinstance(leg, (tuple, list)) and len(leg) in (3, 4) and all(map(validate.is_whole, leg)) for leg in feet)):
        raise ValueError(f"feet: expected the legs from find_feet (Feet(left, right), each a Leg(hip, knee, ankle, "
                         f"toe) of joint indices), a FootRig from prepare, or None; got {feet!r}")
    return Feet(*(Leg(*(int(j) for j in leg)) for leg in feet))


def prepare(offsets, parents, feet):
    """The :class:`FootRig` of the skeleton ``offsets (J, 3)``, ``parents (J,)`` (parents
    first: :func:`qtg_runtime.skeleton.check_parents`) and its legs ``feet``
    (:func:`find_feet`); None when ``feet`` is None. Pass it to :func:`plant` as ``feet``
    to skip this set-up on every call. Each is checked: a ``ValueError`` names what is wrong."""
    if feet is None or isinstance(feet, FootRig):
        return feet
    feet = _check_feet(feet)
    offsets = _real("prepare offsets", offsets).astype(np.float64)
    parents = skeleton.check_parents(parents, "prepare").tolist()
    if offsets.shape != (len(parents), 3):
        raise ValueError(f"prepare: expected offsets ({len(parents)}, 3) for {len(parents)} parents, "
                         f"got {offsets.shape}")
    validate.check_finite(offsets, "prepare offsets")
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
    L, S = max(map(len, legs)), len(legs)
    pad = np.array([[i < L - len(c) for c in legs] for i in range(L)])  # (L, S)
    levels = []  # per level the legs' joints (the root where padded)
    for i in range(L):
        levels += [trunk[0] if pad[i, s] else c[i - (L - len(c))] for s, c in enumerate(legs)]
    # Per chain level (the trunk's, then the legs') and leg, the offset of the level below
    # (0 for a padding level), at the ankle the toe's (0: none).
    step = [[offsets[j]] * S for j in trunk[1:]] + [[np.zeros(3) if pad[i, s] else offsets[levels[i * S + s]]
                                                     for s in range(S)] for i in range(L)]
    below = step + [[offsets[leg.toe] if leg.toe >= 0 else np.zeros(3) for leg in feet]]
    turns = np.einsum("ijp,dsj->dsip", _QQ[:9].reshape(3, 3, 16), np.array(below))
    joints, leg_joints = np.array(trunk + levels), np.array(levels[-3 * S:]).reshape(3, S)
    pad = pad[:, :, None] if pad.any() else None
    for a in (joints, leg_joints, turns) + ((pad,) if pad is not None else ()):
        a.flags.writeable = False
    return FootRig(Feet(*feet), len(parents), U, joints, pad, turns, leg_joints,
                   (tuple(joints.tolist()), tuple(leg_joints.ravel().tolist())))


_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])[:, None, None]


def _chain_fk(rig, root, q):
    """Forward kinematics of the legs' chains from root positions ``root (3, n)`` and the
    rig's joints' unit quaternions ``q (4, U + L * S, n)``: the chains' global rotations
    ``(D, 4, S, n)`` and the positions ``(D, 3, S, n)`` of their levels below the root
    and of the toes (..., the hip, the knee, the ankle, the toe)."""
    D, S = rig.turns.shape[:2]
    U, n = rig.trunk, q.shape[2]
    g = np.empty((D, 4, S, n))
    g[0] = q[:, :1]
    for i in range(1, D):  # down the trunk, then both legs level by level
        b = q[:, i:i + 1] if i < U else q[:, U + (i - U) * S:U + (i - U + 1) * S]
        if i >= U and rig.pad is not None:
            b = np.where(rig.pad[i - U], _IDENTITY, b)
        _hamilton(g[i - 1], b, out=g[i].reshape(4, -1))
    turned = np.matmul(rig.turns, (g[:, :, None] * g[:, None]).reshape(D, 16, S, n).transpose(0, 2, 1, 3))
    np.add.accumulate(turned, axis=0, out=turned)  # (D, S, 3, n)
    pos = np.empty((D, 3, S, n))
    np.add(turned, root, out=pos.transpose(0, 2, 1, 3))
    return g, pos


_CONTEXT_NAMES = tuple(f"plant context {name}" for name in validate.NAMES)


def _real(name, a):
    """``a`` as an array of real numbers (float, int or unsigned), or a ``ValueError`` naming ``name``."""
    a = validate.as_array(name, a)
    validate.check_dtype(name, a)
    return a


def _float_copy(a):
    """A copy of ``a``: of its dtype if that is a float, else float64 (the IK's rotations are not whole numbers)."""
    return a.copy() if a.dtype.kind == "f" else a.astype(np.float64)


def _cm(name, x):
    """A threshold ``x`` in cm: a finite number >= 0, or a ``ValueError`` naming ``name``."""
    if not (validate.is_number(x) and 0 <= x < math.inf):
        raise ValueError(f"{name}: expected a finite number of cm >= 0, got {x!r}")
    return float(x)


def _check_context(context, lead, J):
    """plant's ``context`` as four arrays of the shapes of ``lead`` sequences (see
    :func:`plant`), or None; a ValueError names an array of another shape or dtype."""
    if context is None:
        return None
    if not isinstance(context, (tuple, list)) or len(context) != 4:
        got = f"{len(context)} arrays" if isinstance(context, (tuple, list)) else type(context).__name__
        raise ValueError(f"plant context: expected (past_root, past_rot, target_root, target_rot), got {got}")
    pr, pq, tr, tq = (_real(name, a) for name, a in zip(_CONTEXT_NAMES, context))
    P, K = (pq.shape[-3] if pq.ndim >= 3 else 0), (tq.shape[-3] if tq.ndim >= 3 else 0)
    for name, a, tail in (("past_root", pr, (P, 3)), ("past_rot", pq, (P, J, 4)),
                          ("target_root", tr, (K, 3)), ("target_rot", tq, (K, J, 4))):
        if a.shape != lead + tail:
            raise ValueError(f"plant context {name}: expected shape {lead + tail}, got {a.shape}")
    return pr, pq, tr, tq


def _window(root, rot, context, rig, J):
    """The whole window (past, transition, target frames) of ``B`` sequences of ``F``
    frames (context: checked by :func:`_check_context`), components first: the root positions ``(3, B * F)``, the quaternions
    ``(4, len(rig.joints), B * F)`` of the rig's joints, the output's indices of
    :func:`_layout`, and the numbers of past and target frames."""
    if context is None:
        roots, rots, P, K = [root], [rot], 0, 0
    else:
        pr, pq, tr, tq = context
        P, K = pq.shape[-3], tq.shape[-3]
        roots, rots = [pr, root, tr], [pq, rot, tq]
    B = rot.size // (rot.shape[-3] * J * 4)
    flat = np.concatenate([a.reshape(-1) for a in rots + roots], dtype=np.float64)
    if not np.isfinite(flat).all():  # every value of the window: the one finiteness check
        raise _NotFinite
    take_q, take_root, put = _layout(rig, J, B, P, rot.shape[-3], K)
    return flat[take_root], flat[take_q], put, P, K


def _layout(rig, J, B, P, T, K):
    """Flat indices of :func:`plant`'s windows of ``B`` sequences of ``P + T + K`` frames:
    ``(4, len(rig.joints), B * F)`` and ``(3, B * F)``, where :func:`_window` finds the
    rig's joints' quaternions and the root positions in the concatenation of the flattened
    rotations and root positions (past, transition, target); and ``(4, 3, S * B * F)``,
    where the legs' hips', knees' and ankles' quaternions of each (leg, sequence, frame)
    go in the flattened result ``(B, T, J, 4)`` (frames of the transition only).
    The indices of windows up to :data:`CHUNK_FRAMES` frames are kept (read-only, about
    0.6 MB at that size), larger ones made each time."""
    key = rig.key + (J, B, P, T, K)
    return _small_layout(*key) if B * (P + T + K) <= CHUNK_FRAMES else _small_layout.__wrapped__(*key)


@functools.lru_cache(maxsize=32)
def _small_layout(joints, leg_joints, J, B, P, T, K):
    F, starts, at = P + T + K, [], 0
    for frames, width in ((P, J * 4), (T, J * 4), (K, J * 4), (P, 3), (T, 3), (K, 3)):
        starts.append(at)
        at += B * frames * width
    f = np.arange(F)
    part = np.searchsorted([P, P + T], f, side="right")  # 0 past, 1 transition, 2 target
    local = f - np.array([0, P, P + T])[part]
    frames = np.array([P, T, K])[part]
    b = np.arange(B)[:, None]
    row_q = np.array(starts)[part] + (b * frames + local) * J * 4  # (B, F): the frame's first rotation entry
    row_r = np.array(starts)[part + 3] + (b * frames + local) * 3
    take_q = row_q.reshape(1, 1, -1) + (np.asarray(joints)[None, :, None] * 4 + np.arange(4)[:, None, None])
    take_r = row_r.reshape(1, -1) + np.arange(3)[:, None]
    legs = np.asarray(leg_joints).reshape(3, -1)  # (3, S)
    out_row = np.clip(b * T + f - P, 0, B * T - 1) * J  # (B, F): the output's frame (clipped at the context)
    put = ((out_row[None, None] + legs[..., None, None]) * 4).reshape(1, 3, -1) + np.arange(4)[:, None, None]
    for a in (take_q, take_r, put):
        a.flags.writeable = False
    return take_q, take_r, put


def plant(root, rot, offsets, parents, feet, context=None, floor=None, height_cm=HEIGHT_CM,
          speed_cm=None, blend=BLEND, pin="mean"):
    """Pin the planted feet of generated frames: returns ``(root, rot)``, new arrays of
    the input shapes and dtypes (float16/32/64 kept; integer inputs give float64).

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
    lowest height over the window), thresholds ``height_cm``, ``speed_cm`` (None:
    :func:`contact_speed` of the ``T`` frames). Displacements: :func:`pin_offsets`
    (``blend`` frames of fade; ``pin="mean"``: a contact away from the context is pinned
    at the foot's mean place over the contact, which moves the foot least, ``"start"``:
    where it touched down; on the shipped model's locomotion windows "start" raised the
    MPJPE by 5%, "mean" by under 1%). Each displaced
    ankle is brought to its pin by :func:`leg_ik`, changing the hip's and knee's
    local rotations, and the ankle's so that the foot keeps its global orientation;
    the root, the other joints and the frames without a displacement are untouched.

    Checks (a ``ValueError`` naming the argument): real, finite root, rot and context of
    those shapes; a finite floor within :data:`qtg_runtime.validate.MAX_DISTANCE_CM` of
    each foot joint's lowest height in the window; ``height_cm`` and ``speed_cm`` finite
    numbers >= 0; ``blend`` a whole number of frames from 0 to
    :data:`qtg_runtime.validate.MAX_LENGTH`; parents and feet as :func:`prepare` checks them.
    """
    root, rot = _real("plant root", root), _real("plant rot", rot)
    if np.ndim(parents) != 1:
        raise ValueError(f"plant parents: expected (J,) parent indices, got shape {np.shape(parents)}")
    J = len(parents)
    if rot.ndim < 3 or rot.shape[-2:] != (J, 4) or root.shape != rot.shape[:-2] + (3,):
        raise ValueError(f"plant: expected root (..., T, 3) and rot (..., T, {J}, 4), got {root.shape} and {rot.shape}")
    if pin not in ("mean", "start"):
        raise ValueError(f"plant pin: expected 'mean' or 'start', got {pin!r}")
    lead, T = rot.shape[:-3], rot.shape[-3]
    height_cm = _cm("plant height_cm", height_cm)
    speed_cm = contact_speed(T) if speed_cm is None else _cm("plant speed_cm", speed_cm)
    blend = validate.check_length(blend, "plant blend", lo=0)
    context = _check_context(context, lead, J)
    if floor is not None:
        floor = _real("plant floor", floor).astype(np.float64)
        try:
            floor = np.broadcast_to(floor, lead + (2, 2))
        except ValueError:
            raise ValueError(f"plant floor: expected a shape that broadcasts to {lead + (2, 2)} (per sequence, the rest "
                             f"heights of (left ankle, left toe), (right ankle, right toe)), got {floor.shape}") from None
        validate.check_finite(floor, "plant floor")
    out_root, out_rot = _float_copy(root), _float_copy(rot)
    named = [("plant root", root), ("plant rot", rot)] + list(zip(_CONTEXT_NAMES, context or ()))
    if feet is None or rot.size == 0:
        validate.check_all_finite(named)
        return out_root, out_rot
    rig = prepare(offsets, parents, feet)
    if rig.num_joints != J:
        raise ValueError(f"plant: the FootRig is of {rig.num_joints} joints, rot has {J}")
    # Large batches go in chunks of about CHUNK_FRAMES window frames: their arrays then stay in cache.
    B = rot.size // (T * J * 4)
    frames = T + (context[1].shape[-3] + context[3].shape[-3] if context is not None else 0)
    chunk = max(1, CHUNK_FRAMES // frames)
    try:
        if B <= chunk:
            _plant(root, rot, out_rot, context, floor, rig, J, height_cm, speed_cm, blend, pin)
            return out_root, out_rot
        flat = [a.reshape((B,) + a.shape[len(lead):]) for a in (root, rot, out_rot) + (context or ())]
        floor = None if floor is None else floor.reshape(B, 2, 2)
        for i in range(0, B, chunk):
            part = [a[i:i + chunk] for a in flat]
            _plant(*part[:3], part[3:] or None, None if floor is None else floor[i:i + chunk], rig, J,
                   height_cm, speed_cm, blend, pin)
    except _NotFinite:  # name the array and the index
        validate.check_all_finite(named)
        raise ValueError("plant: root, rot or context holds values beyond float64's range") from None
    return out_root, out_rot


class _NotFinite(Exception):
    """:func:`_window` found a NaN or inf in the frames: :func:`plant` names it."""


def _check_floor(floor, lowest):
    """A ``ValueError`` where a given floor ``(2, S, B)`` (foot joint, leg, sequence) lies
    more than :data:`qtg_runtime.validate.MAX_DISTANCE_CM` from the lowest height
    ``lowest`` ``(2, S, B)`` the foot joint has in its window: not a rest height of that
    foot (it would plant nothing, or every frame)."""
    far = ~(np.abs(floor - lowest) <= validate.MAX_DISTANCE_CM)
    if far.any():
        k, s, b = (int(i) for i in np.argwhere(far)[0])
        raise ValueError(f"plant floor: {floor[k, s, b]:.4g} cm for the {('left', 'right')[s]} "
                         f"{('ankle', 'toe')[k]} is more than "
                         f"{validate.MAX_DISTANCE_CM:.0e} cm from its lowest height in the window "
                         f"({lowest[k, s, b]:.4g} cm); expected the foot's rest height")


def _plant(root, rot, out_rot, context, floor, rig, J, height_cm, speed_cm, blend, pin):
    """:func:`plant`'s work on its checked arguments: pins the feet of ``root (..., T, 3)``,
    ``rot (..., T, J, 4)`` into ``out_rot`` (a copy of ``rot``); floor ``(..., 2, 2)`` or None."""
    lead, T = rot.shape[:-3], rot.shape[-3]
    R, original, put, P, K = _window(root, rot, context, rig, J)
    q = original
    if not np.abs(q).max() < 1e150:  # quaternions of any scale: keep their squares finite
        q = q / np.abs(q).max(axis=0)
    unit = q / np.sqrt(_sum(q * q, axis=0))
    g, pos = _chain_fk(rig, R, unit)
    D, S = rig.turns.shape[:2]
    F = P + T + K
    B, n = R.shape[1] // F, R.shape[1]
    foot = pos[D - 2:].reshape(2, 3, S, B, F)  # ankle, toe
    if floor is None:
        floor = _minimum(foot[:, 1], axis=-1)
    else:
        floor = floor.reshape(B, S, 2).transpose(2, 1, 0)
        _check_floor(floor, _minimum(foot[:, 1], axis=-1))
    # The inner frames: the last past frame, the transition, the first target frame.
    lo, hi = max(P - 1, 0), P + T + (1 if K else 0)
    d = _pins(np.ascontiguousarray(foot[..., lo:hi]), floor, height_cm, speed_cm, blend, P > 0, K > 0, None, pin) if hi - lo > 1 else None
    if d is None:
        return
    # The leg IK of the (leg, sequence, frame) items that move, to the ankles' targets.
    moved = np.flatnonzero((d[0] != 0.0) | (d[1] != 0.0))  # of the inner frames (S, B, N)
    if not len(moved):
        return
    rows, frame = np.divmod(moved, hi - lo)
    items = rows * F + frame + lo  # of the window's (S, B, F)
    points = np.empty((4, 3, len(items)))  # hip, knee, ankle, target
    np.take(pos[D - 4:D - 1].reshape(3, 3, -1), items, axis=-1, out=points[:3])
    np.add(points[2, ::2], d.reshape(2, -1)[:, moved], out=points[3, ::2])
    points[3, 1] = points[2, 1]
    chain = g[D - 4:].transpose(1, 0, 2, 3).reshape(4, 4, -1)[..., items]
    local = unit[:, -3 * S:].reshape(4, 3, -1)[..., items]

    def forward():  # the root's z axis (its facing), where a leg is straight
        return _dot(_QQ[[2, 5, 8]], _products(unit[:, 0, items % n]))

    new = _leg_ik_chain(chain, local, points, forward)
    out_rot.reshape(-1)[put[..., items]] = new
