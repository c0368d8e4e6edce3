"""``qtg generate``: a transition between two BVH clips, written as a BVH file.

    qtg generate --from A.bvh:FRAME --to B.bvh:FRAME --out OUT.bvh [--place align|keep]
    qtg generate --clip C.bvh --at FRAME --out OUT.bvh
    qtg generate --pairs LIST --out FOLDER [--jobs N]   (many: see qtg_export.pairs)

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
rate; messages give the file's own frame numbers) on the *source* skeleton (A's):
the model's joints are found by name (through ``--joint-map``), the model root's
global rotation and position are turned back into local values under its parent
chain, and the joints the model does not use keep their source values: A's in the
past frames, B's in the target frames, and in the generated frames a blend from A's
last past frame to B's first target frame (slerp of the local rotations, lerp of the
local positions). When B's skeleton differs from A's (other joints, another order),
B's model joints are put on A's skeleton and A's other joints are held from A's last
past frame. ``--length N`` generates N frames instead of the model's T.

Other rigs: ``--joint-map FILE`` (JSON ``{rig joint name: model joint name}``) drives
a rig of the model's structure under other names; its parent chain and rest pose
(each bone's direction within 20 degrees of the model's) are checked, bone lengths
may differ. ``--units m|inch|...`` or ``--scale FACTOR`` converts the files' lengths
to the model's centimetres on the way in and back on the way out. Retargeting
between different structures is out of scope.

The clip <-> model conversion, the placement and the write-back live in
:mod:`qtg_runtime.rig` (``qtg_runtime.transition_between`` is the one-call form).

Placement (``--place``):

- ``align`` (default): B is turned about the vertical axis and moved on the ground
  (its height is kept) so that its first target frame has the heading of A's last
  past frame and stands where A's motion predicts the character will be after the
  ``T + 1`` frames between them, going at constant acceleration from A's velocity
  (last two past frames) to B's (first two target frames, turned with B):
  ``p = A[last] + (T + 1) * (v_A + R v_B) / 2``.
- ``keep``: both clips stay where they are in their files.

This module's top level imports only numpy, the standard library, ``qtg_runtime``
and :mod:`qtg_export.paths` (the checks of inputs and outputs, standard library only),
so ``qtg generate`` starts without torch; matplotlib is imported only for pictures.
"""

import gzip
import os

import numpy as np

from qtg_runtime import bvh, rig, skeleton
from qtg_runtime.rig import (METHODS, UNITS, align_transform, blend_source, place, place_motion,  # noqa: F401
                             resample_motion, write_back)
from qtg_runtime.space import PAST, TARGET

from .paths import check_input, check_outputs, check_suffix, write_output

model_arrays = rig.clip_arrays  # the model's view of a clip: root (F, 3), rotations (F, J, 4)
generator = rig.generator


# ----------------------------------------------------------------------------- clips


def parse_spec(spec, default_frame, what):
    """``'A.bvh:FRAME'`` -> ``('A.bvh', FRAME)``; no ``:FRAME`` gives ``default_frame``."""
    path, sep, frame = spec.rpartition(":")
    if sep and frame.lstrip("-").isdigit() and frame.lstrip("-").isascii() and path:
        return path, int(frame)
    if sep and path and not os.path.exists(spec):
        raise ValueError(f"{what} {spec!r}: FRAME must be an integer, got {frame!r} (use PATH:FRAME, e.g. walk.bvh:60)")
    return spec, default_frame


def load_clip(path, fps, scale=1.0):
    """Load a ``.bvh`` / ``.bvh.gz`` file, resample it to ``fps`` and multiply its lengths by ``scale``.

    Returns ``(motion, frame_scale)``: the :class:`~qtg_runtime.bvh.Motion` at ``fps``
    (every joint's local rotations slerped and local positions lerped) and
    ``fps / file fps``, the factor that maps the file's frame numbers to the resampled ones."""
    path = os.fspath(path)
    check_input(path, "clip")
    motion = bvh.load(path)
    if motion.frames < 2:
        raise ValueError(f"{path}: {motion.frames} frame(s); a clip needs at least 2")
    try:
        resampled = rig.resample_motion(motion, fps)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    return rig.scale_motion(resampled, scale), rig.frame_scale(motion, fps)


def model_indices(motion, joint_names, path, joint_map=None, model=None):
    """Indices in ``motion`` of the model's joints, by name (through ``joint_map``); with
    ``model``, the parent chain and the rest pose are checked too
    (:func:`qtg_runtime.rig.model_indices`). A ``ValueError`` naming the file."""
    if model is None:
        return rig.model_indices(motion, joint_names, path, joint_map)
    return rig.model_indices(motion, joint_names, path, joint_map, model.parents, model.offsets)


