"""``qtg evaluate``: QTG and the classical baselines on the same held-out windows.

    qtg evaluate --data DIR|ARCHIVE|CACHE --out OUTDIR [--model MODEL.npz] [--stride 10]
                 [--methods qtg,interpolation,inertialization,zero_velocity] [--split test]
                 [--kind-pattern REGEX] [--quiet]

Data: a cache from ``qtg prepare`` (``.npz``) is evaluated on its ``test`` split
(``--split`` picks test, val, holdout, train or all); a folder or archive of BVH
clips (or one ``.bvh``) is prepared on the fly (:func:`qtg_export.dataset.prepare`:
30 fps, the model joints) and every clip is test data (``--split all`` unless
given). Windows: every clip cut into ``2 + 30 + 2`` frames (2 past, 30 in between,
2 target) every ``--stride`` frames, relativised as the dataset does.

Every method gets the world-space context of each window, the way a game calls it
(``generate_transition(past_root, past_rot, target_root, target_rot)`` of the NumPy
runtime for ``qtg``, :mod:`qtg_runtime.baselines` for the others), in batches.
The whole windows (context plus generated frames) are then put in each window's
model space (its first frame's reference; distances do not change) and measured
with :mod:`qtg_runtime.metrics` on global joint positions and rotations:

- ``mpjpe_cm``: mean per-joint position error over the model joints (the moving
  joints) and the 30 frames, and per frame (``mpjpe_cm_per_frame``);
- ``mae``: mean absolute error of the model-space pose vector (root translation
  z-normalised with the dataset's statistics, quaternions signed nearest the
  truth): the paper's loss;
- ``l2p``, ``l2q``, ``npss``: LaFAN1's benchmark metrics; L2P normalises global
  positions by their per-coordinate std over the train split's windows of a cache
  (over the evaluated windows for BVH input);
- ``foot_skate_cm``: mean horizontal speed (cm per frame) of the foot joints
  (Foot_L, Toes_L, Foot_R, Toes_R) over the steps of the generated frames they are
  in contact: below their floor height (the 1st percentile of the joint's true
  height over the evaluated windows) plus 2 cm at both ends of the step;
  ``foot_skate_ratio``: the fraction of those steps faster than 1 cm per frame;
- ``seam_*``: velocity and acceleration jumps (:func:`qtg_runtime.metrics.seam_jumps`)
  at the start seam (last past / first generated frame) and the end seam (last
  generated / first target frame), averaged over joints; ``seam_velocity_jump_cm``
  is the mean of the two seams' velocity jumps.

``ground_truth`` reports the same foot skating and seam numbers for the true frames.
Every method also has its results per motion kind (``per_kind``; the kind comes
from the clip's file name with ``--kind-pattern``). The table uses Bollo's quintic
inertialization (``inertialization``); ``inertialization_spring`` is the critically
damped spring variant.

Writes, atomically, ``OUTDIR/results.json`` (:data:`RESULTS_SCHEMA`),
``results.csv`` (one row per method), ``results.md`` (the tables, for the README)
and ``error_per_frame.png`` (MPJPE against frame for every method, like Fig. 3 of
the QTG paper). The output is the same for the same inputs; the time taken is
printed, not written.

This module's top level imports only numpy, the standard library and qtg_runtime
(and :mod:`qtg_export.dataset`, which imports no more); matplotlib and tqdm are
imported inside functions.
"""

import csv
import io
import json
import math
import os
import re
import tempfile
import time

import numpy as np

import qtg_runtime
from qtg_runtime import baselines, metrics, quat, skeleton, space
from qtg_runtime.bvh import atomic_write_bytes

from . import dataset

RESULTS_VERSION = 1
DEFAULT_METHODS = ("qtg", "interpolation", "inertialization", "zero_velocity")
BASELINES = {
    "interpolation": baselines.interpolation,
    "inertialization": baselines.inertialization,
    "inertialization_spring": lambda *a, **k: baselines.inertialization(*a, method="spring", **k),
    "zero_velocity": baselines.zero_velocity,
}
METHODS = ("qtg",) + tuple(BASELINES)
LABELS = {"qtg": "QTG", "interpolation": "Interpolation", "inertialization": "Inertialization (quintic)",
          "inertialization_spring": "Inertialization (spring)", "zero_velocity": "Zero velocity",
          "ground_truth": "Ground truth"}
SPLITS = ("test", "val", "holdout", "train", "all")
KIND_PATTERN = r"^[^_]+_([^_]+)_"
KIND_ORDER = ("walk", "walk-turn-left", "walk-turn-right", "run")
CHUNK = 512
DIGITS = 6
SEAM_KEYS = ("seam_velocity_jump_cm", "seam_velocity_jump_start_cm", "seam_velocity_jump_end_cm",
             "seam_acceleration_jump_cm", "seam_acceleration_jump_start_cm", "seam_acceleration_jump_end_cm")
