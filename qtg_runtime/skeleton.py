"""Skeleton math: forward kinematics and the character's heading.

Joints are stored parent-before-child: ``parents[j] < j`` for every joint but the
root, whose parent is ``-1``. Quaternions follow :mod:`qtg_runtime.quat`.
"""

import numpy as np

from . import quat

UP = np.array([0.0, 1.0, 0.0])
FORWARD = np.array([0.0, 0.0, 1.0])


def check_parents(parents, where=None):
    """``parents`` ``(J,)`` as an int array, checked to be one tree stored parents first:
    ``-1`` for joint 0 (the root) and ``0 <= parents[j] < j`` for every other joint. A
    ``ValueError`` (prefixed ``where: ``) naming the first joint that breaks it (a cycle,
    a second root or a parent listed after its child all do), so that no walk up the
    tree loops."""
    what = f"{where}: parents" if where else "parents"
    p = np.asarray(parents)
    if p.ndim != 1 or (p.size and p.dtype.kind not in "iu"):
        raise ValueError(f"{what}: expected (J,) integer parent indices, got shape {p.shape} of {p.dtype}")
    p = p.astype(np.int64, copy=False)
    ok = (p >= 0) & (p < np.arange(len(p)))
    if len(p):
        ok[0] = p[0] == -1
    if not ok.all():
        j = int(np.flatnonzero(~ok)[0])
        raise ValueError(f"{where + ': ' if where else ''}parents do not form a tree stored parents first "
                         f"(-1 for joint 0, the root; 0 <= parents[j] < j for every other joint j): "
                         f"joint {j} has parent {int(p[j])}"
                         + (f" (parents {p.tolist()})" if len(p) <= 40 else ""))
    return p


def forward_kinematics(local_rot, local_pos, parents):
    """Global rotations and positions of every joint.

    local_rot: ``(..., J, 4)`` local joint rotations.
    local_pos: ``(..., J, 3)`` local joint positions (the offsets; the root's is its
        global position).
    parents: ``(J,)`` parent indices, parents before children.
    Returns ``(global_rot (..., J, 4), global_pos (..., J, 3))``.
    """
    local_rot = np.asarray(local_rot)
    parents = check_parents(parents)
    J = len(parents)
    if local_rot.ndim < 2 or local_rot.shape[-2:] != (J, 4):
        raise ValueError(f"local_rot: expected shape (..., {J}, 4) for {J} parents, got {local_rot.shape}")
    try:
        local_pos = np.broadcast_to(local_pos, local_rot.shape[:-1] + (3,))
    except ValueError:
        raise ValueError(f"local_pos: expected shape (..., {J}, 3) matching local_rot {local_rot.shape}, "
                         f"got {np.shape(local_pos)}") from None
    g_rot = [local_rot[..., 0, :]]
    g_pos = [local_pos[..., 0, :]]
    for j in range(1, len(parents)):
        p = parents[j]
        g_pos.append(quat.rotate(g_rot[p], local_pos[..., j, :]) + g_pos[p])
        g_rot.append(quat.mul(g_rot[p], local_rot[..., j, :]))
    return np.stack(g_rot, axis=-2), np.stack(g_pos, axis=-2)


def global_positions(local_rot, local_pos, parents):
    """Global joint positions ``(..., J, 3)``; see :func:`forward_kinematics`."""
    return forward_kinematics(local_rot, local_pos, parents)[1]


def heading(root_rot, forward=FORWARD):
    """Rotations about the up axis ``(..., 4)`` that carry ``forward`` to the
    ground-plane projection of where ``root_rot`` ``(..., 4)`` sends it."""
    return quat.from_angle_axis(heading_angle(root_rot, forward), UP)


# Where the forward axis's ground projection is shorter than this (the root faces
# within ~14 degrees of straight up or down), the heading turns smoothly towards the
# one the root's up axis gives, instead of spinning on a tiny projection.
STEEP = 0.25


def ground_heading_vector(f, u):
    """The ground-plane direction ``(..., 2)`` (x, z) a root faces, from where its forward
    axis ``f`` ``(..., 3)`` and its up axis ``u`` ``(..., 3)`` point: ``f``'s projection,
    plus, when that is short (a root facing nearly straight up or down), ``-f_y`` times
    ``u``'s projection, weighted ``1 - |f_xz| / STEEP`` (so exactly ``f``'s projection
    otherwise). Lying face down, that is where the head points; the heading is continuous
    through straight up and down."""
    fxz = np.stack([f[..., 0], f[..., 2]], axis=-1)
    uxz = np.stack([u[..., 0], u[..., 2]], axis=-1)
    w = np.maximum(0.0, 1.0 - np.linalg.norm(fxz, axis=-1) / STEEP)[..., None]
    return fxz - w * f[..., 1:2] * uxz


def heading_angle(root_rot, forward=FORWARD):
    """The heading of :func:`heading` as an angle about the up axis, ``(...)``: of the
    ground-plane projection of where ``root_rot`` sends ``forward``, turned towards where
    it sends :data:`UP` when that projection is short (:func:`ground_heading_vector`)."""
    q = quat.normalize(root_rot)
    shape = np.shape(root_rot)[:-1] + (3,)
    v = ground_heading_vector(quat.rotate(q, np.broadcast_to(forward, shape)), quat.rotate(q, np.broadcast_to(UP, shape)))
    return np.arctan2(v[..., 0], v[..., 1]) - np.arctan2(forward[0], forward[2])


def remove_heading(root_rot, forward=FORWARD):
    """``root_rot`` with its heading taken out: ``inv(heading) * root_rot``."""
    return quat.inv_mul(heading(root_rot, forward), root_rot)


def ancestors(parents, j):
    """The ancestors of joint ``j``, nearest first: its parent, its parent's parent, ...,
    the root (an empty list for the root). parents ``(J,)``, parents first
    (:func:`check_parents`; a cycle is a ``ValueError``, never an endless walk)."""
    chain = []
    p = int(parents[j])
    while p >= 0:
        if len(chain) >= len(parents):
            check_parents(parents)  # raises: a walk longer than the joints is a cycle
        chain.append(p)
        p = int(parents[p])
    return chain


def connected(parents, joints):
    """The smallest subtree holding ``joints`` (indices): each joint and the joints on
    its way up to the deepest ancestor they all share (that ancestor included, nothing
    above it). Sorted indices, parents before children; an empty list for none."""
    joints = sorted({int(j) for j in joints})
    if not joints:
        return []
    parents = check_parents(parents)
    chains = [[j] + ancestors(parents, j) for j in joints]
    shared = set(chains[0]).intersection(*chains[1:])
    top = max(shared)  # parents come before children: the deepest shared ancestor
    keep = set()
    for chain in chains:
        keep.update(chain[:chain.index(top) + 1])
    return sorted(keep)