def frame_number(frame, scale, frames, lo, hi, path, what):
    """The resampled frame for a file frame number ``frame`` (negative counts from the
    end), checked to lie in ``[lo, frames - 1 - hi]``; a ``ValueError`` names the range."""
    return rig.frame_at(frame, scale, frames, lo, hi, what, path)


def transition(model, a, a_frame, b, b_frame, place_mode="align", method="qtg", a_idx=None, b_idx=None, length=None):
    """:func:`qtg_runtime.rig.transition` (clips at the model's rate, resampled frame numbers)."""
    return rig.transition(model, a, a_frame, b, b_frame, place_mode, method, length, a_idx, b_idx)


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
    """``OUT.bvh`` -> ``OUT.truth.bvh`` (and ``.bvh.gz`` -> ``.truth.bvh.gz``, any case)."""
    out = os.fspath(out)
    for ext in (".bvh.gz", ".bvh"):
        if out.lower().endswith(ext):
            return out[: -len(ext)] + ".truth" + out[-len(ext):]
    return out + ".truth.bvh"


def save_bvh(path, motion, what="--out"):
    """Write ``motion`` to ``path`` atomically, gzip-compressed when the name ends in
    ``.gz`` (any case)."""
    path = os.fspath(path)

    def write():
        data = bvh.dumps(motion).encode("utf-8")
        if path.lower().endswith(".gz"):
            data = gzip.compress(data, mtime=0)
        bvh.atomic_write_bytes(path, data)

    write_output(path, what, write)


def load_model(path=None):
    """The NumPy model (the shipped one for None)."""
    import qtg_runtime

    if path is not None:
        check_input(path, "--model")
    return qtg_runtime.load_model(path)


def file_frames(k0, k1, scale):
    """The file's frame numbers of the resampled frames ``k0 .. k1``, as text: ``'59-60'``
    at the file's rate, else e.g. ``'236, 240 (120 fps file, resampled to 30 fps)'``."""
    a, b = rig.file_frame(k0, scale), rig.file_frame(k1, scale)
    fmt = lambda f: f"{f:.0f}" if abs(f - round(f)) < 1e-6 else f"{f:.2f}"  # noqa: E731
    if abs(scale - 1.0) < 1e-6:
        return f"{fmt(a)}-{fmt(b)}"
    sep = ", " if k1 - k0 == 1 else "-"
    return f"{fmt(a)}{sep}{fmt(b)}"


def _rate_note(scale, fps):
    return "" if abs(scale - 1.0) < 1e-6 else f" (a {fps / scale:g} fps file, resampled to {fps:g} fps)"


# ----------------------------------------------------------------------------- command


def add_generate_arguments(p):
    p.description = ("Generate the T in-between frames of a transition between two BVH clips (or inside one clip, "
                     "with its ground truth) and write them as a BVH file on the source skeleton.")
    p.epilog = ("FRAME numbers are 0-based frames of the file (negative: from the end), at the file's own rate. "
                "--from A:F takes A's frames F-1, F as the past; --to B:F takes B's frames F, F+1 as the target; "
                "--clip C --at F takes C's frames F-1, F as the past and F+T+1, F+T+2 as the target (at the model's "
                "rate: a 120 fps file's frames F-4, F and F+4(T+1), F+4(T+2)). Another rig of the model's structure "
                "(same joints, parents and rest-pose bone directions; other names, bone lengths or units) is driven "
                "with --joint-map and --units; retargeting between other structures is out of scope.")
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
    p.add_argument("--length", type=int, metavar="N", help="frames to generate (default: the model's transition length)")
    p.add_argument("--joint-map", dest="joint_map", metavar="FILE.json",
                   help="JSON object {rig joint name: model joint name}, for a rig of the model's structure under "
                        "other names (checked: parent chain and rest-pose bone directions)")
    units = p.add_mutually_exclusive_group()
    units.add_argument("--units", choices=sorted(UNITS), help="the files' length unit (default cm, the model's)")
    units.add_argument("--scale", type=float, metavar="FACTOR",
                       help="multiply the files' lengths by FACTOR to get the model's cm (the output is divided back)")
    p.add_argument("--png", metavar="OUT.png", help="also draw a strip of the transition (side and top views)")
    p.add_argument("--gif", metavar="OUT.gif", help="also write the transition played back as an animated GIF")
    p.add_argument("--every", type=int, default=5, help="in the strip, draw a still every N generated frames (default 5)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files (never an input file)")
    batch = p.add_argument_group("many transitions")
    batch.add_argument("--pairs", metavar="LIST", help="a text file of lines 'A.bvh:FRAME B.bvh:FRAME [OUT.bvh]': "
                                                     "make them all, batched, into the folder --out")
    batch.add_argument("--jobs", type=int, default=1, metavar="N", help="with --pairs: N processes (default 1)")