SKATE_KEYS = ("foot_skate_cm", "foot_skate_ratio")
ERROR_KEYS = ("mpjpe_cm", "mae", "l2p", "l2q", "npss")
PER_FRAME_KEYS = ("mpjpe_cm_per_frame", "mae_per_frame")


# ----------------------------------------------------------------------------- schema

def _number(nullable=False):
    return {"type": ["number", "null"] if nullable else "number"}


def _method_schema(ground_truth, per_kind):
    props = {"windows": {"type": "integer", "minimum": 0}}
    props.update({k: _number(nullable=True) for k in SKATE_KEYS})
    props.update({k: _number() for k in SEAM_KEYS})
    if not ground_truth:
        props.update({k: _number() for k in ERROR_KEYS})
        props.update({k: {"type": "array", "items": _number(), "minItems": 1} for k in PER_FRAME_KEYS})
    if per_kind:
        props["per_kind"] = {"type": "object", "additionalProperties": _method_schema(ground_truth, False)}
    return {"type": "object", "properties": props, "required": sorted(props), "additionalProperties": False}


RESULTS_SCHEMA = {
    "type": "object",
    "required": ["version", "data", "split", "windows", "clips", "stride", "transition", "fps", "joints",
                 "by_kind", "methods", "vs_interpolation", "unavailable", "settings"],
    "additionalProperties": False,
    "properties": {
        "version": {"enum": [RESULTS_VERSION]},
        "data": {"type": "string"},
        "split": {"enum": list(SPLITS)},
        "windows": {"type": "integer", "minimum": 1},
        "clips": {"type": "integer", "minimum": 1},
        "stride": {"type": "integer", "minimum": 1},
        "transition": {"type": "integer", "minimum": 1},
        "fps": {"type": "number"},
        "joints": {"type": "array", "items": {"type": "string"}, "minItems": 1},
        "by_kind": {"type": "object", "additionalProperties": {
            "type": "object", "required": ["windows", "clips"], "additionalProperties": False,
            "properties": {"windows": {"type": "integer", "minimum": 0}, "clips": {"type": "integer", "minimum": 0}}}},
        "methods": {
            "type": "object",
            "required": ["ground_truth"],
            "additionalProperties": _method_schema(False, True),  # torch checkpoints (--checkpoint NAME=PATH)
            "properties": dict({m: _method_schema(False, True) for m in METHODS},
                               ground_truth=_method_schema(True, True)),
        },
        "vs_interpolation": {"type": "object", "additionalProperties": {
            "type": "object", "required": ["windows_worse", "worst_frame_ratio", "per_kind"], "additionalProperties": False,
            "properties": {"windows_worse": _number(), "worst_frame_ratio": _number(),
                           "per_kind": {"type": "object", "additionalProperties": {
                               "type": "object", "required": ["windows_worse", "worst_frame_ratio"], "additionalProperties": False,
                               "properties": {"windows_worse": _number(), "worst_frame_ratio": _number()}}}}}},
        "unavailable": {"type": "object", "additionalProperties": {"type": "string"}},
        "settings": {
            "type": "object", "additionalProperties": False,
            "required": ["inertialization", "stats", "mae_root_mean", "mae_root_std", "foot_joints",
                         "foot_floor_cm", "contact_height_cm", "skate_speed_cm", "kind_pattern"],
            "properties": {
                "inertialization": {"type": "string"},
                "stats": {"type": "string"},  # where L2P's statistics come from
                "mae_root_mean": {"type": "array", "items": _number(), "minItems": 3, "maxItems": 3},
                "mae_root_std": {"type": "array", "items": _number(), "minItems": 3, "maxItems": 3},
                "foot_joints": {"type": "array", "items": {"type": "string"}},
                "foot_floor_cm": {"type": "array", "items": _number()},
                "contact_height_cm": _number(),
                "skate_speed_cm": _number(),
                "kind_pattern": {"type": "string"},
            },
        },
    },
}

_TYPES = {"object": dict, "array": list, "string": str, "null": type(None), "boolean": bool}


def _is_type(value, name):
    if name == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if name == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, _TYPES[name])


