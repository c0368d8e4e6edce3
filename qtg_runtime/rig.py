"""Clips and the model: a BVH clip in the model's view, and the model's frames back on the clip.

A model works on ``J`` *model joints* of a skeleton: a root position ``(F, 3)`` and
rotations ``(F, J, 4)`` whose root entry is the model root's *global* rotation and the
others local to their parent (:mod:`qtg_runtime.space`). A BVH clip
(:class:`qtg_runtime.bvh.Motion`) has its own joints, rate and units. This module
converts between the two:

- rates: :func:`nominal_fps`, :func:`resample`, :func:`resample_motion`;
- joints: :func:`moving_joints`, :func:`default_joints` (the joints a model trained on
  the clips uses by default), :func:`model_skeleton`, :func:`clip_arrays`;
- another rig driving a model: :func:`mapped_names` (a joint map, rig name -> model
  name), :func:`model_indices` (names, parent chain and rest-pose check),
  :func:`scale_motion` (units);
- placement and write-back: :func:`align_transform`, :func:`place`, :func:`write_back`,
  :func:`blend_source`;
- one call from two clips to a clip: :func:`transition_between`.

The joint map drives rigs of the model's *structure* (the same joints, parent chain and
rest-pose bone directions, under other names, with other bone lengths, in other
units). Retargeting between different structures is out of scope.
"""

import dataclasses
import inspect
import json
import os
import time

import numpy as np

from . import bvh, files, quat, skeleton, validate
from .space import PAST, TARGET

METHODS = ("qtg", "interpolation", "inertialization")  # the model, and baselines.METHODS that qtg generate offers
# File units -> centimetres (the shipped model's unit).
UNITS = {"cm": 1.0, "mm": 0.1, "m": 100.0, "inch": 2.54, "ft": 30.48}
# The rest-pose check refuses a model joint whose bone points more than this far from the model's.
MAX_BONE_ANGLE = 20.0
# Resampling refuses to make more frames than this (a day at 120 fps is 10.4 million).
MAX_FRAMES = 2 ** 24


# ----------------------------------------------------------------------------- rates


def nominal_fps(frame_time):
    """Frames per second of a BVH ``Frame Time``: the nearest whole rate where the
    time was evidently rounded (``0.0166667`` is 60 fps, not 59.9999), so that a long
    clip's resampled frames do not drift off the source frames. ``frame_time``: seconds,
    :data:`qtg_runtime.bvh.MIN_FRAME_TIME` to :data:`~qtg_runtime.bvh.MAX_FRAME_TIME`
    (else a ``ValueError``)."""
    fps = 1.0 / bvh.check_frame_time(frame_time)
    whole = round(fps)
    return float(whole) if whole > 0 and abs(fps - whole) <= 1e-5 * fps else fps


def resample_times(frames, fps_in, fps_out, max_frames=MAX_FRAMES):
    """The times, in frames of the old rate, of the frames of a clip of ``frames`` frames
    resampled from ``fps_in`` to ``fps_out``: ``(N,)``. A ``ValueError`` when N would
    pass ``max_frames`` (a wrong ``Frame Time``)."""
    n = np.floor((frames - 1) / fps_in * fps_out + 1e-9) + 1
    if not n <= max_frames:
        raise ValueError(f"resampling {frames} frames from {fps_in:g} to {fps_out:g} fps would make {n:.3g} frames "
                         f"(at most {max_frames:g}); check the file's Frame Time")
    return np.arange(0.0, (frames - 1) / fps_in + 1e-9, 1.0 / fps_out) * fps_in


def resample(root_pos, rot, fps_in, fps_out):
    """Resample a clip ``(F, ...)``, ``(F, J, 4)`` from ``fps_in`` to ``fps_out``
    (linear for positions, slerp for rotations); frame 0 is kept, the last new
    frame is at or before the last old one."""
    F = root_pos.shape[0]
    if abs(fps_in - fps_out) < 1e-3 or F < 2:
        return root_pos, rot
    t = resample_times(F, fps_in, fps_out)
    i0 = np.minimum(np.floor(t).astype(int), F - 2)
    a = t - i0
    a_pos = a.reshape((-1,) + (1,) * (root_pos.ndim - 1))
    pos = root_pos[i0] * (1 - a_pos) + root_pos[i0 + 1] * a_pos
    r = quat.slerp(rot[i0], rot[i0 + 1], np.broadcast_to(a[:, None], rot[i0].shape[:-1]))
    return pos, r


