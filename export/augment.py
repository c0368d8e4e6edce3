"""Training augmentation on world-space clips: left/right mirroring, time reversal, tempo,
limb splicing and posture offsets.

Clips are ``root_pos (..., F, 3)`` and ``rot (..., F, J, 4)`` as the dataset stores them
(the root's rotation global, the others local; quaternions (w, x, y, z)).

Mirroring reflects the motion in the world's YZ plane (``x -> -x``) and swaps each
left joint with its right twin. A reflected rotation is not a rotation, so each joint's
frame is reflected too, by the reflection of its own frame that maps its children's
offsets onto their twins' (:func:`mirror_planes`): the mirrored global rotation of joint
``j`` is ``M G_s(j) R_j`` (``M`` the world reflection, ``s(j)`` the twin, ``R_j`` the
joint's own reflection), a proper rotation; its local rotation ``R_p L_s(j) R_j``; and the
mirrored skeleton's offsets are ``R_p(c) o_s(c)``. For a symmetric rig those are the rig's
own offsets, and where the offsets leave a choice of ``R_j``, sample frames of the rig's
motion make it, so that the mirrored local rotations are ones the rig makes.

Splicing gives one limb of a window the motion of the same limb in another window: the
limb's local rotations are copied, so it moves as it did there, carried by this body.
The limbs are the small subtrees that branch off the body (arms, the head), never the
legs, whose motion must stay that of the root and the ground (:func:`limbs`).

A posture offset turns some joints by a constant rotation over the whole window
(:func:`posture`): a hunched or crouched walk, arms held out, a body that faces away from
where it goes (walking sideways), or another rig's rest pose. The window's motion is
otherwise the clip's, so the network learns to carry a pose it has never seen through
the transition instead of pulling it back to the poses of the capture.
"""

import re

import numpy as np

from qtg_runtime import quat

WORLD_MIRROR = np.diag([-1.0, 1.0, 1.0])
POSTURE_JOINTS = 0.25  # in a window with a posture offset, the share of joints offset
POSTURE_ROOT_DEG = 90.0  # the root's offset: a turn about the up axis (the body faces away from where it goes)
# Spellings of a side in joint names, as (pattern, replacement) that turn one side's
# name into the other's; tried in order.
_SIDE = [("_L", "_R"), ("_l", "_r"), (".L", ".R"), (".l", ".r")]
SWAPS = ([(re.escape(a) + "$", b) for a, b in _SIDE] + [(re.escape(b) + "$", a) for a, b in _SIDE]
         + [(r"^L_", "R_"), (r"^R_", "L_"), (r"^l_", "r_"), (r"^r_", "l_"),
            ("Left", "Right"), ("Right", "Left"), ("left", "right"), ("right", "left")])


def mirror_pairs(names):
    """``(J,)`` index of each joint's left/right twin (itself for a centre joint), from
    the names (``Foot_L``/``Foot_R``, ``LeftFoot``/``RightFoot``, ``L_foot``/``R_foot``,
    ``mixamorig:LeftArm``/...)."""
    index = {n: i for i, n in enumerate(names)}
    twin = np.arange(len(names))
    for i, n in enumerate(names):
        for pattern, repl in SWAPS:
            other = re.sub(pattern, repl, n)
            if other != n and other in index:
                twin[i] = index[other]
                break
    if not np.array_equal(twin[twin], np.arange(len(names))):
        raise ValueError("joint names give inconsistent left/right pairs")
    return twin


def _reflection(axis):
    r = np.eye(3)
    r[axis, axis] = -1.0
    return r


# A joint's own reflection is one of these improper diagonal matrices of its frame: an axis
# plane, or the point reflection (a plane reflection and a half turn about that plane's axis).
_FRAME_REFLECTIONS = np.stack([_reflection(0), _reflection(1), _reflection(2), -np.eye(3)])