def from_files(model, a_path, a_frame, b_path=None, b_frame=0, place_mode="align", method="qtg", within=False,
               baselines=(), length=None, joint_map=None, scale=1.0):
    """Load the clips and generate a transition, as ``qtg generate`` does.

    ``within=False``: past = A's file frames ``a_frame - 1, a_frame``, target = B's
    ``b_frame, b_frame + 1``. ``within=True``: one clip, ``b_path`` and ``b_frame``
    unused, past = ``a_frame - 1, a_frame``, target = ``a_frame + T + 1, a_frame + T + 2``
    (at the model's rate), placement 'keep', and the ground truth is returned. Frame
    numbers are the file's (negative: from the end). ``length``: T (None: the model's);
    ``joint_map``: rig name -> model name; ``scale``: file units -> the model's. For each
    method in ``baselines`` (and ``method``) with a ground truth, ``errors[method]`` is the
    mean joint position error (model units, cm) over the generated frames. Returns the
    dict of :func:`qtg_runtime.rig.transition` (``motion`` in the file's units) plus
    ``A``, ``B`` (at the model's rate and units), ``a_frame``, ``b_frame`` (resampled
    frames), ``a_scale``, ``b_scale`` (model rate / file rate), ``place``, ``gap_cm``,
    ``truth`` (a Motion in the file's units, or None), ``errors``."""
    _, T = rig.generator(model, method, length)
    A, a_scale = load_clip(a_path, model.fps, scale)
    a_idx = model_indices(A, model.joint_names, a_path, joint_map, model)
    if within:
        B, b_scale, b_idx = A, a_scale, a_idx
        a_frame = frame_number(a_frame, a_scale, A.frames, PAST - 1, T + TARGET, a_path, "--at")
        b_frame = a_frame + T + 1
        place_mode = "keep"
    else:
        B, b_scale = load_clip(b_path, model.fps, scale)
        b_idx = model_indices(B, model.joint_names, b_path, joint_map, model)
        a_frame = frame_number(a_frame, a_scale, A.frames, PAST - 1, 0, a_path, "--from")
        b_frame = frame_number(b_frame, b_scale, B.frames, 0, TARGET - 1, b_path, "--to")
    result = transition(model, A, a_frame, B, b_frame, place_mode, method, a_idx, b_idx, length)
    root = joint_positions(result["motion"], a_idx)[:, 0]
    result.update(A=A, B=B, a_frame=a_frame, b_frame=b_frame, a_scale=a_scale, b_scale=b_scale, place=place_mode,
                  gap_cm=float(np.linalg.norm(rig.ground(root[PAST + T] - root[PAST - 1]))), truth=None, errors={})
    if within:
        window = slice(a_frame - PAST + 1, b_frame + TARGET)
        truth = bvh.Motion(names=list(A.names), parents=A.parents, offsets=A.offsets, positions=A.positions[window],
                           rotations=A.rotations[window], frame_time=1.0 / model.fps, channels=A.channels,
                           end_sites=A.end_sites)
        for m in (method,) + tuple(x for x in baselines if x != method):
            out = result["motion"] if m == method else transition(model, A, a_frame, B, b_frame, "keep", m, a_idx, b_idx,
                                                                 length)["motion"]
            result["errors"][m] = mean_joint_error(out, truth, a_idx)
        result["truth"] = rig.scale_motion(truth, 1.0 / scale)
    result["motion"] = rig.scale_motion(result["motion"], 1.0 / scale)
    return result


def picture_rows(result, method="qtg"):
    """``(label, joint positions (F, J, 3))`` rows for :mod:`qtg_export.plot`, and the parents."""
    idx = result["idx"]
    label = "QTG" if method == "qtg" else method
    rows = [(f"{label} (generated)", joint_positions(result["motion"], idx))]
    if result["truth"] is not None:
        rows.append(("ground truth", joint_positions(result["truth"], idx)))
    return rows, model_parents(result["A"], idx)


def _check_arguments(a):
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
    if a.length is not None and a.length < 1:
        raise ValueError(f"--length must be at least 1 frame, got {a.length}")
    if a.scale is not None and not (np.isfinite(a.scale) and a.scale > 0):
        raise ValueError(f"--scale must be a finite factor > 0, got {a.scale}")
    check_suffix(a.out, (".bvh", ".bvh.gz"), "--out")
    check_suffix(a.png, (".png",), "--png")
    check_suffix(a.gif, (".gif",), "--gif")


def confidence_note(model, context, length):
    """One line on the safety gate's weight on the learned correction for this context
    (1: the model's transition, 0: interpolation)."""
    if not model.has_gate:
        return "safety gate: none in this model (its correction is always applied in full)"
    _, _, conf = model.generate_transition(*context, length=length, return_confidence=True)
    c = float(np.asarray(conf).reshape(-1)[0])
    return (f"safety gate: confidence {c:.2f} (the learned correction is applied at {c:.0%}; "
            "0 would be interpolation)")


