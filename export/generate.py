"""``qtg generate``: a transition between two BVH clips, written as a BVH file.

    qtg generate --from A.bvh:FRAME --to B.bvh:FRAME --out OUT.bvh [--place align|keep]
    qtg generate --clip C.bvh --at FRAME --out OUT.bvh

Frames (0-based frame numbers of the file as it is, ``-1`` the last):

- ``--from A.bvh:FRAME``: the past context is A's frames ``FRAME-1`` and ``FRAME``
  (the 2 frames ending at FRAME; default FRAME: A's last frame).
- ``--to B.bvh:FRAME``: the target context is B's frames ``FRAME`` and ``FRAME+1``
  (the 2 frames starting at FRAME; default 0).
- ``--clip C.bvh --at FRAME``: past = C's frames ``FRAME-1, FRAME``; generated =
  ``FRAME+1 .. FRAME+T``; target = ``FRAME+T+1, FRAME+T+2`` (T = 30): the ground
  truth is C's frames ``FRAME-1 .. FRAME+T+2``, written beside OUT as
  ``OUT-stem.truth.bvh``.

The output has ``2 + T + 2`` frames at the model's frame rate (a clip at another
rate is resampled first, and FRAME is mapped to the nearest frame at the model's
rate) on the *source* skeleton (A's): the model's joints are found by name, the
model root's global rotation and position are turned back into local values under
its parent chain, and the joints the model does not use keep their source values:
A's in the past frames, B's in the target frames, and in the generated frames a
blend from A's last past frame to B's first target frame (slerp of the local
rotations, lerp of the local positions). When B's skeleton differs from A's (other
joints, another order), B's model joints are put on A's skeleton and A's other
joints are held from A's last past frame.

Placement (``--place``):

- ``align`` (default): B is turned about the vertical axis and moved on the ground
  (its height is kept) so that its first target frame has the heading of A's last
  past frame and stands where A's motion predicts the character will be after the
  ``T + 1`` frames between them, going at constant acceleration from A's velocity
  (last two past frames) to B's (first two target frames, turned with B):
  ``p = A[last] + (T + 1) * (v_A + R v_B) / 2``.
- ``keep``: both clips stay where they are in their files.

This module's top level imports only numpy, the standard library and
``qtg_runtime`` (and :mod:`qtg_export.dataset`, which imports no more), so
``qtg generate`` starts without torch; matplotlib is imported only for pictures.
"""

import os
import time

import numpy as np

from qtg_runtime import bvh, quat, skeleton

from . import dataset

METHODS = ("qtg", "interpolation", "inertialization")
PAST = 2
TARGET = 2


# ----------------------------------------------------------------------------- clips


def parse_spec(spec, default_frame, what):
    """``'A.bvh:FRAME'`` -> ``('A.bvh', FRAME)``; no ``:FRAME`` gives ``default_frame``."""
    path, sep, frame = spec.rpartition(":")
    if sep and frame.lstrip("-").isdigit() and path:
        return path, int(frame)
    if sep and path and not os.path.exists(spec):
        raise ValueError(f"{what} {spec!r}: FRAME must be an integer, got {frame!r} (use PATH:FRAME, e.g. walk.bvh:60)")
    return spec, default_frame


