"""``qtg evaluate``: QTG and the classical baselines on the same held-out windows.

    qtg evaluate --data CACHE | --data BVH_SOURCE [--data BVH_SOURCE ...] --out OUTDIR
                 [--model MODEL.npz] [--lengths 10,20,30,45,60] [--stride 10]
                 [--methods qtg,interpolation,inertialization,zero_velocity] [--split test]
                 [--checkpoint NAME=PATH] [--feet LEFT,RIGHT] [--units m | --scale F]
                 [--no-plot] [--quiet]

This module is the protocol: which windows, which methods, which metrics, and the
summaries per kind, per source and per length. :mod:`qtg_export.report` writes them
(results.json, results.csv, results.md, error_per_frame.png).

Data: a cache from ``qtg prepare`` (``.npz``) is evaluated on its ``test`` split
(``--split`` picks test, val, holdout, train or all); one or several folders or
archives of BVH clips (or ``.bvh`` files) are prepared on the fly
(:func:`qtg_export.dataset.prepare`: 30 fps, the model joints, lengths times
``--units`` / ``--scale`` to cm) and every clip is test data (``--split all`` unless
given). Each clip's motion kind and source come from the cache (``Dataset.kinds``,
``Dataset.sources``).

Windows: for every transition length ``N`` of ``--lengths`` (default: the data's),
every clip is cut into windows of ``2 + N + 2`` frames (2 past, N in between, 2
target) every ``--stride`` frames. Every method gets the world-space context of each
window, the way a game calls it (``generate_transition`` of the NumPy runtime for
``qtg``, :mod:`qtg_runtime.baselines` for the others, all at length ``N``). The whole
windows (context plus generated frames) are relativised to their first frame
(:func:`qtg_runtime.space.relativise`; distances do not change) and measured with
:mod:`qtg_runtime.metrics` on global joint positions and rotations:

- ``mpjpe_cm``: mean per-joint position error over the model joints and the N
  frames; ``mpjpe_cm_per_frame``; ``mpjpe_cm_first3``: over the first three frames;
- ``mae``: mean absolute error of the model-space pose vector (root translation
  z-normalised with the dataset's statistics, quaternions signed nearest the
  truth): the paper's loss;
- ``l2p``, ``l2q``, ``npss``: LaFAN1's benchmark metrics; L2P normalises global
  positions by their per-coordinate std over the train split's windows of a cache
  (of the cache's transition length; over the evaluated windows for BVH input);
- ``foot_skate_cm``: mean horizontal speed (cm per frame) of the foot joints over
  the steps of the generated frames they are in contact (below their floor height,
  the 1st percentile of the joint's true height over the evaluated clips, plus 2 cm
  at both ends of the step); ``foot_skate_ratio``: the share of those steps faster
  than 1 cm per frame; ``foot_contact_share``: the share of foot steps planted (low
  and slower than 3 cm per frame, the contacts :mod:`qtg_runtime.feet` pins);
  ``foot_contact_accuracy``: the share of foot steps whose planted label agrees with
  the truth's. The foot joints: :func:`qtg_runtime.feet.find_feet` by name, or the
  ankles named by ``--feet LEFT,RIGHT``; without them the foot figures are null and
  ``settings.foot_metrics_unavailable`` (and results.md, and a warning) says why;
- ``seam_*``: velocity and acceleration jumps (:func:`qtg_runtime.metrics.seam_jumps`)
  at the start and end seams, averaged over joints.

``ground_truth`` has the same foot and seam numbers for the true frames. Kinds differ
hugely in scale (a 1.7 cm gesture error beside a 12 cm run error), so every method
is also compared with interpolation on the same windows, per kind and per source
(``vs_interpolation``: both errors, their ratio, the share of windows where the
method is worse, and more than 10% worse, the same for the first three frames, and
the mean of the per-kind ratios). A model whose ``generate_transition`` takes
``return_confidence`` has its confidence (the safety gate's weight on the learned
correction) summarised too.

The output is the same for the same inputs; the time taken is printed, not written.
Top-level imports: numpy, the standard library, qtg_runtime and :mod:`qtg_export.dataset`
(matplotlib, tqdm and torch are imported inside functions).
"""

import dataclasses
import inspect
import math
import os
import sys
import tempfile
import time
from typing import Callable, Optional

import numpy as np

import qtg_runtime
from qtg_runtime import baselines, feet, metrics, quat, skeleton, space

from . import dataset

RESULTS_VERSION = 3
DEFAULT_METHODS = ("qtg", "qtg_no_feet", "interpolation", "inertialization", "zero_velocity")
# The model's own methods: as generate_transition runs by default (feet planted), and without the foot clean-up.
MODEL_METHODS = {"qtg": {}, "qtg_no_feet": {"plant_feet": False}}
SPLITS = ("test", "val", "holdout", "train", "all")
KIND_ORDER = ("walk", "walk-turn-left", "walk-turn-right", "run")
FIRST_FRAMES = 3
CLEARLY_WORSE = 1.1  # windows_worse_10pct: a window's error above 1.1x interpolation's
MAX_LENGTH = 600
CHUNK = 512
DIGITS = 6
SEAM_KEYS = ("seam_velocity_jump_cm", "seam_velocity_jump_start_cm", "seam_velocity_jump_end_cm",
             "seam_acceleration_jump_cm", "seam_acceleration_jump_start_cm", "seam_acceleration_jump_end_cm")