def validate(instance, schema, path="results"):
    """Check ``instance`` against the JSON-schema subset used here (type, enum,
    properties, required, additionalProperties, items, minItems, maxItems, minimum);
    ``ValueError`` naming the first offending path."""
    if "enum" in schema and instance not in schema["enum"]:
        raise ValueError(f"{path}: {instance!r} is not one of {schema['enum']}")
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        if not any(_is_type(instance, t) for t in types):
            raise ValueError(f"{path}: expected {' or '.join(types)}, got {type(instance).__name__}")
    if "minimum" in schema and _is_type(instance, "number") and instance < schema["minimum"]:
        raise ValueError(f"{path}: {instance} is below the minimum {schema['minimum']}")
    if isinstance(instance, dict):
        for key in schema.get("required", []):
            if key not in instance:
                raise ValueError(f"{path}: missing {key!r}")
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties", True)
        for key, value in instance.items():
            if key in props:
                validate(value, props[key], f"{path}.{key}")
            elif extra is False:
                raise ValueError(f"{path}: unexpected key {key!r}")
            elif isinstance(extra, dict):
                validate(value, extra, f"{path}.{key}")
    if isinstance(instance, list):
        if len(instance) < schema.get("minItems", 0) or len(instance) > schema.get("maxItems", math.inf):
            raise ValueError(f"{path}: {len(instance)} items, outside [{schema.get('minItems', 0)}, {schema.get('maxItems', 'inf')}]")
        if "items" in schema:
            for i, value in enumerate(instance):
                validate(value, schema["items"], f"{path}[{i}]")


# ----------------------------------------------------------------------------- data

def is_cache(path):
    return os.fspath(path).endswith(".npz")


def load_data(path, joints=None, progress=True):
    """``(Dataset, 'cache' | 'bvh')`` of a ``.npz`` cache, or of a folder / archive / BVH
    file prepared on the fly (``joints``: the model joints, default the moving ones)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError(f"--data {path}: no such file or folder")
    if is_cache(path):
        return dataset.load(path), "cache"
    with tempfile.TemporaryDirectory(prefix="qtg-evaluate-") as tmp:
        out = os.path.join(tmp, "data.npz")
        dataset.prepare(path, out, dataset.Config(joints=list(joints) if joints else None), progress=progress)
        return dataset.load(out), "bvh"


def clip_kinds(names, pattern=KIND_PATTERN):
    """The motion kind of each clip: the first group of ``pattern`` matched on the file's
    base name, ``unknown`` where it does not match."""
    try:
        rx = re.compile(pattern)
    except re.error as e:
        raise ValueError(f"--kind-pattern {pattern!r}: not a regular expression ({e})") from None
    if rx.groups < 1:
        raise ValueError(f"--kind-pattern {pattern!r}: needs a group, e.g. {KIND_PATTERN!r}")
    out = []
    for n in names:
        m = rx.search(os.path.basename(n))
        out.append(m.group(1) if m and m.group(1) else "unknown")
    return out


def kind_order(kinds):
    """Kinds in table order: the four locomotion kinds first, then the others sorted."""
    known = [k for k in KIND_ORDER if k in kinds]
    return known + sorted(set(kinds) - set(known))


class Windows:
    """Whole windows ``(N, F, ...)`` in their model space, with what the metrics need.

    root ``(N, F, 3)`` and rot ``(N, F, J, 4)``: model-space root positions and
    rotations (the truth's signed like the dataset's windows); gpos ``(N, F, J, 3)`` and
    grot ``(N, F, J, 4)``: global joint positions and rotations."""

    def __init__(self, root, rot, origin, heading, offsets, parents, sign=True):
        self.root, rot = space.to_local(root, quat.normalize(rot), origin, heading)
        self.rot = space.sign_window(rot) if sign else rot
        local = np.array(np.broadcast_to(offsets, self.rot.shape[:-1] + (3,)), dtype=np.float64)
        local[..., 0, :] = self.root
        self.grot, self.gpos = skeleton.forward_kinematics(self.rot, local, parents)


# ----------------------------------------------------------------------------- methods

def method_names(methods):
    """The evaluated methods in table order: QTG, the baselines, then torch checkpoints."""
    extra = [k for k in methods if k not in METHODS and k != "ground_truth"]
    return [k for k in METHODS if k in methods] + extra


def checkpoint_method(path):
    """``generate_transition``-like function of a torch checkpoint (``qtg train``: QTG or
    RTN), with the same world-to-model-space conversion as the NumPy runtime; for
    comparing the peer and variants under the same protocol (imports torch)."""
    import torch

    from .train import load_checkpoint, model_from_checkpoint

    model = model_from_checkpoint(load_checkpoint(path))

    def fn(past_root, past_rot, target_root, target_rot):
        root = np.concatenate([past_root, target_root], axis=-2).astype(np.float64)
        rot = np.concatenate([past_rot, target_rot], axis=-3).astype(np.float64)
        origin, heading = space.reference(root[..., 0, :], quat.normalize(rot[..., 0, 0, :]))
        r, q = space.to_local(root, quat.normalize(rot), origin, heading)
        x = torch.as_tensor(space.pack(r, space.canonical_signs(q)), dtype=torch.float32)
        with torch.inference_mode():
            y = model(x[:, :space.PAST], x[:, space.PAST:]).numpy().astype(np.float64)
        out_root, out_rot = space.unpack(y)
        return space.to_world(out_root, out_rot, origin, heading)

    return fn


def qtg_method(model_path=None, required=False, joint_names=None, transition=None, fps=None):
    """``(generate_transition, None)`` of the NumPy QTG model, or ``(None, reason)`` when it
    cannot be used: no runtime model, another skeleton (``joint_names``), transition
    length or frame rate than the data's (``required``: raise ValueError instead)."""
    load = getattr(qtg_runtime, "load_model", None)
    reason = None
    if load is None:
        reason = "qtg_runtime.load_model is not available yet"
    else:
        try:
            model = load(model_path)
        except (OSError, ValueError, KeyError) as e:
            reason = f"no model ({e})"
        else:
            names = getattr(model, "joint_names", None) or getattr(model, "names", None)
            T = getattr(model, "transition_length", None)
            model_fps = getattr(model, "fps", None)
            if names is not None and joint_names is not None and list(names) != list(joint_names):
                reason = f"the model's joints {list(names)} are not the data's {list(joint_names)}"
            elif T is not None and transition is not None and int(T) != int(transition):
                reason = f"the model generates {T} frames, the data's transitions have {transition}"
            elif model_fps is not None and fps is not None and abs(float(model_fps) - float(fps)) > 1e-3:
                reason = f"the model runs at {model_fps:g} fps, the data is at {fps:g} fps"
            else:
                return model.generate_transition, None
    if required:
        raise ValueError(f"qtg: {reason}")
    return None, reason