def mirror_planes(offsets, parents, twin, rot=None, tol=0.05):
    """``(J, 3, 3)``: each joint's own reflection ``R_j`` (one of the improper diagonal
    matrices of its frame: an axis plane, or ``-I``) that maps its children's offsets
    ``o_c`` onto their twins' ``o_s(c)``. ``offsets`` ``(J, 3)``, ``parents`` ``(J,)``.

    The offsets alone often leave a choice (a joint whose one child lies on an axis of its
    frame is mapped by two of them), and the wrong one turns the mirrored joint's frame by
    a half turn: the mirrored local rotations are then far from any the rig makes (on the
    Bandai rig, the neck's from 5 to 177 degrees on average). ``rot`` ``(N, J, 4)``: sample
    frames of the rig's motion (local rotations, the root's global); among the reflections
    that fit the offsets, each joint takes, from the root down, the one whose mirrored
    local rotations of those frames lie nearest the joint's own mean rotation (the root:
    whose world up axis, in its frame, lies nearest the root's own). Without ``rot``, a
    joint takes its parent's reflection where that fits, else the first that fits (a joint
    without children fits every one). Raises ValueError when none fits a joint to within
    ``tol`` of its bones' lengths (an asymmetric rig)."""
    offsets = np.asarray(offsets, np.float64)
    J = len(parents)
    frames = None
    if rot is not None:
        rot = quat.normalize(np.asarray(rot, np.float64).reshape(-1, J, 4))
        frames = quat.to_matrix(rot)  # (N, J, 3, 3)
    planes = np.zeros((J, 3, 3))
    for j in range(J):
        children = [c for c in range(J) if parents[c] == j]
        fits = list(range(len(_FRAME_REFLECTIONS)))
        if children:
            o, o_twin = offsets[children], offsets[twin[children]]
            errors = np.array([np.abs(o @ r - o_twin).max() for r in _FRAME_REFLECTIONS])
            scale = max(np.linalg.norm(o, axis=-1).max(), 1e-9)
            if errors.min() > tol * scale + 1e-6:
                raise ValueError(f"joint {j}: no reflection of its frame maps its bones onto their left/right twins "
                                 f"(off by {errors.min():.3g}): the rig is not mirror-symmetric")
            fits = [k for k in fits if errors[k] <= errors.min() + 1e-3 * scale + 1e-6]
        planes[j] = _FRAME_REFLECTIONS[_pick_reflection(fits, j, parents, twin, planes, frames)]
    return planes


def _pick_reflection(fits, j, parents, twin, planes, frames):
    """Which of the fitting reflections ``fits`` (indices of :data:`_FRAME_REFLECTIONS`)
    joint ``j`` takes (see :func:`mirror_planes`; ``planes`` of its ancestors already set,
    ``frames`` ``(N, J, 3, 3)`` or None)."""
    if len(fits) == 1:
        return fits[0]
    if frames is None:
        parent = planes[parents[j]] if j else None
        same = [k for k in fits if parent is not None and np.array_equal(_FRAME_REFLECTIONS[k], parent)]
        return (same or fits)[0]
    if j == 0:  # the root's world up axis in its frame: G^T y, mirrored C G_s^T M y = C G_s^T y
        up = frames[:, 0, 1, :]  # (N, 3): rows of G^T's column y = G's row y
        own = up.mean(axis=0)
        return max(fits, key=lambda k: float((up @ _FRAME_REFLECTIONS[k]).mean(axis=0) @ own))
    # Mirrored local rotation R_p L_s(j) C against the joint's own mean rotation.
    own = _mean_rotation(quat.from_matrix(frames[:, j]))
    twin_local = planes[parents[j]] @ frames[:, twin[j]]  # (N, 3, 3)
    return max(fits, key=lambda k: float(np.abs(quat.from_matrix(twin_local @ _FRAME_REFLECTIONS[k]) @ own).mean()))


def _mean_rotation(q):
    """The mean ``(4,)`` of unit quaternions ``q (N, 4)`` (sign-free: the principal
    eigenvector of their outer products' sum)."""
    return np.linalg.eigh(q.T @ q)[1][:, -1]


def mirror_offsets(offsets, parents, twin, planes):
    """The mirrored skeleton's offsets ``(..., J, 3)``: ``R_p(c) o_s(c)`` (the root's own
    offset is reflected by the world mirror)."""
    offsets = np.asarray(offsets, np.float64)
    out = np.einsum("jab,...jb->...ja", planes[np.maximum(parents, 0)], offsets[..., twin, :])
    out[..., 0, :] = offsets[..., 0, :] @ WORLD_MIRROR
    return out


def mirror(root_pos, rot, parents, twin, planes):
    """Mirrored clips: ``root_pos (..., F, 3)``, ``rot (..., F, J, 4)`` -> the same shapes."""
    J = len(parents)
    local = quat.to_matrix(quat.normalize(rot))  # (..., F, J, 3, 3)
    glob = [local[..., 0, :, :]]
    for j in range(1, J):
        glob.append(glob[parents[j]] @ local[..., j, :, :])
    glob = np.stack(glob, axis=-3)
    new_glob = WORLD_MIRROR @ glob[..., twin, :, :] @ planes  # (..., F, J, 3, 3)
    new_local = np.empty_like(new_glob)
    new_local[..., 0, :, :] = new_glob[..., 0, :, :]
    p = parents[1:]
    new_local[..., 1:, :, :] = np.swapaxes(new_glob[..., p, :, :], -1, -2) @ new_glob[..., 1:, :, :]
    q = quat.unroll(quat.from_matrix(new_local), axis=-3) if rot.ndim >= 3 else quat.from_matrix(new_local)
    return np.asarray(root_pos) @ WORLD_MIRROR, q


def reverse(root_pos, rot):
    """The clips played backwards (frames on axis -2 / -3)."""
    return root_pos[..., ::-1, :], rot[..., ::-1, :, :]


