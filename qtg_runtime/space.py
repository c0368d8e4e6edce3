"""Model space: the frame of reference and the pose vector the models work in.

A window of frames is *relativised* to its first frame: the horizontal root
position of that frame is moved to the origin (the height is kept) and its
heading (see :func:`qtg_runtime.skeleton.heading`) is turned to face +Z. After
that the root's local +Z axis, projected on the ground, points along world +Z
in the first frame.

The pose vector of one frame is ``D = 3 + 4 J`` values: the root translation
``(x, y, z)`` followed by the local quaternion (w, x, y, z) of each of the ``J``
model joints, the root's included. Quaternions of a window are made
hemisphere-continuous in time, with ``w >= 0`` on the first frame, and the
target frames are signed to be nearest the last past frame; :func:`canonical_signs`
applies the same rule to the context frames a caller passes in.
"""

import numpy as np

from . import quat, skeleton

PAST = 2
TARGET = 2


def pack(root_pos, rot):
    """Pose vectors ``(..., 3 + 4J)`` from root positions ``(..., 3)`` and local
    rotations ``(..., J, 4)``."""
    rot = np.asarray(rot)
    return np.concatenate([root_pos, rot.reshape(rot.shape[:-2] + (-1,))], axis=-1)


def unpack(pose):
    """``(root_pos (..., 3), rot (..., J, 4))`` of pose vectors ``(..., 3 + 4J)``."""
    pose = np.asarray(pose)
    J = (pose.shape[-1] - 3) // 4
    return pose[..., :3], pose[..., 3:].reshape(pose.shape[:-1] + (J, 4))


def reference(root_pos, root_rot, forward=skeleton.FORWARD):
    """The frame of reference of a window from its first frame.

    root_pos ``(..., 3)`` and root_rot ``(..., 4)`` of the first frame. Returns
    ``(origin (..., 3), heading (..., 4))``: the ground-plane point under the root
    (height zero) and the root's heading.
    """
    origin = np.array(root_pos, dtype=np.float64, copy=True)
    origin[..., 1] = 0.0
    return origin, skeleton.heading(root_rot, forward)


def to_local(root_pos, rot, origin, heading):
    """Express frames in a reference frame.

    root_pos ``(..., F, 3)``, rot ``(..., F, J, 4)``; origin ``(..., 3)`` and heading
    ``(..., 4)`` from :func:`reference`. Returns ``(root_pos, rot)`` of the same shapes.
    """
    inv_h = quat.conj(heading)
    pos = quat.rotate(inv_h[..., None, :], root_pos - origin[..., None, :])
    rot = np.array(rot, copy=True)
    rot[..., 0, :] = quat.mul(inv_h[..., None, :], rot[..., 0, :])
    return pos, rot


def to_world(root_pos, rot, origin, heading):
    """The inverse of :func:`to_local`: same shapes in, same shapes out."""
    pos = quat.rotate(heading[..., None, :], root_pos) + origin[..., None, :]
    rot = np.array(rot, copy=True)
    rot[..., 0, :] = quat.mul(heading[..., None, :], rot[..., 0, :])
    return pos, rot


def canonical_signs(rot):
    """Sign the context quaternions ``(..., F, J, 4)`` the way windows are signed:
    ``w >= 0`` on frame 0, then each frame nearest the one before it."""
    rot = quat.unroll(rot, axis=-3)
    first = rot[..., :1, :, :1]
    return np.where(first < 0.0, -rot, rot)


def sign_window(rot, past=PAST):
    """Sign a whole window's quaternions ``(..., F, J, 4)``: continuous from frame 0
    (``w >= 0``) through the transition, and the target frames (the last
    ``TARGET``) re-signed to be nearest the last past frame, as the runtime sees them."""
    rot = canonical_signs(rot)
    target = rot[..., -TARGET:, :, :]
    near = np.sum(target[..., :1, :, :] * rot[..., past - 1:past, :, :], axis=-1, keepdims=True)
    target = np.where(near < 0.0, -target, target)
    return np.concatenate([rot[..., :-TARGET, :, :], target], axis=-3)


def relativise(root_pos, rot, forward=skeleton.FORWARD):
    """Relativise windows to their first frame.

    root_pos ``(..., F, 3)`` and rot ``(..., F, J, 4)`` in world space (``rot[..., 0, :]``
    is the root's global rotation). Returns ``(root_pos, rot, origin, heading)``
    with the frames in model space and the reference to undo it with
    :func:`to_world`.
    """
    rot = quat.normalize(rot)  # before the heading: rotate() assumes unit quaternions
    origin, heading = reference(root_pos[..., 0, :], rot[..., 0, 0, :], forward)
    pos, rot = to_local(root_pos, rot, origin, heading)
    return pos, sign_window(rot), origin, heading


def global_positions(root_pos, rot, offsets, parents):
    """Global joint positions ``(..., J, 3)`` of frames given as root positions
    ``(..., 3)`` and rotations ``(..., J, 4)`` (root global, others local), on the
    skeleton ``offsets`` ``(J, 3)``, ``parents`` ``(J,)``."""
    rot = np.asarray(rot)
    local = np.array(np.broadcast_to(offsets, rot.shape[:-1] + (3,)), dtype=np.result_type(rot, offsets))
    local[..., 0, :] = root_pos
    return skeleton.global_positions(rot, local, parents)