def model_joint_names(model_path=None):
    """The model joints of the QTG model, to prepare BVH input on them; None if unknown."""
    load = getattr(qtg_runtime, "load_model", None)
    if load is None:
        return None
    try:
        model = load(model_path)
    except (OSError, ValueError, KeyError):
        return None
    names = getattr(model, "joint_names", None) or getattr(model, "names", None)
    return list(names) if names is not None else None


def generate(fn, root, rot, transition, bar=None, chunk=CHUNK):
    """Run a method on world-space windows ``root (N, F, 3)``, ``rot (N, F, J, 4)``: the
    whole windows ``(N, F, ...)`` with the method's frames between the context's."""
    P, K = space.PAST, space.TARGET
    out_root, out_rot = [], []
    for i in range(0, len(root), chunk):
        r, q = root[i:i + chunk], rot[i:i + chunk]
        g_root, g_rot = fn(r[:, :P], q[:, :P], r[:, -K:], q[:, -K:])
        g_root, g_rot = np.asarray(g_root, np.float64), np.asarray(g_rot, np.float64)
        if g_root.shape != (len(r), transition, 3) or g_rot.shape != (len(r), transition) + q.shape[-2:]:
            raise ValueError(f"a method returned shapes {g_root.shape}, {g_rot.shape}; expected "
                             f"{(len(r), transition, 3)}, {(len(r), transition) + q.shape[-2:]}")
        out_root.append(np.concatenate([r[:, :P], g_root, r[:, -K:]], axis=1))
        out_rot.append(np.concatenate([q[:, :P], g_rot, q[:, -K:]], axis=1))
        if bar is not None:
            bar.update(len(r))
    return np.concatenate(out_root), np.concatenate(out_rot)


# ----------------------------------------------------------------------------- metrics

def _r(x):
    x = float(x)
    return None if not math.isfinite(x) else round(x, DIGITS)


def window_metrics(pred, truth, settings):
    """Per-window arrays of every metric of ``pred`` against ``truth`` (:class:`Windows`)."""
    P, K = space.PAST, space.TARGET
    gen = slice(P, pred.gpos.shape[1] - K)
    mean, std = settings["root_mean"], settings["root_std"]
    true_rot = truth.rot[:, gen]
    pred_rot = metrics.align_signs(pred.rot[:, gen], true_rot)
    pose_t = space.pack((truth.root[:, gen] - mean) / std, true_rot)
    pose_p = space.pack((pred.root[:, gen] - mean) / std, pred_rot)
    true_grot = metrics.hemisphere(truth.grot)[:, gen]
    out = {
        "mpjpe_cm": metrics.mpjpe_cm(pred.gpos[:, gen], truth.gpos[:, gen]),
        "mae": metrics.mae(pose_p, pose_t),
        "l2p": metrics.l2p(pred.gpos[:, gen], truth.gpos[:, gen], settings["pos_mean"], settings["pos_std"]),
        "l2q": metrics.l2q(pred.grot[:, gen], true_grot),
        "grot": metrics.align_signs(pred.grot[:, gen], true_grot),
        "true_grot": true_grot,
    }
    out.update(_shared_metrics(pred, settings))
    return out


def _shared_metrics(w, settings):
    """The metrics that are also measured on the ground truth: foot contacts, seams."""
    P, K = space.PAST, space.TARGET
    F = w.gpos.shape[1]
    out = {}
    if settings["feet"]:
        contact, speed = metrics.foot_contacts(w.gpos[:, P - 1:F - K], settings["feet"], settings["floor"],
                                               settings["contact_height_cm"])
        out["contact"], out["speed"] = contact, speed
    out.update(metrics.seam_jumps(w.gpos, P, K))
    return out