def resample_motion(motion, fps):
    """``motion`` resampled to ``fps``: every joint's local rotations slerped and local
    positions lerped (``motion`` itself when the rate already matches within 1e-3)."""
    src_fps = nominal_fps(motion.frame_time)
    if abs(src_fps - fps) < 1e-3:
        return motion
    pos, rot = resample(motion.positions, quat.unroll(motion.rotations, axis=0), src_fps, fps)
    return dataclasses.replace(motion, names=list(motion.names), positions=pos, rotations=quat.normalize(rot),
                               frame_time=1.0 / fps)


def frame_scale(motion, fps):
    """``fps / file fps``: the factor that maps ``motion``'s frame numbers to those at ``fps``."""
    return fps / nominal_fps(motion.frame_time)


def resampled_length(motion, fps):
    """The number of frames of ``motion`` resampled to ``fps`` (:func:`resample`)."""
    F, src = motion.frames, nominal_fps(motion.frame_time)
    if abs(src - fps) < 1e-3 or F < 2:
        return F
    return len(resample_times(F, src, fps))


def frame_at(frame, scale, frames, lo, hi, what, where=None):
    """The frame at the model's rate for a file frame number ``frame`` (a whole number;
    negative counts from the end), checked to lie in ``[lo, frames - 1 - hi]`` of the
    ``frames`` resampled frames; a ``ValueError`` names the range in the file's frame
    numbers, or says that the clip is too short for the ``lo + 1 + hi`` frames needed."""
    prefix = f"{where}: " if where else ""
    if not validate.is_whole(frame):
        raise ValueError(f"{prefix}{what}: expected a whole frame number (an int; negative counts from the end), "
                         f"got {type(frame).__name__} {frame!r}")
    frame = int(frame)
    file_frames = int(round((frames - 1) / scale)) + 1 if frames else 0
    if frames < lo + 1 + hi:
        same = abs(scale - 1.0) < 1e-9
        raise ValueError(f"{prefix}the clip is too short for {what}: it needs {lo + 1 + hi} frames"
                         f"{'' if same else ' at the model rate'}, the clip has {frames}"
                         f"{'' if same else f' ({file_frames} in the file)'}")
    f = frame + file_frames if frame < 0 else frame
    k = int(round(f * scale))
    if not (lo <= k <= frames - 1 - hi) or f < 0:
        first, last = int(np.ceil(lo / scale - 1e-9)), int(np.floor((frames - 1 - hi) / scale + 1e-9))
        raise ValueError(f"{prefix}{what} frame {frame} is out of range: the clip has "
                         f"{file_frames} frames, {what} needs a frame in {first}..{last}")
    return k


def file_frame(k, scale):
    """The file's frame number (a float where the rates do not divide) of frame ``k`` at the model's rate."""
    return k / scale


# ----------------------------------------------------------------------------- joints


def moving_joints(motion, tol=1e-6):
    """Names of the joints whose rotation changes over the clip."""
    r = quat.abs(motion.rotations)
    return [n for n, s in zip(motion.names, np.ptp(r, axis=0).max(axis=-1)) if s > tol]


def default_joints(motion, tol=1e-6):
    """The default model joints of a clip, on any hierarchy: every joint whose rotation
    changes, plus the static joints that connect them up to their deepest shared
    ancestor (the model root). Names, parents before children; a ``ValueError`` when
    no joint moves."""
    moving = [motion.names.index(n) for n in moving_joints(motion, tol)]
    if not moving:
        raise ValueError(f"no joint's rotation changes over the clip ({motion.frames} frames, "
                         f"{len(motion.names)} joints); name the model joints with --joints")
    return [motion.names[j] for j in skeleton.connected(motion.parents, moving)]


def model_skeleton(motion, joints):
    """Indices, parents ``(J,)`` and offsets ``(J, 3)`` of the model joints ``joints``
    (names) in ``motion``, the first being the root; each other joint's parent must be
    a model joint listed before it (a ``ValueError`` that names it and ``--joints``)."""
    idx = [motion.index(n) for n in joints]
    parents = [-1]
    for k, j in enumerate(idx[1:], 1):
        p = motion.parents[j]
        if p not in idx[:k]:
            where = "not a model joint" if p not in idx else "a model joint listed after it"
            raise ValueError(f"model joint {joints[k]!r}: its parent {motion.names[p]!r} is {where}; "
                             f"add {motion.names[p]!r} to --joints before {joints[k]!r} (or leave --joints out: "
                             "the default is every joint that moves and the joints connecting them)")
        parents.append(idx.index(p))
    return idx, np.array(parents), motion.offsets[idx]