FOOT_KEYS = ("foot_skate_cm", "foot_skate_ratio", "foot_contact_share")
ERROR_KEYS = ("mpjpe_cm", "mpjpe_cm_first3", "mae", "l2p", "l2q", "npss", "foot_contact_accuracy")
PER_FRAME_KEYS = ("mpjpe_cm_per_frame", "mae_per_frame")
COMPARE_KEYS = ("windows", "mpjpe_cm", "interpolation_mpjpe_cm", "ratio", "windows_worse", "windows_worse_10pct",
                "first3_cm", "interpolation_first3_cm", "first3_ratio", "worst_frame_ratio")
CONFIDENCE_KEYS = ("windows", "mean", "min", "q25", "median", "q75", "max")


# ----------------------------------------------------------------------------- schema (data)

def _number(nullable=False):
    return {"type": ["number", "null"] if nullable else "number"}


def _object(props, extra=False):
    return {"type": "object", "properties": props, "required": sorted(props), "additionalProperties": extra}


def _map(value):
    return {"type": "object", "additionalProperties": value}


def _summary(ground_truth):
    props = {"windows": {"type": "integer", "minimum": 0}}
    props.update({k: _number(nullable=True) for k in FOOT_KEYS})
    props.update({k: _number() for k in SEAM_KEYS})
    if not ground_truth:
        props.update({k: _number() for k in ERROR_KEYS})
        props["foot_contact_accuracy"] = _number(nullable=True)
        props.update({k: {"type": "array", "items": _number(), "minItems": 1} for k in PER_FRAME_KEYS})
    return props


def _grouped(props):
    return _object(dict(props, per_kind=_map(_object(props)), per_source=_map(_object(props))))


_COUNT = _object({"windows": {"type": "integer", "minimum": 0}, "clips": {"type": "integer", "minimum": 0}})
_COMPARE = dict({k: _number(nullable=True) for k in COMPARE_KEYS}, windows={"type": "integer", "minimum": 1})
_CONFIDENCE = dict({k: _number() for k in CONFIDENCE_KEYS}, windows={"type": "integer", "minimum": 1})

RESULTS_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "qtg evaluate results",
    **_object({
        "version": {"const": RESULTS_VERSION},
        "data": {"type": "array", "items": {"type": "string"}, "minItems": 1},
        "split": {"enum": list(SPLITS)},
        "clips": {"type": "integer", "minimum": 1},
        "stride": {"type": "integer", "minimum": 1},
        "fps": {"type": "number"},
        "joints": {"type": "array", "items": {"type": "string"}, "minItems": 1},
        "lengths": {"type": "array", "items": {"type": "integer", "minimum": 1}, "minItems": 1},
        "by_length": _map(_object({
            "length": {"type": "integer", "minimum": 1},
            "windows": {"type": "integer", "minimum": 1},
            "by_kind": _map(_COUNT),
            "by_source": _map(_COUNT),
            # Methods are open: torch checkpoints come under their --checkpoint NAME.
            "methods": {"type": "object", "required": ["ground_truth"], "properties": {"ground_truth": _grouped(_summary(True))},
                        "additionalProperties": _grouped(_summary(False))},
            "vs_interpolation": _map(_object(dict(_COMPARE, per_kind=_map(_object(_COMPARE)), per_source=_map(_object(_COMPARE)),
                                                  mean_kind_ratio=_number(nullable=True)))),
            "confidence": _map(_object(dict(_CONFIDENCE, per_kind=_map(_object(_CONFIDENCE)),
                                            per_source=_map(_object(_CONFIDENCE))))),
            "unavailable": _map({"type": "string"}),
        })),
        "unavailable": _map({"type": "string"}),
        "settings": _object({
            "inertialization": {"type": "string"},
            "stats": {"type": "string"},  # where L2P's statistics come from
            "mae_root_mean": {"type": "array", "items": _number(), "minItems": 3, "maxItems": 3},
            "mae_root_std": {"type": "array", "items": _number(), "minItems": 3, "maxItems": 3},
            "foot_joints": {"type": "array", "items": {"type": "string"}},
            "foot_floor_cm": {"type": "array", "items": _number()},
            "contact_height_cm": _number(),
            "skate_speed_cm": _number(),
            "planted_speed_cm": _number(),
            "first_frames": {"type": "integer", "minimum": 1},
        }),
    }),
}
# Optional (results written before it lack it): why there are no foot figures, null when there are.
RESULTS_SCHEMA["properties"]["settings"]["properties"]["foot_metrics_unavailable"] = {"type": ["string", "null"]}
# Optional too (results written before it lack it): the kinds the data's split keeps out of train
# (``holdout_kinds``: a cache's, from qtg prepare's ``--holdout-kinds``; BVH sources: the default's).
RESULTS_SCHEMA["properties"]["holdout_kinds"] = {"type": "array", "items": {"type": "string"}}
# Optional too: the NumPy model the qtg rows ran (null when none did).
RESULTS_SCHEMA["properties"]["model"] = {"oneOf": [{"type": "null"}, _object({
    "path": {"type": "string"}, "sha256": {"type": "string", "pattern": "^[0-9a-f]{64}$"}, "gate": {"type": "boolean"}})]}
NO_FEET = ("no foot joints: none of the model joints is named like a foot or ankle with a side (LeftFoot, Foot_L, "
           "l_ankle, ...); name the two ankles with --feet LEFT,RIGHT")


# ----------------------------------------------------------------------------- data