def summarise(m, sel, settings, ground_truth=False):
    """Means over the windows ``sel`` (indices) of :func:`window_metrics` arrays ``m``."""
    out = {"windows": int(len(sel))}
    if not ground_truth:
        for k in ("mpjpe_cm", "mae", "l2p", "l2q"):
            out[k] = _r(m[k][sel].mean())
        out["npss"] = _r(metrics.npss(m["grot"][sel], m["true_grot"][sel]))
        out["mpjpe_cm_per_frame"] = [_r(x) for x in m["mpjpe_cm"][sel].mean(axis=0)]
        out["mae_per_frame"] = [_r(x) for x in m["mae"][sel].mean(axis=0)]
    if "contact" in m:
        c, v = m["contact"][sel], m["speed"][sel]
        n = c.sum()
        out["foot_skate_cm"] = _r(v[c].sum() / n) if n else None
        out["foot_skate_ratio"] = _r((v[c] > settings["skate_speed_cm"]).sum() / n) if n else None
    else:
        out["foot_skate_cm"] = out["foot_skate_ratio"] = None
    vs, ve = m["velocity_start"][sel].mean(), m["velocity_end"][sel].mean()
    as_, ae = m["acceleration_start"][sel].mean(), m["acceleration_end"][sel].mean()
    out.update({
        "seam_velocity_jump_cm": _r((vs + ve) / 2), "seam_velocity_jump_start_cm": _r(vs), "seam_velocity_jump_end_cm": _r(ve),
        "seam_acceleration_jump_cm": _r((as_ + ae) / 2), "seam_acceleration_jump_start_cm": _r(as_),
        "seam_acceleration_jump_end_cm": _r(ae),
    })
    return out


def evaluate(ds, index, methods, kinds, stats_windows=None, kind_pattern=KIND_PATTERN, progress=True,
             stats_label="evaluated windows", root_stats=None, clips=None):
    """Evaluate ``methods`` ``{name: fn}`` on the windows ``index`` ``(N, 2)`` of ``ds``.

    kinds: the motion kind of every clip of ``ds``; clips: the clips evaluated (those
    too short for a window included; default the clips of ``index``), counted per kind
    in ``by_kind`` (which lists the kinds that have windows). stats_windows: world-space
    ``(root, rot)`` windows whose global positions give L2P's statistics (default the
    evaluated windows); root_stats: ``(mean, std)`` of the model-space root translation
    for the MAE (default from the evaluated windows). Returns the ``methods``,
    ``by_kind`` and ``settings`` parts of results.json."""
    root_w, rot_w = ds.world_windows(index)
    origin, heading = space.reference(root_w[:, 0], rot_w[:, 0, 0])
    truth = Windows(root_w, rot_w, origin, heading, ds.offsets, ds.parents)
    if stats_windows is None:
        stats_gpos = truth.gpos
    else:
        r, q = stats_windows
        o, h = space.reference(r[:, 0], q[:, 0, 0])
        stats_gpos = Windows(r, q, o, h, ds.offsets, ds.parents, sign=False).gpos
    pos_mean, pos_std = metrics.position_stats(stats_gpos)
    if root_stats is None:
        root_stats = dataset.root_stats(space.pack(truth.root, truth.rot))
    feet = [ds.joint_names.index(n) for n in metrics.FEET if n in ds.joint_names]
    settings = dict(
        root_mean=np.asarray(root_stats[0], np.float64), root_std=np.asarray(root_stats[1], np.float64),
        pos_mean=pos_mean, pos_std=pos_std, feet=feet,
        floor=metrics.floor_heights(truth.gpos, feet) if feet else np.zeros(0),
        contact_height_cm=metrics.CONTACT_HEIGHT_CM, skate_speed_cm=metrics.SKATE_SPEED_CM)

    window_kind = np.array([kinds[c] for c in index[:, 0]])
    groups = {k: np.flatnonzero(window_kind == k) for k in kind_order(set(window_kind.tolist()))}
    everything = np.arange(len(index))

    def summary(m, gt=False):
        s = summarise(m, everything, settings, gt)
        s["per_kind"] = {k: summarise(m, sel, settings, gt) for k, sel in groups.items()}
        return s

    results, errors = {}, {}
    bar = _progress_bar(len(index) * len(methods), progress)
    try:
        for name, fn in methods.items():
            root, rot = generate(fn, root_w, rot_w, ds.transition, bar)
            pred = Windows(root, rot, origin, heading, ds.offsets, ds.parents)
            m = window_metrics(pred, truth, settings)
            errors[name] = m["mpjpe_cm"]
            results[name] = summary(m)
    finally:
        if bar is not None:
            bar.close()
    results["ground_truth"] = summary(_shared_metrics(truth, settings), gt=True)

    if clips is None:
        clips = sorted(set(index[:, 0].tolist()))
    by_kind = {k: {"windows": int(len(sel)), "clips": sum(kinds[c] == k for c in clips)} for k, sel in groups.items()}
    return {
        "methods": results,
        "vs_interpolation": compare_with_interpolation(errors, groups),
        "by_kind": by_kind,
        "settings": {
            "inertialization": "quintic (Bollo, GDC 2018): 'inertialization'; critically damped spring: 'inertialization_spring'",
            "stats": stats_label,
            "mae_root_mean": [_r(x) for x in settings["root_mean"]],
            "mae_root_std": [_r(x) for x in settings["root_std"]],
            "foot_joints": [ds.joint_names[j] for j in feet],
            "foot_floor_cm": [_r(x) for x in settings["floor"]],
            "contact_height_cm": settings["contact_height_cm"],
            "skate_speed_cm": settings["skate_speed_cm"],
            "kind_pattern": kind_pattern,
        },
    }