def run_generate(a):
    if a.pairs:
        from . import pairs

        return pairs.run_pairs(a)
    if a.jobs != 1:
        raise ValueError("--jobs goes with --pairs")
    _check_arguments(a)
    scale = a.scale if a.scale is not None else UNITS[a.units or "cm"]
    within = a.clip is not None
    if within:
        a_path, a_frame, b_path, b_frame = a.clip, a.at, a.clip, None
    else:
        a_path, a_frame = parse_spec(a.src, -1, "--from")
        b_path, b_frame = parse_spec(a.dst, 0, "--to")
    check_input(a_path, "--clip" if within else "--from")
    check_input(b_path, "--clip" if within else "--to")
    outputs = [("--out", a.out)] + ([("ground truth", truth_path(a.out))] if within else [])
    outputs += [(k, v) for k, v in (("--png", a.png), ("--gif", a.gif)) if v]
    inputs = [("--clip", a_path)] if within else [("--from", a_path), ("--to", b_path)]
    check_outputs(outputs, inputs + [("--model", a.model), ("--joint-map", a.joint_map)], a.force)
    joint_map = rig.load_joint_map(a.joint_map) if a.joint_map else None

    model = load_model(a.model)
    r = from_files(model, a_path, a_frame, b_path, b_frame, a.place, a.method, within, baselines=METHODS,
                   length=a.length, joint_map=joint_map, scale=scale)
    T = r["length"]
    if a.png or a.gif:  # the pictures' rows, computed before anything is written
        from . import plot

        rows, parents = picture_rows(r, a.method)
        title = _title(a_path, rig.file_frame(r["a_frame"], r["a_scale"]), b_path,
                       rig.file_frame(r["b_frame"], r["b_scale"]), within)
    motion = r["motion"]
    save_bvh(a.out, motion, "--out")
    units = "" if scale == 1.0 else f", lengths x {1 / scale:g} of the model's cm"
    print(f"wrote {a.out}: {motion.frames} frames at {model.fps:g} fps on the skeleton of {a_path} "
          f"({len(r['A'].names)} joints, {len(r['idx'])} driven by the model{units})")
    print(f"  past:      {a_path} frames {file_frames(r['a_frame'] - 1, r['a_frame'], r['a_scale'])}"
          + _rate_note(r["a_scale"], model.fps))
    print(f"  generated: {T} frames by {a.method} in {r['seconds'] * 1e3:.2f} ms (a first call, set-up included; "
          "warm timings: qtg demo, qtg bench)")
    print(f"  target:    {b_path} frames {file_frames(r['b_frame'], r['b_frame'] + 1, r['b_scale'])}"
          + _rate_note(r["b_scale"], model.fps))
    if a.method == "qtg":
        print(f"  {confidence_note(model, r['context'], T)}")
    if r["place"] == "align":
        angle = np.degrees(2 * np.arctan2(r["turn"][2], r["turn"][0]))
        angle = (angle + 180.0) % 360.0 - 180.0
        print(f"  placement: align: B turned {angle:+.1f} deg about the vertical and moved so that its first target "
              f"frame is {r['gap_cm']:.1f} cm on from A's last past frame")
    else:
        print(f"  placement: keep: both clips where they are (first target frame {r['gap_cm']:.1f} cm from the last past frame)")
    if within:
        save_bvh(truth_path(a.out), r["truth"], "ground truth")
        print(f"wrote {truth_path(a.out)}: the ground truth, {a_path} frames "
              f"{file_frames(r['a_frame'] - 1, r['b_frame'] + 1, r['a_scale'])}")
        print(f"mean joint position error over the {T} generated frames, {len(r['idx'])} joints, against the ground truth:")
        for m, e in r["errors"].items():
            print(f"  {m:16s} {e:7.2f} cm")
    if a.png:
        write_output(a.png, "--png", lambda: plot.strip(a.png, rows, parents, phases(T), every=a.every, title=title))
        print(f"wrote {a.png}")
    if a.gif:
        write_output(a.gif, "--gif", lambda: plot.animate(a.gif, rows, parents, phases(T), fps=model.fps, title=title))
        print(f"wrote {a.gif}")
    return 0


def _title(a_path, a_frame, b_path, b_frame, within):
    name = lambda p: os.path.basename(p).replace(".bvh.gz", "").replace(".bvh", "")  # noqa: E731
    num = lambda f: f"{f:.0f}" if abs(f - round(f)) < 1e-6 else f"{f:.2f}"  # noqa: E731
    if within:
        return f"{name(a_path)}: transition after frame {num(a_frame)}"
    return f"{name(a_path)} (frame {num(a_frame)})  to  {name(b_path)} (frame {num(b_frame)})"