def is_cache(path):
    return os.fspath(path).endswith(".npz")


def load_data(paths, joints=None, progress=True, scale=None):
    """``(Dataset, 'cache' | 'bvh')`` of one ``.npz`` cache, or of one or several
    folders / archives / BVH files prepared on the fly into one dataset (``joints``: the
    model joints, default the moving ones; ``scale``: the clips' lengths to cm, default 1,
    see :data:`qtg_runtime.rig.UNITS`). A cache's lengths are cm already (it records the
    scale ``qtg prepare`` applied): another ``scale`` with a cache is a ValueError."""
    paths = [os.fspath(p) for p in paths]
    for p in paths:
        if not os.path.exists(p):
            raise ValueError(f"--data {p}: no such file or folder")
    caches = [p for p in paths if is_cache(p)]
    if caches:
        if len(paths) > 1:
            raise ValueError(f"--data {caches[0]}: a cache is evaluated on its own; give several BVH sources, or one cache "
                             "prepared from them (`qtg prepare --data A --data B`)")
        ds = dataset.load(caches[0])
        if scale is not None and abs(scale - ds.scale) > 1e-9 * ds.scale:
            raise ValueError(f"--data {caches[0]}: a cache is in cm already (`qtg prepare` scaled its clips by "
                             f"{ds.scale:g}); --units / --scale apply to BVH sources, leave them out")
        return ds, "cache"
    config = dataset.Config(joints=list(joints) if joints else None, scale=1.0 if scale is None else float(scale))
    with tempfile.TemporaryDirectory(prefix="qtg-evaluate-") as tmp:
        out = os.path.join(tmp, "data.npz")
        dataset.prepare(paths, out, config, progress=progress,
                        joints_hint="the clips must have the joints of the model (--model)")
        return dataset.load(out), "bvh"


def kind_order(kinds):
    """Kinds in table order: the four locomotion kinds first, then the others sorted."""
    known = [k for k in KIND_ORDER if k in kinds]
    return known + sorted(set(kinds) - set(known))


def window_frames(length):
    """Frames of a window around a transition of ``length`` frames: 2 + length + 2."""
    return space.PAST + length + space.TARGET


def window_index(ds, split, length, stride):
    """``(clip, first frame)`` ``(N, 2)`` of the windows of ``2 + length + 2`` frames of
    ``split`` (``all``: every clip), one every ``stride`` frames."""
    return ds.window_index(None if split == "all" else split, stride, length)


@dataclasses.dataclass
class Poses:
    """Whole windows in their model space: root ``(N, F, 3)``, rot ``(N, F, J, 4)`` (as
    the dataset's windows are signed), global positions gpos ``(N, F, J, 3)`` and
    rotations grot ``(N, F, J, 4)``."""

    root: np.ndarray
    rot: np.ndarray
    gpos: np.ndarray
    grot: np.ndarray


def model_space(root, rot, offsets, parents):
    """:class:`Poses` of world-space windows ``root (N, F, 3)``, ``rot (N, F, J, 4)`` on the
    skeleton ``offsets`` ``(J, 3)`` or ``(N, 1, J, 3)`` (each window its clip's).

    Windows sharing their first frame (the truth and a method's windows, whose context
    is the truth's) share their frame of reference."""
    root, rot, _, _ = space.relativise(root, rot)
    local = np.array(np.broadcast_to(offsets, rot.shape[:-1] + (3,)), dtype=np.float64)
    local[..., 0, :] = root
    grot, gpos = skeleton.forward_kinematics(rot, local, parents)
    return Poses(root, rot, gpos, grot)


def window_offsets(ds, index):
    """Each window's skeleton, its clip's offsets ``(N, 1, J, 3)`` (actors differ in bone length)."""
    return ds.clip_offsets[index[:, 0]][:, None]


def clip_positions(ds, clips):
    """Global joint positions ``(frames, J, 3)`` of every frame of ``clips``, in world space
    (heights are those of model space: relativising keeps them)."""
    return np.concatenate([space.global_positions(*ds.clip(c), ds.clip_offsets[c], ds.parents) for c in clips])


# ----------------------------------------------------------------------------- methods

@dataclasses.dataclass
class Method:
    """An evaluated method: ``run(past_root, past_rot, target_root, target_rot, length)``
    returns ``(root (B, length, 3), rot (B, length, J, 4), confidence (B,) or None)``;
    ``length``: the one length it generates (None: any)."""

    run: Callable
    length: Optional[int] = None


def baseline(fn):
    """A :class:`Method` of a :mod:`qtg_runtime.baselines` function."""
    def run(past_root, past_rot, target_root, target_rot, length):
        return fn(past_root, past_rot, target_root, target_rot, length=length) + (None,)
    return Method(run)


BASELINES = {name: baseline(fn) for name, fn in baselines.METHODS.items()}
METHODS = tuple(MODEL_METHODS) + tuple(BASELINES)


def method_names(methods):
    """The evaluated methods in table order: QTG, the baselines, then torch checkpoints."""
    extra = [k for k in methods if k not in METHODS and k != "ground_truth"]
    return [k for k in METHODS if k in methods] + extra


def _parameters(fn):
    return inspect.signature(fn).parameters