def compare_with_interpolation(errors, groups):
    """How often each method is worse than interpolation on the same windows.

    errors: ``{method: (N, T) per-window, per-frame MPJPE}``; groups: ``{kind: window
    indices}``. For each method other than interpolation: the fraction of windows
    whose mean error exceeds interpolation's, and the largest ratio of the two
    methods' mean errors on one frame (1 or more: worse on that frame), overall and
    per kind. Empty when interpolation was not evaluated."""
    base = errors.get("interpolation")
    if base is None:
        return {}

    def compare(e, b):
        ratio = e.mean(axis=0) / np.maximum(b.mean(axis=0), 1e-9)
        return {"windows_worse": _r(np.mean(e.mean(axis=1) > b.mean(axis=1))), "worst_frame_ratio": _r(ratio.max())}

    out = {}
    for name, e in errors.items():
        if name == "interpolation":
            continue
        out[name] = dict(compare(e, base), per_kind={k: compare(e[sel], base[sel]) for k, sel in groups.items() if len(sel)})
    return out


def _progress_bar(total, enabled):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc="evaluating", unit="window")


# ----------------------------------------------------------------------------- outputs

def _fmt(x, digits=2):
    return "–" if x is None else f"{x:.{digits}f}"


def markdown(results, command):
    """The results tables in Markdown."""
    m = results["methods"]
    names = method_names(m)
    lines = [f"Transitions of {results['transition']} frames at {results['fps']:g} fps: {results['windows']} windows "
             f"({space.PAST} past + {results['transition']} + {space.TARGET} target frames, stride {results['stride']}) "
             f"from {results['clips']} clips, split `{results['split']}` of `{results['data']}`.",
             "", f"Command: `{command}`", "",
             "| Method | MPJPE (cm) | frames 1 / 2 / 3 (cm) | MAE | L2P | L2Q | NPSS | Foot skate (cm/frame) "
             "| Seam velocity jump, start / end (cm/frame) | Seam acceleration jump, start / end (cm/frame²) |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for n in names + ["ground_truth"]:
        r = m[n]
        if n == "ground_truth":
            err = ["–"] * 6
        else:
            f = r["mpjpe_cm_per_frame"]
            err = [_fmt(r["mpjpe_cm"]), " / ".join(_fmt(x) for x in f[:3]), _fmt(r["mae"], 4), _fmt(r["l2p"], 3),
                   _fmt(r["l2q"], 3), _fmt(r["npss"], 4)]
        seam = [f"{_fmt(r['seam_velocity_jump_start_cm'])} / {_fmt(r['seam_velocity_jump_end_cm'])}",
                f"{_fmt(r['seam_acceleration_jump_start_cm'])} / {_fmt(r['seam_acceleration_jump_end_cm'])}"]
        lines.append("| " + " | ".join([LABELS.get(n, n)] + err + [_fmt(r["foot_skate_cm"])] + seam) + " |")
    kinds = list(results["by_kind"])
    if kinds:
        base = m.get("interpolation")
        lines += ["", "MPJPE (cm) by motion kind" + (" (in parentheses: the ratio to interpolation's)" if base else "") + ":", "",
                  "| Method | " + " | ".join(f"{k} ({results['by_kind'][k]['windows']} windows)" for k in kinds) + " | all |",
                  "| --- |" + " ---: |" * (len(kinds) + 1)]
        for n in names:
            cells = []
            for k in kinds + [None]:
                v = m[n]["mpjpe_cm"] if k is None else m[n]["per_kind"][k]["mpjpe_cm"]
                b = None if not base else (base["mpjpe_cm"] if k is None else base["per_kind"][k]["mpjpe_cm"])
                ratio = f" ({v / b:.2f})" if b and n != "interpolation" else ""
                cells.append(_fmt(v) + ratio)
            lines.append(f"| {LABELS.get(n, n)} | " + " | ".join(cells) + " |")
    vs = results.get("vs_interpolation") or {}
    if vs:
        lines += ["", "Against interpolation on the same windows: the share of windows where the method's error is "
                  "higher, and the largest ratio of mean errors on any one frame (below 1: better on every frame):", "",
                  "| Method | " + " | ".join(kinds) + " | all |", "| --- |" + " ---: |" * (len(kinds) + 1)]
        for n in names:
            if n not in vs:
                continue
            cells = [f"{100 * c['windows_worse']:.1f}% / {c['worst_frame_ratio']:.2f}"
                     for c in [vs[n]["per_kind"].get(k) for k in kinds] + [vs[n]] if c is not None]
            lines.append(f"| {LABELS.get(n, n)} | " + " | ".join(cells) + " |")
    if results["unavailable"]:
        lines += [""] + [f"Not evaluated: {n}: {why}." for n, why in results["unavailable"].items()]
    s = results["settings"]
    lines += ["", "MPJPE: mean per-joint global position error over the model joints; MAE: the model-space pose "
              "vector (root z-normalised, the paper's loss); L2P, L2Q, NPSS: LaFAN1's definitions (L2P statistics: "
              f"{s['stats']}); foot skate: mean horizontal speed of {', '.join(s['foot_joints']) or 'no foot joints'} "
              f"while within {s['contact_height_cm']:g} cm of their floor height; seam jumps: change of joint velocity "
              "(acceleration) across the last-past/first-generated and last-generated/first-target seams. "
              "Inertialization: Bollo's quintic offset decay."]
    return "\n".join(lines) + "\n"


def csv_text(results):
    """One row per method (and the ground truth)."""
    m = results["methods"]
    kinds = list(results["by_kind"])
    cols = (["method", "windows"] + list(ERROR_KEYS) + ["mpjpe_cm_frame1", "mpjpe_cm_frame2", "mpjpe_cm_frame3"]
            + list(SKATE_KEYS) + list(SEAM_KEYS) + [f"mpjpe_cm_{k}" for k in kinds])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for n in method_names(m) + ["ground_truth"]:
        r = m[n]
        row = dict(r, method=n)
        if "mpjpe_cm_per_frame" in r:
            row.update({f"mpjpe_cm_frame{i + 1}": r["mpjpe_cm_per_frame"][i] for i in range(3)})
            row.update({f"mpjpe_cm_{k}": r["per_kind"][k]["mpjpe_cm"] for k in kinds})
        w.writerow(["" if row.get(c) is None else row.get(c) for c in cols])
    return buf.getvalue()


def plot_error_per_frame(results, path):
    """``error_per_frame.png``: MPJPE against the transition frame for every method."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    m = results["methods"]
    names = method_names(m)
    # Zero velocity grows far beyond the others: keep the scale of the rest (as Fig. 3 does).
    others = [max(m[n]["mpjpe_cm_per_frame"]) for n in names if n != "zero_velocity"]
    top = 1.4 * max(others) if others and max(others) > 0 else None
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for n in names:
        f = m[n]["mpjpe_cm_per_frame"]
        off = ", off scale" if top is not None and max(f) > top else ""
        ax.plot(np.arange(1, len(f) + 1), f, marker="o", markersize=2.5,
                label=f"{LABELS.get(n, n)} ({m[n]['mpjpe_cm']:.2f} cm mean{off})")
    ax.set_xlabel(f"transition frame ({results['fps']:g} fps)")
    ax.set_ylabel("mean per-joint position error (cm)")
    ax.set_title(f"Error per frame, {results['windows']} windows ({results['split']})")
    ax.set_xlim(1, results["transition"])
    ax.set_ylim(0, top)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def write_outputs(results, out, command, plot=True):
    """Write results.json, results.csv, results.md (and error_per_frame.png) to ``out``."""
    os.makedirs(out, exist_ok=True)
    validate(results, RESULTS_SCHEMA)
    atomic_write_bytes(os.path.join(out, "results.json"), (json.dumps(results, indent=2) + "\n").encode())
    atomic_write_bytes(os.path.join(out, "results.csv"), csv_text(results).encode())
    atomic_write_bytes(os.path.join(out, "results.md"), markdown(results, command).encode())
    if plot:
        plot_error_per_frame(results, os.path.join(out, "error_per_frame.png"))


# ----------------------------------------------------------------------------- command

def add_evaluate_arguments(p):
    p.add_argument("--data", required=True, help="dataset cache (.npz from `qtg prepare`: its test split), or a folder / "
                   ".tar archive / .bvh file of clips (all of them test data)")
    p.add_argument("--out", required=True, help="output folder: results.json, results.csv, results.md, error_per_frame.png")
    p.add_argument("--model", help="NumPy model file (.npz) for the qtg rows (default: the shipped model)")
    p.add_argument("--stride", type=int, default=10, help="frames between window starts (default 10)")
    p.add_argument("--methods",
                   help=f"comma-separated, of {', '.join(METHODS)} (default {','.join(DEFAULT_METHODS)}; qtg is "
                        "skipped with a note when no model is available, unless named explicitly)")
    p.add_argument("--split", choices=SPLITS, help="which clips: default test for a cache, all for BVH input")
    p.add_argument("--kind-pattern", dest="kind_pattern", default=KIND_PATTERN,
                   help=f"regular expression whose first group, matched on the clip file name, is its motion kind "
                        f"(default {KIND_PATTERN!r}, as in dataset-2_walk-turn-left_normal_003.bvh)")
    p.add_argument("--checkpoint", action="append", default=[], metavar="NAME=PATH",
                   help="also evaluate a torch checkpoint of `qtg train` (QTG or RTN) under the name NAME (repeatable; "
                        "needs torch)")
    p.add_argument("--no-plot", dest="plot", action="store_false", help="do not draw error_per_frame.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _command_line(a, split):
    parts = ["qtg evaluate", f"--data {a.data}", f"--out {a.out}", f"--stride {a.stride}", f"--split {split}"]
    if a.model:
        parts.append(f"--model {a.model}")
    if a.methods:
        parts.append(f"--methods {a.methods}")
    parts += [f"--checkpoint {c}" for c in a.checkpoint]
    if a.kind_pattern != KIND_PATTERN:
        parts.append(f"--kind-pattern '{a.kind_pattern}'")
    return " ".join(parts)


def run_evaluate(a):
    t0 = time.perf_counter()
    if a.stride < 1:
        raise ValueError(f"--stride must be at least 1, not {a.stride}")
    wanted = [m.strip() for m in (a.methods or ",".join(DEFAULT_METHODS)).split(",") if m.strip()]
    unknown = [m for m in wanted if m not in METHODS]
    if unknown or not wanted:
        raise ValueError(f"--methods: unknown {unknown}; choose from {', '.join(METHODS)}")
    qtg_required = "qtg" in wanted and (a.model is not None or a.methods is not None)
    joints = model_joint_names(a.model) if "qtg" in wanted and not is_cache(a.data) else None
    try:
        ds, source = load_data(a.data, joints, progress=not a.quiet)
    except (KeyError, ValueError):
        if not joints or qtg_required:
            raise
        # The clips lack the model's joints: evaluate the baselines on their own joints
        # (qtg is then reported unavailable, its skeleton not being the data's).
        ds, source = load_data(a.data, None, progress=not a.quiet)
    split = a.split or ("test" if source == "cache" else "all")
    clips = ds.clips(None if split == "all" else split)
    if not clips:
        raise ValueError(f"--data {a.data}: no clips in split {split!r}")
    index = ds.window_index(None if split == "all" else split, a.stride)
    if len(index) == 0:
        raise ValueError(f"--data {a.data}: no clip of split {split!r} is long enough for a window of {ds.window_length} frames")
    kinds = clip_kinds(ds.names, a.kind_pattern)

    methods, unavailable = {}, {}
    for name in wanted:
        if name == "qtg":
            fn, why = qtg_method(a.model, qtg_required, ds.joint_names, ds.transition, ds.fps)
            if fn is None:
                unavailable["qtg"] = why
                continue
            methods[name] = fn
        else:
            methods[name] = BASELINES[name]
    for spec in a.checkpoint:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--checkpoint {spec!r}: expected NAME=PATH")
        if name in METHODS or name == "ground_truth":
            raise ValueError(f"--checkpoint {spec!r}: {name!r} is a built-in method name, choose another")
        if not os.path.exists(path):
            raise FileNotFoundError(f"--checkpoint {name}: no such file {path}")
        methods[name] = checkpoint_method(path)

    stats_windows, stats_label, root_stats = None, "evaluated windows", None
    if source == "cache":
        root_stats = (ds.root_mean, ds.root_std)  # the cache's (its train split's): what a model trains with
        train = ds.window_index("train", a.stride)
        if split != "train" and len(train):
            stats_windows, stats_label = ds.world_windows(train), "train split of the cache"
    body = evaluate(ds, index, methods, kinds, stats_windows, a.kind_pattern, progress=not a.quiet,
                    stats_label=stats_label, root_stats=root_stats, clips=clips)
    results = {
        "version": RESULTS_VERSION, "data": os.fspath(a.data), "split": split,
        "windows": int(len(index)), "clips": len(clips), "stride": int(a.stride), "transition": int(ds.transition),
        "fps": float(ds.fps), "joints": list(ds.joint_names),
        "by_kind": body["by_kind"], "methods": body["methods"], "vs_interpolation": body["vs_interpolation"],
        "unavailable": unavailable, "settings": body["settings"],
    }
    write_outputs(results, a.out, _command_line(a, split), plot=a.plot)
    print(markdown(results, _command_line(a, split)))
    print(f"wrote {os.path.join(a.out, 'results.json')}, results.csv, results.md"
          + (", error_per_frame.png" if a.plot else "") + f" in {time.perf_counter() - t0:.1f} s")
    return 0