def load_clip(path, fps):
    """Load a ``.bvh`` / ``.bvh.gz`` file and resample it to ``fps``.

    Returns ``(motion, scale)``: the :class:`~qtg_runtime.bvh.Motion` at ``fps`` (every
    joint's local rotations slerped and local positions lerped) and ``fps / file fps``,
    the factor that maps the file's frame numbers to the resampled ones."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such file")
    motion = bvh.load(path)
    if motion.frames < 2:
        raise ValueError(f"{path}: {motion.frames} frame(s); a clip needs at least 2")
    return resample_motion(motion, fps), fps / dataset.nominal_fps(motion.frame_time)


def resample_motion(motion, fps):
    """``motion`` resampled to ``fps`` (itself when the rate already matches within 1e-3;
    the file's rate is :func:`qtg_export.dataset.nominal_fps` of its frame time)."""
    src_fps = dataset.nominal_fps(motion.frame_time)
    if abs(src_fps - fps) < 1e-3:
        return motion
    F, J = motion.positions.shape[:2]
    pos, rot = dataset.resample(motion.positions.reshape(F, J * 3), quat.unroll(motion.rotations, axis=0), src_fps, fps)
    return bvh.Motion(names=list(motion.names), parents=motion.parents, offsets=motion.offsets,
                      positions=pos.reshape(-1, J, 3), rotations=quat.normalize(rot), frame_time=1.0 / fps,
                      channels=motion.channels, end_sites=motion.end_sites)


def model_indices(motion, joint_names, path):
    """Indices in ``motion`` of the model's joints, by name; a ``ValueError`` naming
    the missing joints (and the file's) if any is absent, or if the model's
    hierarchy differs from the file's."""
    missing = [n for n in joint_names if n not in motion.names]
    if missing:
        raise ValueError(f"{path}: the skeleton lacks {len(missing)} of the model's {len(joint_names)} joints: "
                         f"{', '.join(missing)} (the file has: {', '.join(motion.names)}); "
                         "rename or retarget the joints to the model's names")
    try:
        idx, _, _ = dataset.model_skeleton(motion, list(joint_names))
    except ValueError as e:
        raise ValueError(f"{path}: the hierarchy does not match the model's: {e}") from None
    return idx


def model_arrays(motion, idx):
    """The model's view of a clip: root position ``(F, 3)`` and rotations ``(F, J, 4)``
    (``[:, 0]`` the model root's global rotation, by forward kinematics on the whole
    source skeleton; the others local), as :func:`qtg_export.dataset.clip_arrays`."""
    return dataset.clip_arrays(motion, idx)


def frame_number(frame, scale, frames, lo, hi, path, what):
    """The resampled frame for a file frame number ``frame`` (negative counts from the
    end), checked to lie in ``[lo, frames - 1 - hi]``; a ``ValueError`` names the range."""
    file_frames = int(round((frames - 1) / scale)) + 1
    f = frame + file_frames if frame < 0 else frame
    k = int(round(f * scale))
    if not (lo <= k <= frames - 1 - hi) or f < 0:
        first, last = int(np.ceil(lo / scale - 1e-9)), int(np.floor((frames - 1 - hi) / scale + 1e-9))
        raise ValueError(f"{path}: {what} frame {frame} is out of range: the clip has {file_frames} frames, "
                         f"{what} needs a frame in {first}..{last}")
    return k


# ----------------------------------------------------------------------------- placement


def _ground(v):
    v = np.array(v, dtype=np.float64, copy=True)
    v[..., 1] = 0.0
    return v


def align_transform(past_root, past_rot, target_root, target_rot, transition):
    """The move of B that puts its target frames on A's path (see the module notes).

    past_root ``(2, 3)``, past_rot ``(2, J, 4)``, target_root ``(2, 3)``, target_rot
    ``(2, J, 4)`` in world space. Returns ``(turn (4,), shift (3,))``: B's frames go to
    ``rotate(turn, p) + shift`` and their root rotation to ``turn * r``."""
    h_a = skeleton.heading(past_rot[-1, 0])
    h_b = skeleton.heading(target_rot[0, 0])
    turn = quat.normalize(quat.mul(h_a, quat.inv(h_b)))
    v_a = _ground(past_root[-1] - past_root[-2])
    v_b = quat.rotate(turn, _ground(target_root[1] - target_root[0]))
    dest = _ground(past_root[-1]) + (transition + 1) * 0.5 * (v_a + v_b)
    shift = dest - quat.rotate(turn, _ground(target_root[0]))
    return turn, shift


def place(root, rot, turn, shift):
    """Apply a move from :func:`align_transform` to frames ``(F, 3)``, ``(F, J, 4)``."""
    rot = np.array(rot, copy=True)
    rot[:, 0] = quat.mul(turn, rot[:, 0])
    return quat.rotate(turn, root) + shift, rot


def place_motion(motion, idx, turn, shift):
    """``motion`` (source skeleton) with the model root moved as :func:`place` does."""
    root, rot = model_arrays(motion, idx)
    root, rot = place(root, rot, turn, shift)
    return write_back(motion.rotations, motion.positions, motion.parents, idx, root, rot)


# ----------------------------------------------------------------------------- source skeleton


def write_back(base_rot, base_pos, parents, idx, root, rot):
    """Put model frames on the source skeleton.

    base_rot ``(F, S, 4)`` and base_pos ``(F, S, 3)``: local values of the S source
    joints, kept for the joints the model does not use. root ``(F, 3)`` and rot
    ``(F, J, 4)``: the model's frames (``rot[:, 0]`` the model root's *global*
    rotation, ``root`` its global position). The model root's local rotation and
    position are computed under its parent's global transform (by forward kinematics
    of ``base``), so a static or moving joint above it (``joint_Root``) stays right.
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
    b_rot = np.where(np.sum(a_rot * b_rot, axis=-1, keepdims=True) < 0.0, -b_rot, b_rot)
    rot = quat.slerp(np.broadcast_to(a_rot, (n,) + a_rot.shape), np.broadcast_to(b_rot, (n,) + b_rot.shape),
                     np.broadcast_to(t, (n, a_rot.shape[0])))
    pos = a_pos[None] * (1.0 - t[..., None]) + b_pos[None] * t[..., None]
    return quat.normalize(rot), pos


# ----------------------------------------------------------------------------- generation


def generator(model, method):
    """The function ``(past_root, past_rot, target_root, target_rot) -> (root, rot)`` of
    ``method``: 'qtg' (the model) or a classical baseline of :mod:`qtg_runtime.baselines`."""
    if method == "qtg":
        return model.generate_transition
    from qtg_runtime import baselines

    fn = getattr(baselines, method, None)
    if fn is None:
        raise ValueError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    T = model.transition_length
    return lambda pr, pq, tr, tq: fn(pr, pq, tr, tq, length=T)


def transition(model, a, a_frame, b, b_frame, place_mode="align", method="qtg", a_idx=None, b_idx=None):
    """Generate a transition from clip ``a`` to clip ``b`` (both already at the model's rate).

    a, b: :class:`~qtg_runtime.bvh.Motion`; ``a_frame``: A's last past frame;
    ``b_frame``: B's first target frame (resampled frame numbers). Returns a dict:
    ``motion`` (the ``2 + T + 2`` frames on A's skeleton), ``idx`` (the model joints in
    it), ``turn`` / ``shift`` (B's move), ``seconds`` (time in the generator) and
    ``context``: the ``(past_root, past_rot, target_root, target_rot)`` it was given."""
    T = model.transition_length
    a_idx = a_idx if a_idx is not None else model_indices(a, model.joint_names, "A")
    b_idx = b_idx if b_idx is not None else model_indices(b, model.joint_names, "B")
    a_root, a_rot = model_arrays(a, a_idx)
    b_root, b_rot = model_arrays(b, b_idx)
    past = slice(a_frame - PAST + 1, a_frame + 1)
    target = slice(b_frame, b_frame + TARGET)
    past_root, past_rot = a_root[past], a_rot[past]
    target_root, target_rot = b_root[target], b_rot[target]
    if place_mode == "align":
        turn, shift = align_transform(past_root, past_rot, target_root, target_rot, T)
    elif place_mode == "keep":
        turn, shift = quat.identity(), np.zeros(3)
    else:
        raise ValueError(f"--place must be 'align' or 'keep', got {place_mode!r}")
    target_root, target_rot = place(target_root, target_rot, turn, shift)
    # Sign the target quaternions nearest the last past frame (the runtime does too).
    target_rot = np.where(np.sum(target_rot[:1] * past_rot[-1:], -1, keepdims=True) < 0, -target_rot, target_rot)

    gen = generator(model, method)
    t0 = time.perf_counter()
    root, rot = gen(past_root, past_rot, target_root, target_rot)
    seconds = time.perf_counter() - t0
    root, rot = np.asarray(root, np.float64), quat.normalize(np.asarray(rot, np.float64))
    if root.shape != (T, 3) or rot.shape != (T, len(a_idx), 4):
        raise ValueError(f"{method} returned shapes {root.shape}, {rot.shape}; expected ({T}, 3), ({T}, {len(a_idx)}, 4)")

    # Source skeleton: past frames from A, target frames from B (moved), in-betweens blended.
    b_src_rot, b_src_pos = b.rotations[target], b.positions[target]
    if b.names != a.names:
        # B has another skeleton with the model's joints: map B's model joints onto A's,
        # A's other joints held from A's last past frame.
        b_src_rot = np.repeat(a.rotations[a_frame][None], TARGET, 0)
        b_src_pos = np.repeat(a.positions[a_frame][None], TARGET, 0)
        b_src_rot[:, a_idx] = b.rotations[target][:, b_idx]
    mid_rot, mid_pos = blend_source(a.rotations[a_frame], a.positions[a_frame], b_src_rot[0], b_src_pos[0], T)
    base_rot = np.concatenate([a.rotations[past], mid_rot, b_src_rot])
    base_pos = np.concatenate([a.positions[past], mid_pos, b_src_pos])
    all_root = np.concatenate([past_root, root, target_root])
    all_rot = np.concatenate([past_rot, rot, target_rot])
    out_rot, out_pos = write_back(base_rot, base_pos, a.parents, a_idx, all_root, all_rot)
    out_rot[:PAST] = a.rotations[past]  # the past frames exactly as in the file
    out_pos[:PAST] = a.positions[past]
    motion = bvh.Motion(names=list(a.names), parents=a.parents, offsets=a.offsets, positions=out_pos,
                        rotations=out_rot, frame_time=1.0 / model.fps, channels=a.channels, end_sites=a.end_sites)
    return dict(motion=motion, idx=a_idx, turn=turn, shift=shift, seconds=seconds,
                context=(past_root, past_rot, target_root, target_rot))


def joint_positions(motion, idx):
    """Global positions ``(F, J, 3)`` of the joints ``idx`` of ``motion`` (FK on the whole skeleton)."""
    return skeleton.global_positions(motion.rotations, motion.positions, motion.parents)[:, idx]


def mean_joint_error(motion, truth, idx, frames=slice(PAST, -TARGET)):
    """Mean over the generated frames and the model joints of the distance (file units,
    cm here) between the joints of ``motion`` and ``truth``."""
    from qtg_runtime import metrics

    return float(metrics.mpjpe_cm(joint_positions(motion, idx)[frames], joint_positions(truth, idx)[frames]).mean())


def model_parents(motion, idx):
    """Parents ``(J,)`` of the model joints ``idx`` among themselves (root -1)."""
    return np.array([-1] + [idx.index(motion.parents[j]) for j in idx[1:]])


def phases(transition_length):
    """Labels of the ``2 + T + 2`` frames: 'past', 'generated', 'target'."""
    return ["past"] * PAST + ["generated"] * transition_length + ["target"] * TARGET


# ----------------------------------------------------------------------------- files


def truth_path(out):
    """``OUT.bvh`` -> ``OUT.truth.bvh`` (and ``.bvh.gz`` -> ``.truth.bvh.gz``)."""
    out = os.fspath(out)
    for ext in (".bvh.gz", ".bvh"):
        if out.endswith(ext):
            return out[: -len(ext)] + ".truth" + ext
    return out + ".truth.bvh"


def check_outputs(outputs, inputs, force):
    """Refuse to write over an input file (ever) or an existing file (unless ``force``)."""
    real_inputs = {os.path.realpath(p) for p in inputs}
    seen = set()
    for what, path in outputs:
        real = os.path.realpath(path)
        if real in real_inputs:
            raise ValueError(f"{what} {path} is an input file; it is never overwritten, choose another output name")
        if real in seen:
            raise ValueError(f"{what} {path} is named twice among the outputs")
        seen.add(real)
        if os.path.exists(path) and not force:
            raise ValueError(f"{what} {path} exists; pass --force to overwrite it")
        if os.path.isdir(path):
            raise ValueError(f"{what} {path} is a folder")


def _check_suffix(path, suffixes, what):
    if path is not None and not path.lower().endswith(suffixes):
        raise ValueError(f"{what} {path}: expected a name ending in {' or '.join(suffixes)}")


def _makedirs(path):
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)


def load_model(path=None):
    """The NumPy model (the shipped one for None)."""
    import qtg_runtime

    return qtg_runtime.load_model(path)


# ----------------------------------------------------------------------------- command


def add_generate_arguments(p):
    p.description = ("Generate the T in-between frames of a transition between two BVH clips (or inside one clip, "
                     "with its ground truth) and write them as a BVH file on the source skeleton.")
    p.epilog = ("FRAME numbers are 0-based frames of the file (negative: from the end). --from A:F takes A's frames "
                "F-1, F as the past; --to B:F takes B's frames F, F+1 as the target; --clip C --at F takes C's "
                "frames F-1, F as the past and F+T+1, F+T+2 as the target.")
    src = p.add_argument_group("source")
    src.add_argument("--from", dest="src", metavar="A.bvh[:FRAME]", help="past clip and its last past frame (default: its last frame)")
    src.add_argument("--to", dest="dst", metavar="B.bvh[:FRAME]", help="target clip and its first target frame (default 0)")
    src.add_argument("--clip", metavar="C.bvh", help="one clip: a transition inside it, with the ground truth")
    src.add_argument("--at", type=int, metavar="FRAME", help="with --clip: the last past frame")
    p.add_argument("--out", required=True, metavar="OUT.bvh", help="output BVH (.bvh or .bvh.gz)")
    p.add_argument("--place", choices=["align", "keep"], default="align",
                   help="align (default): move B's target onto A's path; keep: leave both clips where they are")
    p.add_argument("--method", choices=METHODS, default="qtg", help="qtg (default) or a classical baseline")
    p.add_argument("--model", metavar="MODEL.npz", help="NumPy model file (default: the shipped model)")
    p.add_argument("--png", metavar="OUT.png", help="also draw a strip of the transition (side and top views)")
    p.add_argument("--gif", metavar="OUT.gif", help="also write the transition played back as an animated GIF")
    p.add_argument("--every", type=int, default=5, help="in the strip, draw a still every N generated frames (default 5)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files (never an input file)")


def from_files(model, a_path, a_frame, b_path=None, b_frame=0, place_mode="align", method="qtg", within=False,
               baselines=()):
    """Load the clips and generate a transition, as ``qtg generate`` does.

    ``within=False``: past = A's file frames ``a_frame - 1, a_frame``, target = B's
    ``b_frame, b_frame + 1``. ``within=True``: one clip, ``b_path`` and ``b_frame``
    unused, past = ``a_frame - 1, a_frame``, target = ``a_frame + T + 1, a_frame + T + 2``,
    placement 'keep', and the ground truth is returned. Frame numbers are the
    file's (negative: from the end). For each method in ``baselines`` (and
    ``method``) with a ground truth, ``errors[method]`` is the mean joint position
    error (cm) over the generated frames. Returns the dict of :func:`transition`
    plus ``A``, ``B``, ``a_frame``, ``b_frame`` (resampled frames), ``a_scale``,
    ``b_scale``, ``place``, ``gap_cm``, ``truth`` (a Motion or None), ``errors``."""
    T = model.transition_length
    A, a_scale = load_clip(a_path, model.fps)
    a_idx = model_indices(A, model.joint_names, a_path)
    if within:
        B, b_scale, b_idx = A, a_scale, a_idx
        a_frame = frame_number(a_frame, a_scale, A.frames, PAST - 1, T + TARGET, a_path, "--at")
        b_frame = a_frame + T + 1
        place_mode = "keep"
    else:
        B, b_scale = load_clip(b_path, model.fps)
        b_idx = model_indices(B, model.joint_names, b_path)
        a_frame = frame_number(a_frame, a_scale, A.frames, PAST - 1, 0, a_path, "--from")
        b_frame = frame_number(b_frame, b_scale, B.frames, 0, TARGET - 1, b_path, "--to")
    result = transition(model, A, a_frame, B, b_frame, place_mode, method, a_idx, b_idx)
    root = joint_positions(result["motion"], a_idx)[:, 0]
    result.update(A=A, B=B, a_frame=a_frame, b_frame=b_frame, a_scale=a_scale, b_scale=b_scale, place=place_mode,
                  gap_cm=float(np.linalg.norm(_ground(root[PAST + T] - root[PAST - 1]))), truth=None, errors={})
    if within:
        window = slice(a_frame - PAST + 1, b_frame + TARGET)
        truth = bvh.Motion(names=list(A.names), parents=A.parents, offsets=A.offsets, positions=A.positions[window],
                           rotations=A.rotations[window], frame_time=1.0 / model.fps, channels=A.channels,
                           end_sites=A.end_sites)
        result["truth"] = truth
        for m in (method,) + tuple(x for x in baselines if x != method):
            out = result["motion"] if m == method else transition(model, A, a_frame, B, b_frame, "keep", m, a_idx, b_idx)["motion"]
            result["errors"][m] = mean_joint_error(out, truth, a_idx)
    return result


def picture_rows(result, method="qtg"):
    """``(label, joint positions (F, J, 3))`` rows for :mod:`qtg_export.plot`, and the parents."""
    idx = result["idx"]
    label = "QTG" if method == "qtg" else method
    rows = [(f"{label} (generated)", joint_positions(result["motion"], idx))]
    if result["truth"] is not None:
        rows.append(("ground truth", joint_positions(result["truth"], idx)))
    return rows, model_parents(result["A"], idx)


def run_generate(a):
    if a.clip is not None:
        if a.src or a.dst:
            raise ValueError("use either --clip/--at or --from/--to, not both")
        if a.at is None:
            raise ValueError("--clip needs --at FRAME (the last past frame)")
    elif not (a.src and a.dst):
        raise ValueError("give --from A.bvh[:FRAME] and --to B.bvh[:FRAME], or --clip C.bvh --at FRAME")
    elif a.at is not None:
        raise ValueError("--at goes with --clip; with --from/--to put the frames after the paths (A.bvh:FRAME)")
    if a.every < 1:
        raise ValueError(f"--every must be at least 1, got {a.every}")
    _check_suffix(a.out, (".bvh", ".bvh.gz"), "--out")
    _check_suffix(a.png, (".png",), "--png")
    _check_suffix(a.gif, (".gif",), "--gif")
    within = a.clip is not None
    if within:
        a_path, a_frame, b_path, b_frame = a.clip, a.at, a.clip, None
    else:
        a_path, a_frame = parse_spec(a.src, -1, "--from")
        b_path, b_frame = parse_spec(a.dst, 0, "--to")
    for path in (a_path, b_path):
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{path}: no such file")
    outputs = [("--out", a.out)] + ([("ground truth", truth_path(a.out))] if within else [])
    outputs += [(k, v) for k, v in (("--png", a.png), ("--gif", a.gif)) if v]
    check_outputs(outputs, [a_path, b_path], a.force)

    model = load_model(a.model)
    T = model.transition_length
    r = from_files(model, a_path, a_frame, b_path, b_frame, a.place, a.method, within, baselines=METHODS)
    motion = r["motion"]
    _makedirs(a.out)
    bvh.save(a.out, motion)
    print(f"wrote {a.out}: {motion.frames} frames at {model.fps:g} fps on the skeleton of {a_path} "
          f"({len(r['A'].names)} joints, {len(r['idx'])} driven by the model)")
    print(f"  past:      {a_path} frames {r['a_frame'] - 1}-{r['a_frame']}" + _rate_note(r["a_scale"]))
    print(f"  generated: {T} frames by {a.method} in {r['seconds'] * 1e3:.2f} ms (a first call, set-up included; "
          "warm timings: qtg demo, qtg bench)")
    print(f"  target:    {b_path} frames {r['b_frame']}-{r['b_frame'] + 1}" + _rate_note(r["b_scale"]))
    if r["place"] == "align":
        angle = np.degrees(2 * np.arctan2(r["turn"][2], r["turn"][0]))
        angle = (angle + 180.0) % 360.0 - 180.0
        print(f"  placement: align: B turned {angle:+.1f} deg about the vertical and moved so that its first target "
              f"frame is {r['gap_cm']:.1f} cm on from A's last past frame")
    else:
        print(f"  placement: keep: both clips where they are (first target frame {r['gap_cm']:.1f} cm from the last past frame)")
    if within:
        bvh.save(truth_path(a.out), r["truth"])
        print(f"wrote {truth_path(a.out)}: the ground truth, {a_path} frames {r['a_frame'] - 1}-{r['b_frame'] + 1}")
        print(f"mean joint position error over the {T} generated frames, {len(r['idx'])} joints, against the ground truth:")
        for m, e in r["errors"].items():
            print(f"  {m:16s} {e:7.2f} cm")

    if a.png or a.gif:
        from . import plot

        rows, parents = picture_rows(r, a.method)
        title = _title(a_path, r["a_frame"], b_path, r["b_frame"], within)
        if a.png:
            _makedirs(a.png)
            plot.strip(a.png, rows, parents, phases(T), every=a.every, title=title)
            print(f"wrote {a.png}")
        if a.gif:
            _makedirs(a.gif)
            plot.animate(a.gif, rows, parents, phases(T), fps=model.fps, title=title)
            print(f"wrote {a.gif}")
    return 0


def _rate_note(scale):
    return "" if abs(scale - 1.0) < 1e-6 else f" (frames at {1.0 / scale:g}x the file's rate; file frames x {scale:.4g})"


def _title(a_path, a_frame, b_path, b_frame, within):
    name = lambda p: os.path.basename(p).replace(".bvh.gz", "").replace(".bvh", "")  # noqa: E731
    if within:
        return f"{name(a_path)}: transition after frame {a_frame}"
    return f"{name(a_path)} (frame {a_frame})  to  {name(b_path)} (frame {b_frame})"