def qtg_method(model, **options):
    """A :class:`Method` of a runtime model's ``generate_transition`` (with ``options``,
    e.g. ``plant_feet=False``): ``length`` is passed only when it differs from the model's
    ``transition_length`` (a model without a ``length`` argument generates that length
    only); the confidence is asked for when the model takes ``return_confidence``."""
    params = _parameters(model.generate_transition)
    confident = "return_confidence" in params
    T = int(model.transition_length)

    def run(past_root, past_rot, target_root, target_rot, length):
        kw = dict(options, **({"length": length} if length != T else {}))
        if confident:
            return model.generate_transition(past_root, past_rot, target_root, target_rot, return_confidence=True, **kw)
        return tuple(model.generate_transition(past_root, past_rot, target_root, target_rot, **kw)) + (None,)

    return Method(run, None if "length" in params else T)


def model_entry(model, methods):
    """results.json's ``model``: the weight file the qtg rows ran (its path, the sha256 of
    its weights, whether its gate is on), or None when no qtg row ran."""
    sha = getattr(model, "sha256", None)  # stand-in models of the tests have none
    if sha is None or not any(name in methods for name in MODEL_METHODS):
        return None
    return {"path": os.path.relpath(model.path) if model.path else "", "sha256": sha, "gate": bool(model.has_gate)}


def load_qtg(model_path):
    """``(model, None)``, or ``(None, reason)`` when ``qtg_runtime.load_model`` cannot load it."""
    try:
        return qtg_runtime.load_model(model_path), None
    except (OSError, ValueError, KeyError) as e:
        return None, f"no model ({e})"


def qtg_misfit(model, ds):
    """Why ``model`` cannot run on the clips of ``ds`` (another skeleton or frame rate), or None."""
    if list(model.joint_names) != list(ds.joint_names):
        return f"the model's joints {list(model.joint_names)} are not the data's {list(ds.joint_names)}"
    if abs(float(model.fps) - float(ds.fps)) > 1e-3:
        return f"the model runs at {float(model.fps):g} fps, the data is at {float(ds.fps):g} fps"
    return None


def checkpoint_method(path):
    """A :class:`Method` of a torch checkpoint (``qtg train``: QTG or RTN), with the runtime's
    world -> model space conversion (:func:`qtg_runtime.space.relativise` of the context);
    for comparing the peer and variants under the same protocol (imports torch)."""
    import torch

    from .train import load_checkpoint, model_from_checkpoint

    model = model_from_checkpoint(load_checkpoint(path))
    confident = "return_confidence" in _parameters(model.forward)

    def run(past_root, past_rot, target_root, target_rot, length):
        root = np.concatenate([past_root, target_root], axis=-2)
        rot = np.concatenate([past_rot, target_rot], axis=-3)
        r, q, origin, heading = space.relativise(root, rot)
        x = torch.as_tensor(space.pack(r, q), dtype=torch.float32)
        with torch.inference_mode():
            out = model(x[:, :space.PAST], x[:, space.PAST:], length=length, **({"return_confidence": True} if confident else {}))
        y, confidence = out if confident else (out, None)
        out_root, out_rot = space.unpack(y.numpy().astype(np.float64))
        confidence = None if confidence is None else confidence.numpy().astype(np.float64)
        return space.to_world(out_root, out_rot, origin, heading) + (confidence,)

    return Method(run)


def generate(method, root, rot, length, bar=None, chunk=CHUNK):
    """Run ``method`` on world-space windows ``root (N, F, 3)``, ``rot (N, F, J, 4)``:
    ``(root, rot, confidence)``: the whole windows ``(N, F, ...)`` with the method's
    frames between the context's, and its confidence ``(N,)`` (None if it has none)."""
    P, K = space.PAST, space.TARGET
    roots, rots, confs = [], [], []
    for i in range(0, len(root), chunk):
        r, q = root[i:i + chunk], rot[i:i + chunk]
        g_root, g_rot, conf = method.run(r[:, :P], q[:, :P], r[:, -K:], q[:, -K:], length)
        g_root, g_rot = np.asarray(g_root, np.float64), np.asarray(g_rot, np.float64)
        want = (len(r), length)
        if g_root.shape != want + (3,) or g_rot.shape != want + q.shape[-2:]:
            raise ValueError(f"a method returned shapes {g_root.shape}, {g_rot.shape}; expected "
                             f"{want + (3,)}, {want + q.shape[-2:]}")
        if conf is not None:
            conf = np.asarray(conf, np.float64)
            if conf.shape != (len(r),):
                raise ValueError(f"a method returned a confidence of shape {conf.shape}; expected {(len(r),)}")
            confs.append(conf)
        roots.append(np.concatenate([r[:, :P], g_root, r[:, -K:]], axis=1))
        rots.append(np.concatenate([q[:, :P], g_rot, q[:, -K:]], axis=1))
        if bar is not None:
            bar.update(len(r))
    return np.concatenate(roots), np.concatenate(rots), (np.concatenate(confs) if confs else None)


# ----------------------------------------------------------------------------- metrics per window

def _r(x):
    x = float(x)
    return None if not math.isfinite(x) else round(x, DIGITS)


def _generated(poses):
    return slice(space.PAST, poses.gpos.shape[1] - space.TARGET)