def clip_arrays(motion, idx):
    """World-space root position ``(F, 3)``, and rotations ``(F, J, 4)`` (hemisphere-continuous
    in time) whose root entry is the global rotation of joint ``idx[0]`` (by forward
    kinematics on the whole skeleton) and the rest the local rotations of ``idx[1:]``."""
    g_rot, g_pos = skeleton.forward_kinematics(motion.rotations, motion.positions, motion.parents)
    rot = motion.rotations[:, idx].copy()
    rot[:, 0] = g_rot[:, idx[0]]
    return g_pos[:, idx[0]], quat.unroll(rot, axis=0)


# ----------------------------------------------------------------------------- other rigs


def load_joint_map(path):
    """A joint map from a JSON file: an object ``{rig joint name: model joint name}``."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise ValueError(f"joint map {path}: is a directory")
    try:
        with open(path, encoding="utf-8-sig") as f:
            data = json.load(f)
    except FileNotFoundError:
        raise ValueError(f"joint map {path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"joint map {path}: not a JSON file ({e})") from None
    return check_joint_map(data, f"joint map {path}")


def check_joint_map(joint_map, what="joint_map"):
    """``joint_map`` as a dict of str -> str, or a ``ValueError`` naming ``what``."""
    if not isinstance(joint_map, dict):
        raise ValueError(f"{what}: expected a JSON object {{rig joint name: model joint name}}, "
                         f"got {type(joint_map).__name__}")
    bad = [(k, v) for k, v in joint_map.items() if not (isinstance(k, str) and isinstance(v, str))]
    if bad:
        raise ValueError(f"{what}: names must be strings, got {bad[0][0]!r}: {bad[0][1]!r}")
    return dict(joint_map)


def mapped_names(names, joint_map, what="clip"):
    """The joint names ``names`` seen through ``joint_map`` (rig name -> model name;
    names not in the map are kept). A ``ValueError`` when two joints end up with one name."""
    if not joint_map:
        return list(names)
    out = [joint_map.get(n, n) for n in names]
    seen = {}
    for n, m in zip(names, out):
        if m in seen:
            raise ValueError(f"{what}: joints {seen[m]!r} and {n!r} both become {m!r} through the joint map")
        seen[m] = n
    return out


def bone_angles(rig_offsets, model_offsets):
    """Angles in degrees ``(J,)`` between the bone directions of two skeletons' offsets
    ``(J, 3)``; NaN where either bone has no length (no direction to compare)."""
    a = np.asarray(rig_offsets, np.float64)
    b = np.asarray(model_offsets, np.float64)
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    ok = (na > 1e-9 * max(na.max(initial=0.0), 1.0)) & (nb > 1e-9 * max(nb.max(initial=0.0), 1.0))
    cos = np.sum(a * b, axis=-1) / np.where(ok, na * nb, 1.0)
    return np.where(ok, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))), np.nan)


def model_indices(motion, joint_names, what="clip", joint_map=None, parents=None, offsets=None,
                  max_angle=MAX_BONE_ANGLE):
    """Indices in ``motion`` of the model joints ``joint_names``, found by name (through
    ``joint_map``, rig name -> model name, if given).

    Checks, each refusing with a ``ValueError`` that names ``what`` and the joint: every
    model joint is there; the hierarchy: with the model's ``parents`` ``(J,)``, each
    joint's parent in the rig is the joint the model has as its parent (else, each
    joint's parent is a model joint); with the model's ``offsets`` ``(J, 3)``, the rest
    pose: each bone (offset) points within ``max_angle`` degrees of the model's. Bone
    lengths may differ: the model works on rotations."""
    names = mapped_names(motion.names, joint_map, what)
    missing = [n for n in joint_names if n not in names]
    if missing:
        if joint_map:
            unknown = [k for k in joint_map if k not in motion.names]
            hint = "check the joint map" + (f" (its names not in the file: {', '.join(unknown)})" if unknown else "")
        else:
            hint = "map the rig's joints onto the model's with --joint-map FILE (joint_map=)"
        raise ValueError(f"{what}: the skeleton lacks {len(missing)} of the model's {len(joint_names)} joints: "
                         f"{', '.join(missing)} (the file has: {', '.join(motion.names)}); {hint}")
    idx = [names.index(n) for n in joint_names]
    label = (lambda k: repr(joint_names[k]) + ("" if names[idx[k]] == motion.names[idx[k]] else f" ({motion.names[idx[k]]!r})"))
    if parents is None:
        try:
            model_skeleton(dataclasses.replace(motion, names=names), list(joint_names))
        except ValueError as e:
            raise ValueError(f"{what}: the hierarchy does not match the model's: {e}") from None
        return idx
    for k in range(1, len(idx)):
        want, have = idx[int(parents[k])], int(motion.parents[idx[k]])
        if have != want:
            raise ValueError(f"{what}: joint {label(k)}: its parent in the file is {motion.names[have]!r}, the model's "
                             f"is {joint_names[int(parents[k])]!r}; the model drives rigs of its own structure only "
                             "(retargeting between structures is out of scope)")
    if offsets is not None:
        angles = bone_angles(motion.offsets[idx], offsets)
        bad = np.flatnonzero(angles[1:] > max_angle)
        if bad.size:
            k = int(bad[0]) + 1
            raise ValueError(f"{what}: joint {label(k)}: its rest-pose bone points {angles[k]:.0f} degrees away from "
                             f"the model's (offset {np.round(motion.offsets[idx[k]], 4).tolist()} in the file, "
                             f"{np.round(np.asarray(offsets)[k], 4).tolist()} in the model; at most {max_angle:g} allowed): "
                             "the joint rotations would mean other poses; the rig needs the model's rest pose "
                             "(retargeting is out of scope)")
    return idx


def check_scale(factor, what="scale"):
    """``factor`` (units to cm) as a float: a finite number > 0, or a ``ValueError`` naming ``what``."""
    if not (validate.is_number(factor) and 0.0 < factor < np.inf):
        raise ValueError(f"{what}: expected a finite factor > 0, got {factor!r}")
    return float(factor)


def scale_motion(motion, factor):
    """``motion`` with its positions, offsets and End Sites multiplied by ``factor``
    (``motion`` itself for 1)."""
    factor = check_scale(factor)
    if factor == 1.0:
        return motion
    return dataclasses.replace(motion, names=list(motion.names), positions=motion.positions * factor,
                               offsets=motion.offsets * factor,
                               end_sites=[(p, np.asarray(o) * factor) for p, o in motion.end_sites])


# ----------------------------------------------------------------------------- placement


def ground(v):
    """``v`` ``(..., 3)`` with its height set to zero."""
    v = np.array(v, dtype=np.float64, copy=True)
    v[..., 1] = 0.0
    return v


def align_transform(past_root, past_rot, target_root, target_rot, transition):
    """The move of B that puts its target frames on A's path.

    B is turned about the vertical so that its first target frame has the heading of
    A's last past frame, and moved on the ground (its height kept) to where A's motion
    predicts the character after the ``transition + 1`` frames between them, going at
    constant acceleration from A's velocity to B's (turned):
    ``p = A[last] + (transition + 1) * (v_A + R v_B) / 2``.

    past_root ``(2, 3)``, past_rot ``(2, J, 4)``, target_root ``(2, 3)``, target_rot
    ``(2, J, 4)`` in world space. Returns ``(turn (4,), shift (3,))``: B's frames go to
    ``rotate(turn, p) + shift`` and their root rotation to ``turn * r``."""
    h_a = skeleton.heading(past_rot[-1, 0])
    h_b = skeleton.heading(target_rot[0, 0])
    turn = quat.normalize(quat.mul(h_a, quat.inv(h_b)))
    v_a = ground(past_root[-1] - past_root[-2])
    v_b = quat.rotate(turn, ground(target_root[1] - target_root[0]))
    dest = ground(past_root[-1]) + (transition + 1) * 0.5 * (v_a + v_b)
    shift = dest - quat.rotate(turn, ground(target_root[0]))
    return turn, shift


def place(root, rot, turn, shift):
    """Apply a move from :func:`align_transform` to frames ``(F, 3)``, ``(F, J, 4)``."""
    rot = np.array(rot, copy=True)
    rot[:, 0] = quat.mul(turn, rot[:, 0])
    return quat.rotate(turn, root) + shift, rot


def place_motion(motion, idx, turn, shift):
    """``motion``'s local ``(rotations (F, S, 4), positions (F, S, 3))`` with the model
    root moved as :func:`place` does."""
    root, rot = clip_arrays(motion, idx)
    root, rot = place(root, rot, turn, shift)
    return write_back(motion.rotations, motion.positions, motion.parents, idx, root, rot)


def write_back(base_rot, base_pos, parents, idx, root, rot):
    """Put model frames on the source skeleton.

    base_rot ``(F, S, 4)`` and base_pos ``(F, S, 3)``: local values of the S source
    joints, kept for the joints the model does not use. root ``(F, 3)`` and rot
    ``(F, J, 4)``: the model's frames (``rot[:, 0]`` the model root's *global*
    rotation, ``root`` its global position). The model root's local rotation and
    position are computed under its parent's global transform (by forward kinematics
    of ``base``), so a static or moving joint above it stays right.
    Returns ``(rotations (F, S, 4), positions (F, S, 3))``."""
    rotations = np.array(base_rot, dtype=np.float64, copy=True)
    positions = np.array(base_pos, dtype=np.float64, copy=True)
    rotations[:, idx[1:]] = rot[:, 1:]
    r = idx[0]
    p = parents[r]
    if p < 0:
        rotations[:, r] = rot[:, 0]
        positions[:, r] = root
    else:
        g_rot, g_pos = skeleton.forward_kinematics(rotations, positions, parents)
        rotations[:, r] = quat.inv_mul(g_rot[:, p], rot[:, 0])
        positions[:, r] = quat.rotate(quat.inv(g_rot[:, p]), root - g_pos[:, p])
    return quat.normalize(rotations), positions


def blend_source(a_rot, a_pos, b_rot, b_pos, n):
    """``n`` in-between frames of every source joint, from A's frame (``(S, 4)``,
    ``(S, 3)``) to B's: slerp and lerp at ``t = 1/(n+1) .. n/(n+1)``.
    Returns ``(rot (n, S, 4), pos (n, S, 3))``."""
    t = np.arange(1, n + 1)[:, None] / (n + 1.0)
    b_rot = quat.align_signs(b_rot, a_rot)
    rot = quat.slerp(np.broadcast_to(a_rot, (n,) + a_rot.shape), np.broadcast_to(b_rot, (n,) + b_rot.shape),
                     np.broadcast_to(t, (n, a_rot.shape[0])))
    pos = a_pos[None] * (1.0 - t[..., None]) + b_pos[None] * t[..., None]
    return quat.normalize(rot), pos


# ----------------------------------------------------------------------------- transitions


def generator(model, method="qtg", length=None):
    """``(fn, T)``: the function ``(past_root, past_rot, target_root, target_rot) -> (root, rot)``
    of ``method`` ('qtg': the model; 'interpolation', 'inertialization': the classical
    blends of :mod:`qtg_runtime.baselines`) and the number of frames ``T`` it makes
    (``length``, or the model's :attr:`transition_length` for None)."""
    if method not in METHODS:
        raise ValueError(f"method: unknown {method!r}; choose from {', '.join(METHODS)}")
    if length is not None and not (validate.is_whole(length) and length >= 1):
        raise ValueError(f"length: expected a whole number of frames >= 1, got {length!r}")
    T = model.transition_length if length is None else int(length)
    if method == "qtg":
        if length is None:
            return model.generate_transition, T
        if T != model.transition_length and "length" not in inspect.signature(model.generate_transition).parameters:
            raise ValueError(f"length={T}: this model makes transitions of {model.transition_length} frames only")
        return (lambda pr, pq, tr, tq: model.generate_transition(pr, pq, tr, tq, length=T)), T
    from . import baselines

    fn = baselines.METHODS[method]
    return (lambda pr, pq, tr, tq: fn(pr, pq, tr, tq, length=T)), T


def transition(model, a, a_frame, b, b_frame, place="align", method="qtg", length=None, a_idx=None, b_idx=None):
    """A transition from clip ``a`` to clip ``b``, both already at the model's rate and units.

    a, b: :class:`~qtg_runtime.bvh.Motion`; ``a_frame``: A's last past frame;
    ``b_frame``: B's first target frame (frame numbers at the model's rate); a_idx,
    b_idx: the model joints in each (:func:`model_indices`; found by name for None).
    Returns a dict: ``motion`` (the ``2 + T + 2`` frames on A's skeleton: A's past frames
    as they are, the generated frames, B's target frames moved), ``idx`` (the model joints
    in it), ``turn`` / ``shift`` (B's move), ``seconds`` (time in the generator),
    ``length`` (T) and ``context``: the ``(past_root, past_rot, target_root, target_rot)``
    the generator was given."""
    gen, T = generator(model, method, length)
    a_idx = a_idx if a_idx is not None else model_indices(a, model.joint_names, "A")
    b_idx = b_idx if b_idx is not None else model_indices(b, model.joint_names, "B")
    a_root, a_rot = clip_arrays(a, a_idx)
    b_root, b_rot = clip_arrays(b, b_idx)
    past = slice(a_frame - PAST + 1, a_frame + 1)
    target = slice(b_frame, b_frame + TARGET)
    past_root, past_rot = a_root[past], a_rot[past]
    target_root, target_rot = b_root[target], b_rot[target]
    if place == "align":
        turn, shift = align_transform(past_root, past_rot, target_root, target_rot, T)
    elif place == "keep":
        turn, shift = quat.identity(), np.zeros(3)
    else:
        raise ValueError(f"place: expected 'align' or 'keep', got {place!r}")
    target_root, target_rot = place_frames(target_root, target_rot, turn, shift)
    target_rot = quat.align_signs(target_rot, past_rot[-1:])  # nearest the last past frame, as the runtime does

    t0 = time.perf_counter()
    root, rot = gen(past_root, past_rot, target_root, target_rot)
    seconds = time.perf_counter() - t0
    root, rot = np.asarray(root, np.float64), quat.normalize(np.asarray(rot, np.float64))
    if root.shape != (T, 3) or rot.shape != (T, len(a_idx), 4):
        raise ValueError(f"{method} returned shapes {root.shape}, {rot.shape}; expected ({T}, 3), ({T}, {len(a_idx)}, 4)")

    # Source skeleton: past frames from A, target frames from B (moved), in-betweens blended.
    # On A's skeleton: A's bone lengths; B's local positions only where A has position channels.
    b_src_rot, b_src_pos = b.rotations[target], np.repeat(a.positions[a_frame][None], TARGET, 0)
    if b.names != a.names:
        # B has another skeleton with the model's joints: B's model joints go onto A's,
        # A's other joints are held from A's last past frame.
        b_src_rot = np.repeat(a.rotations[a_frame][None], TARGET, 0)
        b_src_rot[:, a_idx] = b.rotations[target][:, b_idx]
    else:
        moved = position_channels(a)
        b_src_pos[:, moved] = b.positions[target][:, moved]
    mid_rot, mid_pos = blend_source(a.rotations[a_frame], a.positions[a_frame], b_src_rot[0], b_src_pos[0], T)
    base_rot = np.concatenate([a.rotations[past], mid_rot, b_src_rot])
    base_pos = np.concatenate([a.positions[past], mid_pos, b_src_pos])
    all_root = np.concatenate([past_root, root, target_root])
    all_rot = np.concatenate([past_rot, rot, target_rot])
    out_rot, out_pos = write_back(base_rot, base_pos, a.parents, a_idx, all_root, all_rot)
    out_rot[:PAST] = a.rotations[past]  # the past frames exactly as in the file
    out_pos[:PAST] = a.positions[past]
    motion = dataclasses.replace(a, names=list(a.names), positions=out_pos, rotations=out_rot,
                                 frame_time=1.0 / model.fps)
    return dict(motion=motion, idx=a_idx, turn=turn, shift=shift, seconds=seconds, length=T,
                context=(past_root, past_rot, target_root, target_rot))


place_frames = place  # the name ``transition`` uses (its ``place`` argument shadows the function)


def position_channels(motion):
    """``(S,)`` bool: the joints of ``motion`` with position channels (the root only
    when ``motion.channels`` is None, as :func:`qtg_runtime.bvh.save` writes it)."""
    if motion.channels is None:
        return np.asarray(motion.parents) < 0
    return np.array([any(c.endswith("position") for c in chans) for chans in motion.channels])


def as_motion(clip, what):
    """``clip`` itself if it is a :class:`~qtg_runtime.bvh.Motion`, else the BVH file it names."""
    if isinstance(clip, bvh.Motion):
        bvh.check_frame_time(clip.frame_time, f"{what} frame_time")
        bvh.check_finite(clip, what)  # named by frame and joint here, not by an array index of the context later
        return clip
    if not isinstance(clip, (str, bytes, os.PathLike)):
        raise ValueError(f"{what}: expected a bvh.Motion or the path of a .bvh / .bvh.gz file, "
                         f"got {type(clip).__name__} {clip!r}")
    path = files.path_of(clip, what)
    if os.path.isdir(path):
        raise ValueError(f"{what} {path}: is a directory, not a BVH file")
    if not os.path.exists(path):
        raise ValueError(f"{what} {path}: no such file")
    return bvh.load(path)


def as_model(model):
    """``model`` itself if it is a model (it has ``generate_transition``, ``fps``,
    ``transition_length`` and ``joint_names``); the shipped
    model for None; the weight file a path names (``str``, ``bytes``, ``os.PathLike``),
    loaded; else a ``ValueError``."""
    if model is None:
        from . import default_model

        return default_model()
    if isinstance(model, (str, bytes, os.PathLike)):
        from .model import load_model

        return load_model(model)
    if not all(hasattr(model, k) for k in ("generate_transition", "fps", "transition_length", "joint_names")):
        raise ValueError(f"model: expected a qtg_runtime.Model or the path of a weight file (.npz), "
                         f"got {type(model).__name__} {model!r}")
    return model


def transition_between(clip_a, frame_a, clip_b, frame_b, model=None, place="align", length=None, method="qtg",
                       joint_map=None, scale=1.0):
    """A transition from clip A to clip B, as a clip ready for :func:`qtg_runtime.bvh.save`.

    clip_a, clip_b: :class:`~qtg_runtime.bvh.Motion` or paths of ``.bvh`` / ``.bvh.gz``
    files, any rate (resampled to the model's). frame_a: A's last past frame (the past is
    A's frames ``frame_a - 1, frame_a``); frame_b: B's first target frame (the target is
    ``frame_b, frame_b + 1``); frame numbers of the clips as they are, negative from the end.
    model: a :class:`~qtg_runtime.model.Model`, or the path of its weight file (the shipped
    one for None); place: 'align'
    (B turned about the vertical and moved on the ground to continue A's path, see
    :func:`align_transform`) or 'keep'; length: frames to generate (None: the model's
    ``transition_length``); method: 'qtg', 'interpolation' or 'inertialization';
    joint_map: ``{rig joint name: model joint name}`` for a rig of the model's structure
    under other names; scale: the factor from the clips' units to the model's (the shipped
    model works in cm: 100 for clips in metres, see :data:`UNITS`).

    Returns a :class:`~qtg_runtime.bvh.Motion` of ``2 + T + 2`` frames at the model's rate,
    on A's skeleton, names and units: A's two past frames, the ``T`` generated frames,
    B's two target frames (moved by ``place``). The model joints come from the
    generator; A's other joints are held from A (past), blended from A's last past frame
    to B's first target frame (generated), and B's (target, where B has them)."""
    model = as_model(model)
    scale = check_scale(scale)
    if joint_map is not None:
        joint_map = check_joint_map(joint_map)
    a, b = as_motion(clip_a, "clip_a"), as_motion(clip_b, "clip_b")
    ka = frame_at(frame_a, frame_scale(a, model.fps), resampled_length(a, model.fps), PAST - 1, 0, "frame_a", "clip_a")
    kb = frame_at(frame_b, frame_scale(b, model.fps), resampled_length(b, model.fps), 0, TARGET - 1, "frame_b", "clip_b")
    a = scale_motion(resample_motion(a, model.fps), scale)
    b = scale_motion(resample_motion(b, model.fps), scale)
    a_idx = model_indices(a, model.joint_names, "clip_a", joint_map, model.parents, model.offsets)
    b_idx = model_indices(b, model.joint_names, "clip_b", joint_map, model.parents, model.offsets)
    result = transition(model, a, ka, b, kb, place, method, length, a_idx, b_idx)
    return scale_motion(result["motion"], 1.0 / scale)