def retime(root_pos, rot, times):
    """Clips sampled at fractional frames ``times`` ``(..., L)`` (linear positions, slerp
    rotations): ``root_pos (..., F, 3)``, ``rot (..., F, J, 4)`` -> ``(..., L, 3)``,
    ``(..., L, J, 4)``; ``0 <= times <= F - 1``."""
    F = root_pos.shape[-2]
    i0 = np.clip(np.floor(times).astype(int), 0, F - 2)
    a = (times - i0)[..., None]
    take = lambda x, i: np.take_along_axis(x, i.reshape(i.shape + (1,) * (x.ndim - i.ndim)), axis=i.ndim - 1)  # noqa: E731
    pos = take(root_pos, i0) * (1 - a) + take(root_pos, i0 + 1) * a
    r0, r1 = take(rot, i0), take(rot, i0 + 1)
    return pos, quat.slerp(r0, r1, np.broadcast_to(a, r0.shape[:-1]))


def _subtree(parents, j):
    """``(J,)`` bool: joint ``j`` and every joint below it (parents first)."""
    inside = np.zeros(len(parents), bool)
    inside[j] = True
    for c in range(j + 1, len(parents)):
        inside[c] = parents[c] >= 0 and inside[parents[c]]
    return inside


def limbs(parents, legs=(), max_share=1 / 3):
    """``(n, J)`` bool masks of the rig's limbs that :func:`splice` may exchange: each
    subtree that hangs off a joint with several children and holds at most ``max_share``
    of the joints (an arm, the neck and head; not the spine that carries them), leaving
    out any that holds a joint of ``legs`` (e.g. the ankles). ``parents (J,)``, parents
    first. ``(0, J)`` when the rig has none."""
    parents = [int(p) for p in np.asarray(parents).reshape(-1)]
    J = len(parents)
    counts = np.bincount([p for p in parents if p >= 0], minlength=J)
    masks = []
    for c in range(1, J):
        if counts[parents[c]] < 2:
            continue
        inside = _subtree(parents, c)
        if inside.sum() <= max_share * J and not inside[list(legs)].any():
            masks.append(inside)
    return np.array(masks, bool).reshape(-1, J)


def splice(rot, donor_rot, joints):
    """``rot (..., F, J, 4)`` with the local rotations of ``joints (..., J)`` bool taken
    from ``donor_rot`` (the same shape): a new array."""
    return np.where(np.asarray(joints)[..., None, :, None], donor_rot, rot)


def freeze(rot, joints, hold):
    """``rot (..., F, J, 4)`` with the local rotations of ``joints (..., J)`` bool held at
    their value on frame ``hold (...,)`` int over every frame (a limb kept still, as an
    arm that carries something, while the body around it moves): a new array."""
    rot = np.asarray(rot)
    held = np.take_along_axis(rot, np.asarray(hold)[..., None, None, None], axis=-3)  # (..., 1, J, 4)
    return np.where(np.asarray(joints)[..., None, :, None], held, rot)


def random_rotations(rng, shape, max_angle, axis=None):
    """``shape + (4,)`` rotations by angles uniform in ``[-max_angle, max_angle]`` (radians)
    about ``axis`` ``(3,)``, or about axes uniform on the sphere (None)."""
    angle = rng.uniform(-max_angle, max_angle, size=shape)
    if axis is None:
        axis = rng.normal(size=tuple(shape) + (3,))
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return quat.from_angle_axis(angle, axis)


def random_posture(rng, batch, joints, p, max_angle, up=(0.0, 1.0, 0.0)):
    """Posture offsets of ``batch`` windows for :func:`posture`: ``(offsets (B, J, 4),
    before (B, J) bool)``. A share ``p`` of the windows get them, on about
    :data:`POSTURE_JOINTS` of their joints: the root (joint 0) a turn of up to
    :data:`POSTURE_ROOT_DEG` about ``up`` in the world's frame (walking sideways), every
    other joint a rotation of up to ``max_angle`` (radians) about a random axis, in its
    parent's frame or its own; identity for the joints left alone."""
    chosen = (rng.random(batch) < p)[:, None] & (rng.random((batch, joints)) < POSTURE_JOINTS)
    offsets = random_rotations(rng, (batch, joints), max_angle)
    offsets[:, 0] = random_rotations(rng, (batch,), np.deg2rad(POSTURE_ROOT_DEG), axis=np.asarray(up, float))
    before = rng.random((batch, joints)) < 0.5
    before[:, 0] = True
    offsets[~chosen] = (1.0, 0.0, 0.0, 0.0)
    return offsets, before


def posture(rot, offsets, before):
    """``rot (..., F, J, 4)`` with a constant rotation ``offsets (..., J, 4)`` on every
    frame's rotation of each joint: ``offsets * rot`` where ``before (..., J)`` (in the
    parent's frame, or the world's for the root: the joint bent, or the body turned),
    ``rot * offsets`` elsewhere (in the joint's own frame: its children's rest pose
    turned). Identity offsets leave a joint as it is. A new array."""
    q = np.asarray(offsets)[..., None, :, :]  # the same on every frame
    return np.where(np.asarray(before)[..., None, :, None], quat.mul(q, rot), quat.mul(rot, q))