def window_metrics(pred, truth, settings):
    """Per-window arrays of every metric of ``pred`` against ``truth`` (:class:`Poses`):
    ``(N, T)`` per frame, or what :func:`summarise` pools."""
    gen = _generated(pred)
    mean, std = settings["root_mean"], settings["root_std"]
    true_rot = truth.rot[:, gen]
    pred_rot = quat.align_signs(pred.rot[:, gen], true_rot)
    true_grot = space.canonical_signs(truth.grot)[:, gen]
    out = {
        "mpjpe_cm": metrics.mpjpe_cm(pred.gpos[:, gen], truth.gpos[:, gen]),
        "mae": metrics.mae(space.pack((pred.root[:, gen] - mean) / std, pred_rot),
                           space.pack((truth.root[:, gen] - mean) / std, true_rot)),
        "l2p": metrics.l2p(pred.gpos[:, gen], truth.gpos[:, gen], settings["pos_mean"], settings["pos_std"]),
        "l2q": metrics.l2q(pred.grot[:, gen], true_grot),
        "grot": quat.align_signs(pred.grot[:, gen], true_grot),
        "true_grot": true_grot,
    }
    out.update(shared_metrics(pred, settings))
    if settings["feet"]:
        out["true_planted"] = shared_metrics(truth, settings)["planted"]
    return out


def shared_metrics(poses, settings):
    """The metrics that are also measured on the ground truth, over the steps from the last
    past frame to the last generated one ``(N, T, feet)``: foot contact (low) and speed,
    planted (low and slow, as :mod:`qtg_runtime.feet` labels contacts); and the seam
    jumps ``(N,)``."""
    F = poses.gpos.shape[1]
    out = {}
    if settings["feet"]:
        steps = poses.gpos[:, space.PAST - 1:F - space.TARGET]
        low = (steps, settings["feet"], settings["floor"], settings["contact_height_cm"])
        out["contact"], out["speed"] = metrics.foot_contacts(*low)
        out["planted"] = metrics.foot_contacts(*low, speed=settings["planted_speed_cm"])[0]
    out.update(metrics.seam_jumps(poses.gpos, space.PAST, space.TARGET))
    return out


# ----------------------------------------------------------------------------- summaries

def _share(mask):
    return _r(mask.mean()) if mask.size else None


def foot_summary(m, sel, settings):
    """Foot skate, the share of its fast steps and of contact steps over windows ``sel``
    (None without foot joints or without a contact step)."""
    if "contact" not in m:
        return dict.fromkeys(FOOT_KEYS)
    c, v = m["contact"][sel], m["speed"][sel]
    n = c.sum()
    return {"foot_skate_cm": _r(v[c].sum() / n) if n else None,
            "foot_skate_ratio": _r((v[c] > settings["skate_speed_cm"]).sum() / n) if n else None,
            "foot_contact_share": _share(m["planted"][sel])}


def seam_summary(m, sel):
    vs, ve = m["velocity_start"][sel].mean(), m["velocity_end"][sel].mean()
    as_, ae = m["acceleration_start"][sel].mean(), m["acceleration_end"][sel].mean()
    return {"seam_velocity_jump_cm": _r((vs + ve) / 2), "seam_velocity_jump_start_cm": _r(vs),
            "seam_velocity_jump_end_cm": _r(ve), "seam_acceleration_jump_cm": _r((as_ + ae) / 2),
            "seam_acceleration_jump_start_cm": _r(as_), "seam_acceleration_jump_end_cm": _r(ae)}


def summarise(m, sel, settings, ground_truth=False):
    """Means over the windows ``sel`` (indices) of :func:`window_metrics` (or, for the
    ground truth, :func:`shared_metrics`) arrays ``m``."""
    out = {"windows": int(len(sel))}
    if not ground_truth:
        e = m["mpjpe_cm"][sel]
        out.update(mpjpe_cm=_r(e.mean()), mpjpe_cm_first3=_r(e[:, :FIRST_FRAMES].mean()),
                   mae=_r(m["mae"][sel].mean()), l2p=_r(m["l2p"][sel].mean()), l2q=_r(m["l2q"][sel].mean()),
                   npss=_r(metrics.npss(m["grot"][sel], m["true_grot"][sel])),
                   mpjpe_cm_per_frame=[_r(x) for x in e.mean(axis=0)],
                   mae_per_frame=[_r(x) for x in m["mae"][sel].mean(axis=0)],
                   foot_contact_accuracy=_share(m["planted"][sel] == m["true_planted"][sel]) if "planted" in m else None)
    out.update(foot_summary(m, sel, settings))
    out.update(seam_summary(m, sel))
    return out


def compare(e, b):
    """A method's per-window, per-frame errors ``e`` ``(n, T)`` against interpolation's
    ``b`` on the same windows: both mean errors and their ratio, the share of windows
    where the method's mean error is higher (``windows_worse``) and where it is more than
    10% higher (``windows_worse_10pct``, :data:`CLEARLY_WORSE`: the worse windows that are
    not a near tie), the same over the first three frames, and
    the largest ratio of the two methods' mean errors on one frame."""
    e_w, b_w = e.mean(axis=1), b.mean(axis=1)
    first, b_first = e[:, :FIRST_FRAMES].mean(), b[:, :FIRST_FRAMES].mean()

    def ratio(x, y):
        return _r(x / y) if y > 0 else None

    return {"windows": int(len(e)), "mpjpe_cm": _r(e_w.mean()), "interpolation_mpjpe_cm": _r(b_w.mean()),
            "ratio": ratio(e_w.mean(), b_w.mean()), "windows_worse": _r(np.mean(e_w > b_w)),
            "windows_worse_10pct": _r(np.mean(e_w > CLEARLY_WORSE * b_w)),
            "first3_cm": _r(first), "interpolation_first3_cm": _r(b_first), "first3_ratio": ratio(first, b_first),
            "worst_frame_ratio": _r(np.max(e.mean(axis=0) / np.maximum(b.mean(axis=0), 1e-9)))}


def compare_with_interpolation(errors, groups):
    """Every method against interpolation on the same windows (:func:`compare`).

    errors: ``{method: (N, T) per-window, per-frame MPJPE}``; groups: ``{"kind": {kind:
    window indices}, "source": {...}}``. Overall, per kind and per source, with
    ``mean_kind_ratio``: the mean of the per-kind ratios (each kind counts once,
    whatever its scale and size). Empty when interpolation was not evaluated."""
    base = errors.get("interpolation")
    if base is None:
        return {}
    out = {}
    for name, e in errors.items():
        if name == "interpolation":
            continue
        per = {g: {k: compare(e[sel], base[sel]) for k, sel in groups[g].items() if len(sel)} for g in ("kind", "source")}
        ratios = [c["ratio"] for c in per["kind"].values() if c["ratio"] is not None]
        out[name] = dict(compare(e, base), per_kind=per["kind"], per_source=per["source"],
                         mean_kind_ratio=_r(np.mean(ratios)) if ratios else None)
    return out


def confidence_summary(c):
    """Mean, extremes and quartiles of confidences ``(n,)``."""
    q = np.percentile(c, [0, 25, 50, 75, 100])
    return {"windows": int(len(c)), "mean": _r(c.mean()), "min": _r(q[0]), "q25": _r(q[1]), "median": _r(q[2]),
            "q75": _r(q[3]), "max": _r(q[4])}


def grouped(fn, groups, n):
    """``fn`` of all ``n`` windows, with ``per_kind`` and ``per_source``: ``fn`` of each group's windows."""
    return dict(fn(np.arange(n)), per_kind={k: fn(sel) for k, sel in groups["kind"].items()},
                per_source={s: fn(sel) for s, sel in groups["source"].items()})


def window_groups(ds, index):
    """``{"kind": {kind: window indices}, "source": {source: window indices}}`` of the windows
    ``index`` ``(N, 2)``, kinds in :func:`kind_order`, sources sorted."""
    out = {}
    for group, labels, order in (("kind", ds.kinds, kind_order), ("source", ds.sources, sorted)):
        of_window = np.array([labels[c] for c in index[:, 0]])
        out[group] = {k: np.flatnonzero(of_window == k) for k in order(set(of_window.tolist()))}
    return out


def _progress_bar(total, enabled):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc="evaluating", unit="window")


# ----------------------------------------------------------------------------- the protocol

def parse_feet(text):
    """``"LEFT,RIGHT"`` (``--feet``: the two ankles' joint names) -> ``("LEFT", "RIGHT")``."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2 or not all(parts):
        raise ValueError(f"--feet {text!r}: expected LEFT,RIGHT, the left and the right ankle's joint names")
    return tuple(parts)


def find_legs(ds, feet_override=None):
    """The legs (:class:`qtg_runtime.feet.Feet`) of the data's model joints, found by name
    or from ``feet_override`` ``(left ankle, right ankle)`` (``--feet``), or None."""
    if feet_override is None:
        return feet.find_feet(ds.joint_names, ds.parents)
    try:
        return feet.find_feet(ds.joint_names, ds.parents, override=feet_override)
    except ValueError as e:
        raise ValueError(f"--feet {','.join(feet_override)}: {e} (the model joints: {', '.join(ds.joint_names)})") from None


def evaluation_settings(ds, split, stats=None, root_stats=None, stride=10, feet_override=None):
    """What every length shares: L2P's position statistics (over the windows of the split
    ``stats``, default ``split``, at the data's transition length, every ``stride``
    frames), the MAE's root statistics (default from the same windows), the foot joints
    (:func:`find_legs`; ``feet_override``: the two ankles' names) and their floor heights
    over every frame of ``split``; ``feet_unavailable``: why there are none (else None)."""
    index = window_index(ds, stats or split, ds.transition, stride)
    stats = model_space(*ds.world_windows(index), window_offsets(ds, index), ds.parents)
    pos_mean, pos_std = metrics.position_stats(stats.gpos)
    if root_stats is None:
        root_stats = dataset.root_stats(space.pack(stats.root, stats.rot))
    legs = find_legs(ds, feet_override)
    joints = legs.foot_joints() if legs is not None else []
    return dict(root_mean=np.asarray(root_stats[0], np.float64), root_std=np.asarray(root_stats[1], np.float64),
                pos_mean=pos_mean, pos_std=pos_std, feet=joints,
                floor=metrics.floor_heights(clip_positions(ds, ds.clips(None if split == "all" else split)), joints) if joints else np.zeros(0),
                contact_height_cm=metrics.CONTACT_HEIGHT_CM, skate_speed_cm=metrics.SKATE_SPEED_CM,
                planted_speed_cm=metrics.PLANTED_SPEED_CM, feet_unavailable=None if joints else NO_FEET)


def evaluate_length(ds, index, length, methods, settings, clips, bar=None):
    """Evaluate ``methods`` ``{name: Method}`` on the windows ``index`` ``(N, 2)`` of
    ``2 + length + 2`` frames of ``ds``: one entry of results.json's ``by_length``.
    A method that generates another length only is listed in ``unavailable``."""
    root_w, rot_w = ds.world_windows(index, length)
    offsets = window_offsets(ds, index)
    truth = model_space(root_w, rot_w, offsets, ds.parents)
    groups = window_groups(ds, index)
    results, errors, confidence, unavailable = {}, {}, {}, {}
    for name, method in methods.items():
        if method.length is not None and method.length != length:
            unavailable[name] = f"generates {method.length} frames only"
            continue
        root, rot, conf = generate(method, root_w, rot_w, length, bar)
        m = window_metrics(model_space(root, rot, offsets, ds.parents), truth, settings)
        errors[name] = m["mpjpe_cm"]
        results[name] = grouped(lambda sel: summarise(m, sel, settings), groups, len(index))
        if conf is not None:
            confidence[name] = grouped(lambda sel: confidence_summary(conf[sel]), groups, len(index))
    gt = shared_metrics(truth, settings)
    results["ground_truth"] = grouped(lambda sel: summarise(gt, sel, settings, ground_truth=True), groups, len(index))

    def counts(labels, sel, k):
        return {"windows": int(len(sel)), "clips": sum(labels[c] == k for c in clips)}

    return {"length": int(length), "windows": int(len(index)),
            "by_kind": {k: counts(ds.kinds, sel, k) for k, sel in groups["kind"].items()},
            "by_source": {s: counts(ds.sources, sel, s) for s, sel in groups["source"].items()},
            "methods": results, "vs_interpolation": compare_with_interpolation(errors, groups),
            "confidence": confidence, "unavailable": unavailable}


def evaluate(ds, split, lengths, methods, stride=10, settings=None, stats_label="windows of the evaluated clips",
             progress=True):
    """Evaluate ``methods`` ``{name: Method}`` on the clips of ``split`` (``all``: every clip)
    at every transition length of ``lengths``: the ``lengths``, ``by_length`` and
    ``settings`` parts of results.json. ``settings``: from :func:`evaluation_settings`
    (default: its defaults)."""
    settings = settings or evaluation_settings(ds, split, stride=stride)
    clips = ds.clips(None if split == "all" else split)
    indices = {n: window_index(ds, split, n, stride) for n in lengths}
    empty = [n for n, index in indices.items() if len(index) == 0]
    if empty:
        raise ValueError(f"--lengths {empty[0]}: no clip is long enough for a window of {window_frames(empty[0])} frames")
    bar = _progress_bar(sum(len(i) for i in indices.values()) * len(methods), progress)
    try:
        by_length = {str(n): evaluate_length(ds, indices[n], n, methods, settings, clips, bar) for n in lengths}
    finally:
        if bar is not None:
            bar.close()
    return {
        "lengths": [int(n) for n in lengths],
        "by_length": by_length,
        "settings": {
            "inertialization": "quintic (Bollo, GDC 2018): 'inertialization'; critically damped spring: 'inertialization_spring'",
            "stats": stats_label,
            "mae_root_mean": [_r(x) for x in settings["root_mean"]],
            "mae_root_std": [_r(x) for x in settings["root_std"]],
            "foot_joints": [ds.joint_names[j] for j in settings["feet"]],
            "foot_floor_cm": [_r(x) for x in settings["floor"]],
            "contact_height_cm": settings["contact_height_cm"],
            "skate_speed_cm": settings["skate_speed_cm"],
            "planted_speed_cm": settings["planted_speed_cm"],
            "first_frames": FIRST_FRAMES,
            "foot_metrics_unavailable": settings.get("feet_unavailable"),
        },
    }


# ----------------------------------------------------------------------------- command

def parse_lengths(text):
    """``"10,20,30"`` -> ``[10, 20, 30]`` (sorted, unique); ValueError naming ``--lengths``."""
    try:
        lengths = sorted({int(x) for x in text.split(",") if x.strip()})
    except ValueError:
        raise ValueError(f"--lengths {text!r}: expected comma-separated whole numbers of frames, e.g. 10,30,60") from None
    if not lengths or lengths[0] < 1 or lengths[-1] > MAX_LENGTH:
        raise ValueError(f"--lengths {text!r}: each length must be 1 to {MAX_LENGTH} frames")
    return lengths


def parse_methods(text):
    wanted = [m.strip() for m in (text or ",".join(DEFAULT_METHODS)).split(",") if m.strip()]
    unknown = [m for m in wanted if m not in METHODS]
    if unknown or not wanted:
        raise ValueError(f"--methods: unknown {unknown}; choose from {', '.join(METHODS)}")
    return wanted


def checkpoint_methods(specs):
    """``{NAME: Method}`` of ``--checkpoint NAME=PATH`` options."""
    out = {}
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--checkpoint {spec!r}: expected NAME=PATH")
        if name in METHODS or name == "ground_truth":
            raise ValueError(f"--checkpoint {spec!r}: {name!r} is a built-in method name, choose another")
        if not os.path.exists(path):
            raise FileNotFoundError(f"--checkpoint {name}: no such file {path}")
        out[name] = checkpoint_method(path)
    return out


def add_evaluate_arguments(p):
    p.add_argument("--data", required=True, action="append",
                   help="dataset cache (.npz from `qtg prepare`: its test split), or a folder / .tar archive / .bvh "
                        "file of clips (all of them test data); repeat for several BVH sources")
    p.add_argument("--out", required=True, help="output folder: results.json, results.csv, results.md, error_per_frame.png")
    p.add_argument("--model", help="NumPy model file (.npz) for the qtg rows (default: the shipped model)")
    p.add_argument("--lengths", help="comma-separated transition lengths in frames, e.g. 10,20,30,45,60 (default: "
                                     "the data's, 30): every figure per length, baselines at the same length")
    p.add_argument("--stride", type=int, default=10, help="frames between window starts (default 10)")
    p.add_argument("--methods",
                   help=f"comma-separated, of {', '.join(METHODS)} (default {','.join(DEFAULT_METHODS)}; qtg is "
                        "skipped with a note when no model is available, unless named explicitly)")
    p.add_argument("--split", choices=SPLITS, help="which clips: default test for a cache, all for BVH input")
    p.add_argument("--checkpoint", action="append", default=[], metavar="NAME=PATH",
                   help="also evaluate a torch checkpoint of `qtg train` (QTG or RTN) under the name NAME (repeatable; "
                        "needs torch)")
    p.add_argument("--feet", metavar="LEFT,RIGHT", help="the left and right ankle joints, for the foot metrics "
                                                       "(default: found by name: foot/ankle with a side)")
    from .cli import add_units_arguments

    add_units_arguments(p, "the BVH clips of --data")
    p.add_argument("--no-plot", dest="plot", action="store_false", help="do not draw error_per_frame.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def command_line(a, split, lengths):
    """The command that reproduces a run, for results.md."""
    parts = ["qtg evaluate"] + [f"--data {d}" for d in a.data] + [
        f"--out {a.out}", f"--lengths {','.join(map(str, lengths))}", f"--stride {a.stride}", f"--split {split}"]
    if a.model:
        parts.append(f"--model {a.model}")
    if a.methods:
        parts.append(f"--methods {a.methods}")
    if getattr(a, "feet", None):
        parts.append(f"--feet {a.feet}")
    if getattr(a, "units", None):
        parts.append(f"--units {a.units}")
    elif getattr(a, "scale", None) is not None:
        parts.append(f"--scale {a.scale:g}")
    return " ".join(parts + [f"--checkpoint {c}" for c in a.checkpoint])


def run_evaluate(a):
    from . import paths, report
    from .cli import units_scale

    t0 = time.perf_counter()
    paths.check_out_folder(a.out)
    if a.stride < 1:
        raise ValueError(f"--stride must be at least 1, not {a.stride}")
    wanted = parse_methods(a.methods)
    feet_override = parse_feet(a.feet) if getattr(a, "feet", None) else None
    given = getattr(a, "units", None) is not None or getattr(a, "scale", None) is not None
    scale = units_scale(a) if given else None
    uses_model = any(m in MODEL_METHODS for m in wanted)
    qtg_required = uses_model and (a.model is not None or a.methods is not None)
    model, why = load_qtg(a.model) if uses_model else (None, None)
    joints = list(model.joint_names) if model is not None and not any(map(is_cache, a.data)) else None
    try:
        ds, kind = load_data(a.data, joints, progress=not a.quiet, scale=scale)
    except (KeyError, ValueError):
        if not joints or qtg_required:
            raise
        # The clips lack the model's joints: evaluate the baselines on their own joints
        # (qtg is then reported unavailable, its skeleton not being the data's).
        ds, kind = load_data(a.data, None, progress=not a.quiet, scale=scale)
    lengths = parse_lengths(a.lengths) if a.lengths else [ds.transition]
    split = a.split or ("test" if kind == "cache" else "all")
    clips = ds.clips(None if split == "all" else split)
    if not clips:
        raise ValueError(f"--data {', '.join(a.data)}: no clips in split {split!r}")

    methods, unavailable = {}, {}
    for name in wanted:
        if name not in MODEL_METHODS:
            methods[name] = BASELINES[name]
            continue
        why = why or qtg_misfit(model, ds)
        if name == "qtg_no_feet" and not why and "plant_feet" not in _parameters(model.generate_transition):
            unavailable[name] = "this runtime has no foot clean-up to leave out"
        elif why:
            if qtg_required:
                raise ValueError(f"qtg: {why}")
            unavailable[name] = why
        else:
            methods[name] = qtg_method(model, **MODEL_METHODS[name])
    methods.update(checkpoint_methods(a.checkpoint))

    stats, stats_label, root_stats = None, "windows of the evaluated clips", None
    if kind == "cache":
        root_stats = (ds.root_mean, ds.root_std)  # the cache's (its train split's): what a model trains with
        if split != "train" and len(window_index(ds, "train", ds.transition, a.stride)):
            stats, stats_label = "train", "train split of the cache"
    settings = evaluation_settings(ds, split, stats, root_stats, a.stride, feet_override)
    if settings["feet_unavailable"]:
        print(f"warning: foot metrics unavailable: {settings['feet_unavailable']}", file=sys.stderr)
    body = evaluate(ds, split, lengths, methods, a.stride, settings, stats_label, progress=not a.quiet)
    results = {"version": RESULTS_VERSION, "data": [os.fspath(d) for d in a.data], "split": split, "clips": len(clips),
               "stride": int(a.stride), "fps": float(ds.fps), "joints": list(ds.joint_names),
               "holdout_kinds": list(ds.holdout_kinds), **body,
               "unavailable": unavailable, "model": model_entry(model, methods)}
    command = command_line(a, split, lengths)
    report.write_outputs(results, a.out, command, plot=a.plot)
    print(report.markdown(results, command))
    print(f"wrote {os.path.join(a.out, 'results.json')}, results.csv, results.md"
          + (", error_per_frame.png" if a.plot else "") + f" in {time.perf_counter() - t0:.1f} s")
    return 0
