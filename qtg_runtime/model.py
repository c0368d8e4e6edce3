"""The QTG model in NumPy: the weight file, the forward pass, world-space transitions.

The weight file is a flat ``.npz`` (no pickle): every weight a named float32 array
(the PyTorch ``state_dict`` names of :class:`qtg_export.model.QTG`) plus one JSON
entry ``meta`` (format version, model kind and sizes, the feedback choice, the
normalisation statistics, the skeleton, fps, transition length, the data's licence
and attribution, and the sha256 of the weights). :func:`load_model` checks all of
it; :func:`save` writes it.

The forward pass exists twice:

* :meth:`Model.run_reference`: a plain transcription of ``QTG.forward`` in float64,
  step by step, as the torch code reads. It is there to be obviously right.
* :meth:`Model.run`: the fast path, float32. With latent feedback the GRU input is
  affine in the state, so the weights fold into a few constant matrices (:class:`Fold`)
  and a step is one matrix product and 8 ufunc calls on preallocated, 64-byte aligned
  buffers (:class:`Workspace`). The algebra is written out in ``docs/fold.md``.

Threads: a :class:`Model` is immutable and safe to call from many threads at once
(each thread works in its own buffers). For the lowest latency at batch 1, and on
machines whose cores are busy, limit numpy's BLAS to one thread
(``OPENBLAS_NUM_THREADS=1``, or ``threadpoolctl.threadpool_limits(1)``): every
product here is small, and a BLAS worker thread that waits for a busy core costs
far more than it saves.

Shapes: ``B`` batch, ``D = 3 + 4 J`` pose size, ``T`` transition length, ``L``
latent, ``H`` MLP hidden, ``G`` GRU state.
"""

import hashlib
import io
import json
import math
import os
import threading
from typing import NamedTuple

import numpy as np

from . import feet, files, form, quat, skeleton, space, validate

FORMAT = "qtg-weights"
FORMAT_VERSION = 2
# Version 1 (30-frame models, no gate) is read too, and upgraded on load (_upgrade_v1).
READABLE_VERSIONS = (1, 2)
LEAKY_SLOPE = 0.2
META_KEY = "meta"
# A weight file's frame rate must lie in this range (frames per second).
MIN_FPS, MAX_FPS = 1, 1000

# Batches run in chunks of at most _CHUNK windows; each thread keeps the buffers
# of its last _CACHED_SIZES chunk sizes (0.4 MB at batch 1, 11 MB at 64), freed
# with the thread.
_CHUNK = 64
_CACHED_SIZES = 4
# Every array of the fast path starts on a 64-byte boundary (a cache line, and the
# width of the widest SIMD loads): docs/fold.md, "Alignment".
_ALIGN = 64
# Context frames farther apart than this (cm, 10 km) are refused: float32 model space
# would lose the motion (and overflow towards 1e38). The rule of every entry point:
# :func:`qtg_runtime.validate.check_distance`.
MAX_DISTANCE_CM = validate.MAX_DISTANCE_CM
# The gate's smallest divisor in _line_rows: below it the model's part, g (model - line), is under
# float32 rounding, and 1 / g keeps the outputs' squares far from float32's overflow.
_MIN_GATE = 1e-9
# The largest float32 below 1: the interpolation line's cosines are kept under it (_line_rows).
_BELOW_ONE = float(np.nextafter(np.float32(1.0), np.float32(0.0)))


# ----------------------------------------------------------------------------- file format

def weight_shapes(config, version=FORMAT_VERSION):
    """``{name: shape}`` of every array a QTG weight file of format ``version`` holds,
    from ``model_config``. Version 2 computes the blend and the seam window for each
    length (:mod:`qtg_runtime.form`) and holds the safety gate; version 1 stored the
    blend and the window of its one length instead."""
    D, L, H, G, T = (int(config[k]) for k in ("pose_size", "latent", "hidden", "gru", "transition"))
    shapes = {
        "encoder.0.weight": (H, D), "encoder.0.bias": (H,),
        "encoder.2.weight": (L, H), "encoder.2.bias": (L,),
        "decoder.0.weight": (H, L), "decoder.0.bias": (H,),
        "decoder.2.weight": (D, H), "decoder.2.bias": (D,),
        "gru.weight_ih": (3 * G, 3 * L + 1), "gru.weight_hh": (3 * G, G),
        "gru.bias_ih": (3 * G,), "gru.bias_hh": (3 * G,),
        "out.weight": (L, G), "out.bias": (L,),
        "norm.mean": (D,), "norm.std": (D,),
    }
    if version == 1:
        return dict(shapes, blend=(T, space.PAST + space.TARGET), window=(T,))
    return dict(shapes, gate_weight=(len(form.GATE_FEATURES),), gate_bias=(1,), code_mean=(L,), code_std=(L,))


def _upgrade_v1(path, data, meta):
    """A version-1 file as version 2: its time input ``1 - t / T`` is the time to
    arrival with scale ``T``, its blend and window are the formulas' (checked), and it
    has no gate."""
    cfg = dict(meta["model_config"], time_scale=meta["model_config"]["transition"], gate=False)
    T = cfg["transition"]
    for name, want in (("blend", form.blend_matrix(cfg["base"], T)), ("window", form.seam_window(cfg.get("window", "none"), T))):
        if cfg["base"] != "none" and not np.allclose(data[name], want, atol=1e-6):
            raise ValueError(f"{path}: array {name!r} is not the {cfg['base']!r}/{cfg.get('window')!r} formula's")
    data = {k: v for k, v in data.items() if k not in ("blend", "window")}
    L = cfg["latent"]
    data.update(gate_weight=np.zeros(len(form.GATE_FEATURES), np.float32), gate_bias=np.zeros(1, np.float32),
                code_mean=np.zeros(L, np.float32), code_std=np.ones(L, np.float32))
    upgraded = dict(meta, model_config=cfg, format_version=FORMAT_VERSION, weights_sha256=weights_hash(data),
                    upgraded_from=dict(format_version=1, weights_sha256=meta["weights_sha256"]))
    return data, upgraded


def weights_hash(weights):
    """sha256 (hex) of named float32 arrays: name, shape and little-endian bytes of
    each, in name order."""
    h = hashlib.sha256()
    for name in sorted(weights):
        a = np.ascontiguousarray(weights[name], dtype="<f4")
        h.update(name.encode())
        h.update(repr(tuple(a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save(path, weights, meta):
    """Write a weight file atomically: ``weights`` ``{name: array}`` (stored float32),
    ``meta`` a JSON-able dict (``format``, ``format_version`` and ``weights_sha256``
    are filled in). Returns the metadata written."""
    arrays = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in weights.items()}
    if META_KEY in arrays:
        raise ValueError(f"a weight may not be named {META_KEY!r}")
    meta = dict(meta, format=FORMAT, format_version=FORMAT_VERSION, weights_sha256=weights_hash(arrays))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays, **{META_KEY: np.array(json.dumps(meta, sort_keys=True))})
    files.atomic_write_bytes(path, buf.getvalue())
    os.chmod(path, 0o644)
    return meta


def read(path):
    """``(weights, meta)`` of a weight file, every part validated; raises ValueError
    (or FileNotFoundError) naming the file and what is wrong. ``path``: ``str``, ``bytes``
    or ``os.PathLike``."""
    path = files.path_of(path, "model path")
    try:
        with files.NpzReader(path, max_bytes=2 ** 28) as reader:  # a few MB are real; larger arrays are refused unread
            # The metadata first: it says which arrays, of which shapes, the file must hold;
            # every name and header is checked before any weight is read.
            if META_KEY not in reader.names:
                raise ValueError(f"{path}: not a QTG weight file: no {META_KEY!r} entry")
            text = str(reader.read(META_KEY, files.Entry(shape=(), kinds="U")))
            try:
                meta = json.loads(text)
            except (ValueError, RecursionError) as e:
                raise ValueError(f"{path}: the {META_KEY!r} entry is not JSON: {e}") from None
            if not isinstance(meta, dict) or meta.get("format") != FORMAT:
                raise ValueError(f"{path}: not a QTG weight file (format {meta.get('format') if isinstance(meta, dict) else None!r}, expected {FORMAT!r})")
            if not _is_int(meta.get("format_version")) or meta["format_version"] not in READABLE_VERSIONS:
                raise ValueError(f"{path}: weight file format version {meta.get('format_version')!r}; "
                                 f"this runtime reads versions {READABLE_VERSIONS}: re-export it with `qtg export`")
            _check_meta(path, meta)
            expected = weight_shapes(meta["model_config"], meta["format_version"])
            missing = sorted(set(expected) - set(reader.names))
            if missing:
                raise ValueError(f"{path}: missing weight arrays {missing}")
            extra = sorted(set(reader.names) - set(expected) - {META_KEY})
            if extra:
                raise ValueError(f"{path}: unexpected arrays {extra}")
            for name, shape in expected.items():
                dtype, got, _, stream = reader.header(name)
                stream.close()
                if dtype != np.float32:
                    raise ValueError(f"{path}: array {name!r} has dtype {dtype}, expected float32")
                if got != shape:
                    raise ValueError(f"{path}: array {name!r} has shape {got}, expected {shape}")
            data = {name: reader.read(name, files.Entry(shape=shape, dtype=np.float32)) for name, shape in expected.items()}
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such model file") from None
    except files.NpzError as e:
        raise ValueError(f"{path}: not a QTG weight file (.npz): {e.detail}") from None
    for name, a in data.items():
        if not np.isfinite(a).all():
            raise ValueError(f"{path}: array {name!r} holds NaN or inf")
    digest = weights_hash(data)
    if digest != meta.get("weights_sha256"):
        raise ValueError(f"{path}: weights hash mismatch (file says {meta.get('weights_sha256')!r}, "
                         f"the arrays hash to {digest!r}): the file is damaged or was edited")
    D = expected["norm.mean"][0]
    mean, std = _norm_vectors(meta, D)
    if not (np.array_equal(data["norm.mean"], mean) and np.array_equal(data["norm.std"], std)):
        raise ValueError(f"{path}: arrays 'norm.mean'/'norm.std' disagree with meta['normalisation']")
    if meta["format_version"] == 1:
        data, meta = _upgrade_v1(path, data, meta)
    for a in data.values():
        a.flags.writeable = False
    return data, meta


_is_int = validate.is_whole  # a JSON value that is an integer: not a bool nor a float such as 2.0


def _is_number(x):
    """Whether ``x`` (a JSON value) is a finite number, not a bool."""
    return validate.is_number(x) and math.isfinite(x)


def _check_meta(path, meta):
    """Validate the metadata fields the runtime relies on."""
    def need(cond, what):
        if not cond:
            raise ValueError(f"{path}: bad metadata: {what}")

    need(meta.get("kind") == "qtg", f"model kind {meta.get('kind')!r}; this runtime runs 'qtg'")
    need(meta.get("feedback") == "latent", f"feedback {meta.get('feedback')!r}; this runtime runs 'latent'")
    cfg = meta.get("model_config")
    need(isinstance(cfg, dict), "no 'model_config'")
    for k in ("pose_size", "latent", "hidden", "gru", "transition"):
        need(_is_int(cfg.get(k)) and cfg[k] > 0, f"model_config[{k!r}] = {cfg.get(k)!r}, expected a positive int")
    need(cfg.get("base") in ("hermite", "lerp", "none"), f"model_config['base'] = {cfg.get('base')!r}")
    need(cfg.get("window", "none") in ("none", "sine"), f"model_config['window'] = {cfg.get('window')!r}")
    if meta.get("format_version") != 1:
        need(_is_int(cfg.get("time_scale")) and 1 <= cfg["time_scale"] <= validate.MAX_LENGTH,
             f"model_config['time_scale'] = {cfg.get('time_scale')!r}, expected a whole number of frames "
             f"from 1 to {validate.MAX_LENGTH}")
        need(isinstance(cfg.get("gate"), bool), f"model_config['gate'] = {cfg.get('gate')!r}, expected true or false")
    need((cfg["pose_size"] - 3) % 4 == 0, f"pose_size {cfg['pose_size']} is not 3 + 4 J")
    J = (cfg["pose_size"] - 3) // 4
    skel = meta.get("skeleton")
    need(isinstance(skel, dict), "no 'skeleton'")
    names, parents, offsets = skel.get("names"), skel.get("parents"), skel.get("offsets")
    need(isinstance(names, list) and len(names) == J and all(isinstance(n, str) and n.strip() for n in names),
         f"skeleton names: expected {J} strings, not empty")
    need(len(set(names)) == J, f"skeleton names: {sorted({n for n in names if names.count(n) > 1})} more than once; "
                               "each joint needs its own name")
    need(isinstance(parents, list) and len(parents) == J and parents[:1] == [-1]
         and all(_is_int(p) and 0 <= p < j for j, p in enumerate(parents) if j),
         f"skeleton parents: expected {J} ints, -1 first, each parent before its child")
    try:
        off = np.asarray(offsets, dtype=np.float64)
    except (TypeError, ValueError):
        off = None
    need(off is not None and off.shape == (J, 3) and np.isfinite(off).all(), f"skeleton offsets: expected ({J}, 3) finite numbers")
    norm = meta.get("normalisation")
    need(isinstance(norm, dict), "no 'normalisation'")
    for k in ("root_mean", "root_std"):
        v = norm.get(k)
        need(isinstance(v, list) and len(v) == 3 and all(_is_number(x) for x in v),
             f"normalisation[{k!r}]: expected 3 finite numbers")
    need(all(x > 0 for x in norm["root_std"]), "normalisation['root_std'] must be positive")
    fps = meta.get("fps")
    need(_is_number(fps) and MIN_FPS <= fps <= MAX_FPS, f"fps {fps!r}, expected a number from {MIN_FPS} to {MAX_FPS}")
    need(_is_int(meta.get("transition_length")) and meta["transition_length"] == cfg["transition"],
         "transition_length differs from model_config['transition']")


def _norm_vectors(meta, D):
    """The ``(D,)`` float32 mean and std of the normaliser (root translation only)."""
    mean = np.zeros(D, np.float32)
    std = np.ones(D, np.float32)
    mean[:3] = meta["normalisation"]["root_mean"]
    std[:3] = meta["normalisation"]["root_std"]
    return mean, std


def default_path():
    """Path of the shipped model, ``qtg_runtime/models/qtg.npz``."""
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "models", "qtg.npz")


def load_model(path=None, gate=True):
    """Load a QTG weight file (default: the shipped model) as a :class:`Model`.
    ``gate=False`` turns the safety gate off (the full learned correction, always)."""
    if path is None:
        path = default_path()
    path = files.path_of(path, "model path")
    weights, meta = read(path)
    return Model(weights, meta, path=path, gate=gate)


# ----------------------------------------------------------------------------- the model

class Model:
    """A loaded QTG model: :meth:`run` (model space) and :meth:`generate_transition`
    (world space). Immutable after construction and safe to share between threads."""

    def __init__(self, weights, meta, path=None, gate=True):
        self.meta = meta
        self.path = path
        self.weights = weights
        cfg = meta["model_config"] if gate else dict(meta["model_config"], gate=False)
        self.config = dict(cfg)
        self.pose_size = cfg["pose_size"]
        self.transition_length = cfg["transition"]
        self.kind = meta["kind"]
        skel = meta["skeleton"]
        self.joint_names = tuple(skel["names"])
        self.num_joints = len(self.joint_names)
        self.parents = np.array(skel["parents"], dtype=np.int64)
        self.offsets = np.array(skel["offsets"], dtype=np.float64)
        self.parents.flags.writeable = False
        self.offsets.flags.writeable = False
        self.fps = float(meta["fps"])
        self.license = meta.get("license")
        self.attribution = meta.get("attribution")
        self.training = dict(meta.get("training") or {})
        self.sha256 = meta["weights_sha256"]
        self.has_gate = bool(cfg["gate"])
        # The legs for the foot clean-up (qtg_runtime.feet), found by name; None: no feet found.
        self.feet = feet.prepare(self.offsets, self.parents, feet.find_feet(self.joint_names, self.parents))
        self._base = _fold(weights, cfg)
        self._folds = {}  # length -> fold of that length (_fold_length), filled on first use
        self._folds_lock = threading.Lock()
        self._local = threading.local()

    def __repr__(self):
        c = self.config
        return (f"<qtg_runtime.Model {self.kind} D={c['pose_size']} latent={c['latent']} hidden={c['hidden']} "
                f"gru={c['gru']} base={c['base']} T={c['transition']} J={self.num_joints} from {self.path}>")

    # --- model space ---------------------------------------------------------

    def run(self, past, target, length=None, return_confidence=False):
        """The transition between model-space context frames.

        past ``(B, 2, D)`` and target ``(B, 2, D)`` pose vectors in the relativised
        model space of :mod:`qtg_runtime.space` (any array-like; float32 is used).
        Returns ``(B, N, D)`` float32 with unit quaternions, ``N = length`` (default
        :attr:`transition_length`). Leading dimensions other than one batch axis are
        allowed: ``(..., 2, D)`` gives ``(..., N, D)``. With ``return_confidence``, also
        the safety gate's weight on the learned correction, ``(...,)`` in ``[0, 1]``
        (ones for a model without a gate).
        """
        n = self._length(length)
        context, lead = self._context(past, target)
        out, gate = self._forward(context, n)
        out = out.reshape(lead + (n, self.pose_size))
        return (out, gate.reshape(lead)) if return_confidence else out

    def run_reference(self, past, target, length=None, return_confidence=False):
        """:meth:`run` done the plain way, in float64 (returns float64)."""
        n = self._length(length)
        context, lead = self._context(past, target)
        out, gate = _reference(self.weights, self.config, context.astype(np.float64), n)
        out = out.reshape(lead + (n, self.pose_size))
        return (out, gate.reshape(lead)) if return_confidence else out

    def _length(self, length):
        return self.transition_length if length is None else validate.check_length(length)

    def _fold_of(self, n):
        """The fast path's matrices for length ``n`` (made once per length, then shared)."""
        fold = self._folds.get(n)
        if fold is None:
            with self._folds_lock:
                fold = self._folds.get(n)
                if fold is None:
                    fold = self._folds[n] = _fold_length(self._base, n)
        return fold

    def _context(self, past, target):
        """``(context (B, 4, D) float32, leading shape)`` from validated inputs."""
        past, target = np.asarray(past), np.asarray(target)
        D = self.pose_size
        for name, a in (("past", past), ("target", target)):
            if a.ndim < 3 or a.shape[-2:] != (2, D):
                raise ValueError(f"{name}: expected shape (B, 2, {D}) (model-space pose vectors of 2 frames), got {a.shape}")
            if a.dtype.kind not in "fiu":
                raise ValueError(f"{name}: expected real numbers, got dtype {a.dtype}")
        if past.shape[:-2] != target.shape[:-2]:
            raise ValueError(f"past {past.shape} and target {target.shape}: the leading (batch) dimensions differ")
        lead = past.shape[:-2]
        with np.errstate(over="ignore"):  # float64 values beyond float32's range become inf: refused below
            context = np.concatenate((past.reshape(-1, 2, D), target.reshape(-1, 2, D)), axis=1, dtype=np.float32)
            finite = math.isfinite(np.add.reduce(context, None))
        if not finite:
            validate.check_finite(past, "past")
            validate.check_finite(target, "target")
        if not finite or (context.size and np.abs(context[..., :3]).max() > MAX_DISTANCE_CM):
            _too_far(context, lead)
        return context, lead

    def _forward(self, context, n):
        """Fast path: ``context`` ``(B, 4, D)`` float32 ``[past0, past1, target0, target1]``
        -> ``(out (B, n, D) float32, gate (B,) float32)``. Large batches go in chunks of
        ``_CHUNK`` (their buffers then stay in cache, and are reused)."""
        B = context.shape[0]
        fold = self._fold_of(n)
        out = np.empty((B, n, self.pose_size), np.float32)
        gate = np.ones(B, np.float32)
        for i in range(0, B, _CHUNK):
            j = min(B, i + _CHUNK)
            _run_fast(fold, context[i:j], self._workspace(fold, j - i), out[i:j], gate[i:j])
        return out, gate

    def _workspace(self, fold, B):
        """This thread's buffers for chunk size ``B`` at the fold's length."""
        cache = self._local.__dict__
        key = (fold.sizes[-1], B)
        ws = cache.get(key)
        if ws is None:
            if len(cache) >= _CACHED_SIZES:
                cache.pop(next(iter(cache)))
            ws = cache[key] = _workspace(fold, B)
        return ws

    # --- world space ---------------------------------------------------------

    def generate_transition(self, past_root, past_rot, target_root, target_rot, length=None, return_confidence=False,
                            plant_feet=True):
        """The transition between two world-space context clips.

        past_root ``(..., 2, 3)``: root positions (cm) of the 2 frames before the gap;
        past_rot ``(..., 2, J, 4)``: their rotations (w, x, y, z) of the model's joints
        in :attr:`joint_names` order, the root's global, the others local;
        target_root ``(..., 2, 3)`` and target_rot ``(..., 2, J, 4)``: the 2 frames
        after the gap. Quaternions need not be unit or sign-consistent. The arguments are
        checked as :mod:`qtg_runtime.validate` says (the baselines' check): a ``ValueError``
        names the argument, e.g. a root more than :data:`MAX_DISTANCE_CM` from the first
        past frame's ground point (:func:`qtg_runtime.validate.check_distance`).

        Returns ``(root (..., N, 3), rot (..., N, J, 4))`` in the same world frame,
        ``N = length`` (default :attr:`transition_length`; any length from 1 frame):
        the inputs are relativised to the first past frame (position on the ground
        and heading), the model is run, and the result is put back. float64 inputs
        give float64 results, otherwise float32. With ``return_confidence``, also the
        safety gate's weight ``(...,)`` in ``[0, 1]`` on what the model adds to
        interpolation (0: the transition is :func:`qtg_runtime.baselines.interpolation`;
        ones for a model without a gate). ``plant_feet`` (default on): the NumPy foot
        clean-up :func:`qtg_runtime.feet.plant` keeps the feet where they are planted (a
        two-bone IK of each leg, faded in and out); it is the runtime's post-process, not
        part of the network (``run`` and the ONNX graph do not have it).
        """
        J = self.num_joints
        T = self._length(length)
        pr, qp, tr, qt = (validate.as_array(name, a)
                          for name, a in zip(validate.NAMES, (past_root, past_rot, target_root, target_rot)))
        lead = validate.lead_shape("past_root", pr, (2, 3), None)
        validate.lead_shape("past_rot", qp, (2, J, 4), lead, self.joint_names)
        validate.lead_shape("target_root", tr, (2, 3), lead)
        validate.lead_shape("target_rot", qt, (2, J, 4), lead, self.joint_names)
        dtype = np.float64 if np.dtype(np.float64) in (pr.dtype, qp.dtype, tr.dtype, qt.dtype) else np.float32
        B = math.prod(lead)
        if B == 0:
            empty = np.zeros(lead + (T, 3), dtype), np.zeros(lead + (T, J, 4), dtype)
            return empty + (np.ones(lead, np.float32),) if return_confidence else empty
        # The 4 context frames in float64: every rotation (B, 4, J, 4), and the root's
        # [position, rotation] (B, 4, 7), which the heading transform acts on.
        rot = np.concatenate((qp.reshape(B, 2, J, 4), qt.reshape(B, 2, J, 4)), axis=1, dtype=np.float64)
        root = np.empty((B, 4, 7))
        root[:, :2, :3] = pr.reshape(B, 2, 3)
        root[:, 2:, :3] = tr.reshape(B, 2, 3)
        root[:, :, 3:] = rot[:, :, 0]
        with np.errstate(over="ignore", invalid="ignore"):  # a sum of huge values may overflow: checked below
            finite = math.isfinite(np.add.reduce(rot, None)) and math.isfinite(np.add.reduce(root, None))
        if not finite:
            for name, a in zip(validate.NAMES, (pr, qp, tr, qt)):
                validate.check_finite(a, name)
        validate.check_distance(root[:, :, :3], lead)  # in float64, before model space's float32
        with np.errstate(over="ignore"):
            norm2 = _vecdot(rot, rot)  # (B, 4, J)
        if not math.isfinite(norm2.max()):  # quaternions of huge scale: rescale them first (any scale is allowed)
            rot /= np.abs(rot).max(axis=-1, keepdims=True)
            root[:, :, 3:] = rot[:, :, 0]
            norm2 = _vecdot(rot, rot)
        if norm2.min() < validate.MIN_NORM2:
            validate.check_nonzero_quaternions(qp, "past_rot", self.joint_names, lead)
            validate.check_nonzero_quaternions(qt, "target_rot", self.joint_names, lead)
        planting = plant_feet and self.feet is not None
        if planting:  # the world-space context, unit quaternions, for the foot clean-up
            unit = rot / np.sqrt(norm2)[..., None]
            feet_context = (root[:, :2, :3].reshape(lead + (2, 3)), unit[:, :2].reshape(lead + (2, J, 4)),
                            root[:, 2:, :3].reshape(lead + (2, 3)), unit[:, 2:].reshape(lead + (2, J, 4)))
        context, frame = _to_model_space(root, rot, norm2)
        out, gate = self._forward(context, T)
        out = _to_world(out, frame, dtype)
        result = out[..., :3].reshape(lead + (T, 3)), out[..., 3:].reshape(lead + (T, J, 4))
        if planting:
            result = feet.plant(*result, self.offsets, self.parents, self.feet, context=feet_context)
        return result + (gate.reshape(lead),) if return_confidence else result


def _too_far(context, lead):
    """The ValueError for context frames too far apart (model space, float32)."""
    with np.errstate(invalid="ignore"):
        b, f = (int(i) for i in np.argwhere(~(np.abs(context[..., :3]).max(axis=-1) <= MAX_DISTANCE_CM))[0])
    name = "past_root" if f < 2 else "target_root"
    where = f"frame {f % 2}" + (f", batch item {tuple(int(i) for i in np.unravel_index(b, lead))}" if lead else "")
    d = float(np.linalg.norm(context[b, f, :3].astype(np.float64)))
    raise ValueError(f"{name}: {where} is {d:.3g} cm from the first past frame's ground point; the model works on "
                     f"context frames within {MAX_DISTANCE_CM:.0e} cm of each other")


# ----------------------------------------------------------------------------- world <-> model space

# Heading of a root rotation q (any scale): the ground-plane forward (+Z) axis it
# gives is (fx, fz) = (2 (x z + w y), w^2 - x^2 - y^2 + z^2) = (q . (q @ A)[:4], q . (q @ A)[4:]).
_HEADING = np.zeros((4, 8))
_HEADING[[2, 3, 0, 1], [0, 1, 2, 3]] = 1.0
_HEADING[[0, 1, 2, 3], [4, 5, 6, 7]] = [1.0, -1.0, -1.0, 1.0]


def _left_mul_matrix(w, x, y, z):
    """``(4, 4)``: the matrix of ``p -> (w, x, y, z) * p`` on column vectors ``p``."""
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def _frame_matrix(cos_a, cos_half, sin_a, sin_half, one):
    """``(7, 7)``: the transform ``local = world @ T`` of a row vector ``[root position,
    root quaternion]`` into the frame of heading ``a`` (``heading = (cos a/2, 0, sin a/2, 0)``):
    positions turn by ``-a`` about +Y, height kept (``p @ R_y(a) = R_y(-a) p``), and the
    quaternion is multiplied by ``inv(heading)`` from the left. Every entry is one of
    the five numbers or 0, so ``T`` is linear in them (:data:`_FRAME`)."""
    T = np.zeros((7, 7))
    T[:3, :3] = [[cos_a, 0.0, sin_a], [0.0, one, 0.0], [-sin_a, 0.0, cos_a]]  # R_y(a)
    T[3:, 3:] = _left_mul_matrix(cos_half, 0.0, -sin_half, 0.0).T  # inv(heading) * q, as a row vector
    return T


# (5, 49): T = ([cos a, cos a/2, sin a, sin a/2, 1] @ _FRAME).reshape(7, 7), the batched
# _frame_matrix in one product (its coefficient of each of the five numbers).
_FRAME = np.stack([_frame_matrix(*e).ravel() for e in np.eye(5)]) + 0.0  # + 0.0: no negative zeros
_ORIGIN = np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
# a -> a * _TRIG_SCALE + _TRIG_SHIFT = (a, a/2, a - pi/2, a/2 - pi/2, 0): their
# cosines are the five numbers above.
_TRIG_SCALE = np.array([1.0, 0.5, 1.0, 0.5, 0.0])
_TRIG_SHIFT = np.array([0.0, 0.0, -0.5 * np.pi, -0.5 * np.pi, 0.0])


def _einsum_vecdot(a, b):
    """Dot products over the last axis: ``(..., n), (..., n) -> (...)``."""
    return np.einsum("...i,...i->...", a, b)


_vecdot = getattr(np, "vecdot", _einsum_vecdot)  # np.vecdot (numpy >= 2.0) is one call too, and faster


def _heading_trig(q0):
    """``(B, 5)`` ``[cos a, cos a/2, sin a, sin a/2, 1]`` of the heading angle ``a`` of root
    rotations ``q0`` ``(B, 4)`` (any scale): ``a = atan2(fx, fz)`` of the ground-plane
    forward axis they give, as :func:`qtg_runtime.skeleton.heading_angle` (which turns
    towards the up axis's heading where the forward axis is steep). One rotation is done
    on Python floats (a few NumPy calls cost more than the arithmetic)."""
    if len(q0) == 1:
        w, x, y, z = q0[0].tolist()
        n2 = w * w + x * x + y * y + z * z
        fx, fz = 2.0 * (x * z + w * y) / n2, (w * w - x * x - y * y + z * z) / n2
        steep = 1.0 - math.hypot(fx, fz) / skeleton.STEEP
        if steep > 0.0:  # forward nearly vertical: the rare, careful way
            v = skeleton.ground_heading_vector(*_axes(q0 / math.sqrt(n2)))[0]
            fx, fz = float(v[0]), float(v[1])
        a = math.atan2(fx, fz)
        return np.array([[math.cos(a), math.cos(0.5 * a), math.sin(a), math.sin(0.5 * a), 1.0]])
    f = _vecdot((q0 @ _HEADING).reshape(len(q0), 2, 4), q0[:, None]) / _vecdot(q0, q0)[:, None]  # (fx, fz), unit
    steep = np.hypot(f[:, 0], f[:, 1]) < skeleton.STEEP
    if steep.any():
        f[steep] = skeleton.ground_heading_vector(*_axes(q0[steep] / np.linalg.norm(q0[steep], axis=-1, keepdims=True)))
    return np.cos(np.arctan2(f[:, :1], f[:, 1:]) * _TRIG_SCALE + _TRIG_SHIFT)


def _axes(q):
    """Forward (+Z) and up (+Y) axes ``(B, 3)`` each of unit quaternions ``q`` ``(B, 4)``."""
    n = len(q)
    return (quat.rotate(q, np.broadcast_to(skeleton.FORWARD, (n, 3))), quat.rotate(q, np.broadcast_to(skeleton.UP, (n, 3))))


def _to_model_space(root, rot, norm2):
    """Relativise context frames to the first, as :func:`qtg_runtime.space.relativise`
    and then :func:`qtg_runtime.space.canonical_signs` do, in few NumPy calls.

    root ``(B, 4, 7)`` float64 ``[position, rotation]`` of the root in the 4 context
    frames; rot ``(B, 4, J, 4)`` float64 rotations of every joint (the root's too; any
    scale; overwritten), norm2 ``(B, 4, J)`` their squared norms. Returns ``(context
    (B, 4, D) float32 with unit, canonically signed quaternions, frame)``;
    ``frame = (T7 (B, 7, 7), offset (B, 1, 7))`` maps ``[root position, root
    quaternion]``: ``local = (world - offset) @ T7``.
    """
    B, J = rot.shape[0], rot.shape[2]
    T7 = (_heading_trig(root[:, 0, 3:]) @ _FRAME).reshape(B, 7, 7)
    offset = root[:, :1] * _ORIGIN  # ground point under the first root
    local = np.matmul(root - offset, T7)
    rot[:, :, 0] = local[:, :, 3:]
    # Signs: w >= 0 on frame 0, then each frame nearest the one before; and unit length.
    flip = np.empty((B, 4, J), bool)
    np.less(rot[:, 0, :, 0], 0.0, out=flip[:, 0])
    np.less(_vecdot(rot[:, 1:], rot[:, :-1]), 0.0, out=flip[:, 1:])
    np.logical_xor.accumulate(flip, axis=1, out=flip)
    scale = np.sqrt(norm2)
    np.divide(1.0, scale, out=scale)
    np.negative(scale, out=scale, where=flip)
    np.multiply(rot, scale[..., None], out=rot)
    context = np.empty((B, 4, 3 + 4 * J), np.float32)
    context[..., :3] = local[..., :3]
    context[..., 3:] = rot.reshape(B, 4, 4 * J)
    return context, (T7, offset)


def _to_world(out, frame, dtype):
    """Model-space transitions ``(B, T, D)`` back in the world frame of
    :func:`_to_model_space`: pose vectors ``(B, T, D)`` of ``dtype``."""
    T7, offset = frame
    world = out.astype(dtype, copy=False)  # float32: ``out`` itself (a fresh array of this call)
    world[..., :7] = np.matmul(out[..., :7], T7.transpose(0, 2, 1)) + offset
    return world


# ----------------------------------------------------------------------------- reference forward

def _leaky(x):
    return np.where(x >= 0.0, x, LEAKY_SLOPE * x)


def _sigmoid(x):
    with np.errstate(over="ignore"):  # exp(-x) = inf for very negative x: sigmoid 0
        return 1.0 / (1.0 + np.exp(-x))


def _reference(weights, cfg, context, n):
    """``QTG.forward`` transcribed: context ``(B, 4, D)`` -> ``(out (B, n, D), gate (B,))``, float64."""
    w = {k: np.asarray(v, np.float64) for k, v in weights.items()}
    mean, std = w["norm.mean"], w["norm.std"]

    def encoder(x):
        return _leaky(x @ w["encoder.0.weight"].T + w["encoder.0.bias"]) @ w["encoder.2.weight"].T + w["encoder.2.bias"]

    def decoder(z):
        return _leaky(z @ w["decoder.0.weight"].T + w["decoder.0.bias"]) @ w["decoder.2.weight"].T + w["decoder.2.bias"]

    def gru_cell(x, h):  # torch.nn.GRUCell, gates (r, z, n)
        gi = x @ w["gru.weight_ih"].T + w["gru.bias_ih"]
        gh = h @ w["gru.weight_hh"].T + w["gru.bias_hh"]
        i_r, i_z, i_n = np.split(gi, 3, axis=-1)
        h_r, h_z, h_n = np.split(gh, 3, axis=-1)
        r = _sigmoid(i_r + h_r)
        u = _sigmoid(i_z + h_z)
        n = np.tanh(i_n + r * h_n)
        return (1.0 - u) * n + u * h

    c = (context - mean) / std  # (B, 4, D), normalised
    codes = encoder(c)  # (B, 4, L)
    z_prev, z, z_target, z_target1 = (codes[:, k] for k in range(4))
    target_vel = z_target1 - z_target
    B = context.shape[0]
    h = np.zeros((B, w["gru.weight_hh"].shape[1]))
    zs = []
    for tau in form.time_to_arrival(n, cfg["time_scale"]):
        x = np.concatenate([z - z_prev, z_target - z, target_vel, np.full((B, 1), tau)], axis=-1)
        h = gru_cell(x, h)
        z_prev, z = z, z + h @ w["out.weight"].T + w["out.bias"]
        zs.append(z)
    y = decoder(np.stack(zs, axis=1))
    gate = np.ones(B)
    if cfg["base"] != "none":
        if cfg["gate"]:
            features = form.gate_features(context, y * std, codes, std[:3], w["code_mean"], w["code_std"], cfg["time_scale"])
            gate = form.gate(features, w["gate_weight"], w["gate_bias"][0])
        window = form.seam_window(cfg.get("window", "none"), n)[:, None]
        y = y * window + np.einsum("tk,bkd->btd", form.blend_matrix(cfg["base"], n), c)
        if cfg["gate"]:
            line = form.interpolation_line(c, n)
            y = line + gate[:, None, None] * (y - line)
    y = y * std + mean
    root, q = y[..., :3], y[..., 3:].reshape(y.shape[:-1] + (-1, 4))
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-8)
    return np.concatenate([root, q.reshape(y.shape[:-1] + (-1,))], axis=-1), gate


# ----------------------------------------------------------------------------- fast path

class Fold(NamedTuple):
    """The fast path's constants (docs/fold.md): float32 arrays, read-only, each
    on a 64-byte boundary (:func:`_aligned`). :func:`_fold` fills the fields that do not
    depend on the length (the others are None there), :func:`_fold_length` those that do.
    ``W`` is the padded width of a step row, ``DP`` of an output row."""

    sizes: tuple            # (D, L, H, G, n); n is None before _fold_length
    # encoder
    mean: np.ndarray        # (D,): subtracted from the context first
    enc1: np.ndarray        # (D + 1, H): [x - mean, 1] -> layer 1, normalisation folded in
    enc2: np.ndarray        # (H, L): layer 2, without its bias (it cancels in differences)
    # recurrence: state s = [h, o, tau, 1] (G + L + 2)
    M: np.ndarray           # (G + L + 2, W): s -> q = [-a_r, -a_u, i_n, g_n, o', tau', 1, 0...]
    Mt: np.ndarray          # (W, G + L + 2): M for feature-major batches
    M_o: np.ndarray         # (G + L + 2, L): M's offset columns (the last offset)
    M_ot: np.ndarray        # (L, G + L + 2)
    V: np.ndarray           # (L, 3G): target_vel -> r/u/n columns
    Vt: np.ndarray          # (3G, L)
    V1: np.ndarray          # (L + 1, 3G): [target_vel, 1] -> M's constant row (batch 1)
    N0_base: np.ndarray     # (3L + 1, W) float64: step 0's matrix less its time terms
    N0_time: tuple          # (signed w_tau (3G,), column of tau in q)
    N0: np.ndarray          # (3L + 1, W), per length: [z1 - z0, z_target - z1, target_vel, 1] -> q_0
    N0t: np.ndarray         # (W, 3L + 1), per length
    # decoder and output
    dec1: np.ndarray        # (L + 1, H): [z - b_e2, 1] -> layer 1
    dec2: np.ndarray        # (H, DP): layer 2 times std, without its bias
    P_const: np.ndarray     # (3, DP): the rows [layer 2's bias times std, mean, pad one] of the output product
    P: np.ndarray           # (n, 7), per length: blend, bias and mean weights of each frame
    window: object          # (n, 1) seam window, per length; None where it is all ones
    quat_sum: np.ndarray    # (DP, J + 1): y^2 -> each joint's squared norm, and the pad one
    quat_spread: np.ndarray  # (J + 1, DP): norms -> their joint's columns (1 on the root's)
    # safety gate and interpolation line (docs/fold.md, "The safety gate")
    gate: bool
    gate_weight: np.ndarray  # (7,)
    gate_bias: float
    code_shift: np.ndarray  # (4 L,): code_mean - b_e2, for each of the 4 codes
    time_scale: int
    gate_squares: np.ndarray  # (6, N): the gate's row (_squares_layout) -> the 6 mean squares, GATE_EPS included
    gate_log_weight: np.ndarray  # (6,): 0.5 gate_weight[:6], on the logs of the mean squares
    gate_frames: np.ndarray  # (2, 2 n), per length: [y; y^2] (2 n rows) -> their means over the frames
    gate_const: float       # per length: gate_weight[6] log(n / S) + gate_bias (the length feature)
    line_times: np.ndarray  # (2, n + 1), per length: [1 - s, s] with s = t / (n + 1), the slerp's angle fractions,
                            # then [1, 0] (s = 0, a frame whose sines are sin(theta) and 0)
    # what _fold_length needs
    blend_kind: str         # form.blend_matrix kind
    window_kind: str


class Step(NamedTuple):
    """Views of one step in a workspace's ``buf`` (slabs ``k`` and ``k + 1``)."""

    s: object               # [h_k, o_{k-1}, tau_k, 1] (slab k); None for step 0 (its q comes from N0)
    q: np.ndarray           # slab k + 1
    rui: np.ndarray         # q's r, u and i_n rows: the target-velocity term adds here
    ru: np.ndarray          # -a_r, -a_u -> 1 / r, 1 / u
    r: np.ndarray
    u: np.ndarray
    i: np.ndarray           # i_n, then scratch
    g: np.ndarray           # g_n, then n, then h_{k+1}
    h: np.ndarray           # h_k (slab k's g rows; zeros for step 0)


class Workspace(NamedTuple):
    """One thread's buffers for a batch of ``B`` at one length ``T``, and the views the
    fast path writes through: float32, 64-byte aligned. At ``B = 1`` the step views are
    vectors and the products are row-vector products; above, they are feature-major
    ``(rows, B)`` (docs/fold.md, "Layouts")."""

    # encoder
    centred: np.ndarray     # (4B, D + 1): [context - mean, 1]
    centred_x: np.ndarray   # (B, 4, D) view
    a: np.ndarray           # (4B, H)
    a_tmp: np.ndarray       # (4B, H)
    e: np.ndarray           # (4B, L): codes less b_e2
    e_next: np.ndarray      # (B, 3, L) views: codes 1..3 and 0..2
    e_prev: np.ndarray
    x0: np.ndarray          # (B, 3L + 1): [z1 - z0, z_target - z1, target_vel, 1]
    x0_diff: np.ndarray     # (B, 3, L) view
    x0_in: np.ndarray       # x0 as the step-0 product takes it: (3L + 1,) or (3L + 1, B)
    tv: np.ndarray          # target_vel: batch 1 [target_vel, 1] (L + 1,); above (L, B)
    tv_term: np.ndarray     # batch 1: M's constant row (3G,); above (3G, B), added each step
    # recurrence
    M: np.ndarray           # batch 1: a private copy of fold.M; above fold.Mt
    one: object             # 1.0, or (2G,) ones at batch 1
    buf: np.ndarray         # (T + 2, W) or (T + 2, W, B): slab k + 1 is step k's q
    q0: np.ndarray          # slab 1
    steps: tuple            # T Steps
    last_in: np.ndarray     # [h_T, o_{T-1}, tau_T, 1] (slab T)
    last_out: np.ndarray    # o_T (slab T + 1)
    # decoder and output, rows (b, t)
    e2: np.ndarray          # z_target less b_e2
    offsets: np.ndarray     # o_1 .. o_T, (T, L) or (B, T, L) view of buf
    z: np.ndarray           # (B, T, L + 1): [z_t - b_e2, 1]
    z_out: np.ndarray       # (B, T, L) view (batch 1: (T, L))
    z2: np.ndarray          # (BT, L + 1) view
    h1: np.ndarray          # (BT, H)
    h1_tmp: np.ndarray
    y: np.ndarray           # (BT, DP): the output rows
    y_bt: np.ndarray        # (B, T, DP) view
    y_d: np.ndarray         # (BT, D) view
    yy: np.ndarray          # (BT, DP)
    norm_j: np.ndarray      # (BT, J + 1)
    norm: np.ndarray        # (BT, DP)
    norm_d: np.ndarray      # (BT, D) view
    ext: np.ndarray         # (B, 7, DP): [c1 - c0, c2 - c1, c3 - c2, c1, dec_bias, mean, pad one]; (B, K, DP) with a gate
    ext_diff: np.ndarray    # (B, 3, D) view
    ext_c1: np.ndarray      # (B, D) view
    ext2: np.ndarray        # ext as the blend product takes it: (7, DP) or (B, 7, DP); (K, DP) or (B, K, DP) with a gate
    P: np.ndarray           # the blend product's weights: fold.P, or with a gate the call's own (T + 1, K) or (B, T + 1, K)
    blend: np.ndarray       # (B, T, DP); with a gate (B, T + 1, DP), the last frame unused (_gate_workspace)
    blend_prod: np.ndarray  # blend as the product writes it, (T, DP) or (T + 1, DP) at batch 1
    blend_out: np.ndarray   # its first T frames, (T, DP) at batch 1
    y_add: np.ndarray       # y, shaped as blend_out
    # safety gate and interpolation line, None without a gate; batch 1 drops the B axis
    # (docs/fold.md, "The safety gate"). K = 9 + 2 J: ext's rows, P's columns.
    squares: object         # (B, N): the gate's row (_squares_layout)
    sq_means: object        # (2, B, DP) view: the frames' means of y and of y^2
    sq_context: object      # (B, 3, DP) view: the squared context differences
    sq_codes: object        # (B, 4 L) view: the squared centred codes
    yy_bt: object           # (B, T, DP) view of yy: y^2
    y_gate: object          # y, (T, DP) at batch 1, else (B, T, DP)
    y_pair: object          # [y; yy]: (2 T, DP) at batch 1, else (2, B, T, DP)
    frame_means: object     # fold.gate_frames at batch 1, else its (T,) 1 / T
    ext_diff_rows: object   # (B, 3, DP) view of ext: the context differences, padding (zeros) included
    codes: object           # (B, 4 L) view of e
    means: object           # (B, 6): the gate's mean squares
    logs: object            # (B, 6): their logs
    g_col: object           # (B, 1, 1): the gate (None at batch 1, where it is a float)
    g_max: object           # (B, 1, 1): max(g, _MIN_GATE)
    rest_col: object        # (B, 1, 1): (1 - g) / g
    PT: object              # (B, K, T + 1): P's memory (P is its transpose): the slerp's rows are contiguous
    P_angles: object        # (B, 2 J, T + 1) view of PT: (1 - s) theta_j, s theta_j, then their sines
    ext_pad: object         # (B, 1) view of ext: the pad one's row's 1, 1 / g with a gate
    ext_roots: object       # (B, 2, 3) view of ext rows 1, 3: the root's c2 - c1 and c1
    ext_root: object        # (B, 2, 3) view of ext rows 7, 8: ext_roots times (1 - g) / g
    ext_quat: object        # (B, 2, J, 4) strided view of ext rows 9 ..: each end's quaternion of each joint, in its own row
    thetas: object          # (B, 2 J, 2): the slerp's angles theta_j at [j, 0] and [J + j, 1], else 0
    theta: object           # (B, 2, J) strided view of thetas' angles: arccos writes both copies at once
    sin_theta: object       # (B, J) view of P_angles: the sines' frame's sin(theta)
    quat_scale: object      # (B, J): (1 - g) / (g sin(theta))
    quat_scale_b: object    # quat_scale shaped to multiply ext_quat: (J, 1) or (B, 1, J, 1)


_GATE_FIELDS = Workspace._fields[Workspace._fields.index("squares"):]  # None without a gate


def _fold(weights, cfg):
    """The :class:`Fold` of a model's weights, less its per-length fields (computed in
    float64, stored float32). The algebra is in docs/fold.md."""
    w = {k: np.asarray(v, np.float64) for k, v in weights.items()}
    D, L, H, G = (cfg[k] for k in ("pose_size", "latent", "hidden", "gru"))
    scale = cfg["time_scale"]  # the time input falls by 1 / scale a step (form.time_to_arrival)
    mean, std = w["norm.mean"], w["norm.std"]
    W_ih, W_hh, b_ih, b_hh = w["gru.weight_ih"], w["gru.weight_hh"], w["gru.bias_ih"], w["gru.bias_hh"]
    W_o, b_o = w["out.weight"], w["out.bias"]
    W_vel, W_off, W_tv, w_tau = W_ih[:, :L], W_ih[:, L:2 * L], W_ih[:, 2 * L:3 * L], W_ih[:, 3 * L]
    sign = np.concatenate([-np.ones(2 * G), np.ones(G)])  # negate r, u; keep n
    Q = 4 * G + L
    width = -(-(Q + 2) // 64) * 64  # W: whole cache lines
    r3, g_, o_, tau_, one_ = slice(0, 3 * G), slice(3 * G, 4 * G), slice(4 * G, Q), Q, Q + 1
    b_hh_ru = np.concatenate([b_hh[:2 * G], np.zeros(G)])  # the hidden bias that adds to the input's

    def gates(m):  # (3G, k) map into the r/u/i_n columns, signed: (k, 3G)
        return (m * sign[:, None]).T

    # Encoder with the normalisation folded in (the mean is subtracted from the
    # context first: folding it into the bias would cancel large terms in float32).
    enc1 = np.vstack([(w["encoder.0.weight"] / std).T, w["encoder.0.bias"]])
    # Step matrix: rows h, o, tau, 1.
    M = np.zeros((G + L + 2, width))
    M[:G, r3] = gates((W_vel - W_off) @ W_o + np.concatenate([W_hh[:2 * G], np.zeros((G, G))]))
    M[:G, g_] = W_hh[2 * G:].T
    M[:G, o_] = -W_o.T
    M[G:G + L, r3] = gates(W_off)
    M[G:G + L, o_] = np.eye(L)
    M[G + L, r3] = sign * w_tau
    M[G + L, tau_] = 1.0
    M[G + L + 1, r3] = sign * ((W_vel - W_off) @ b_o + b_ih + b_hh_ru)
    M[G + L + 1, g_] = b_hh[2 * G:]
    M[G + L + 1, o_] = -b_o
    M[G + L + 1, tau_] = -1.0 / scale
    M[G + L + 1, one_] = 1.0
    V = gates(W_tv)
    # Step 0: rows z1 - z0, z_target - z1, target_vel, 1; its time terms: _fold_length.
    N0 = np.zeros((3 * L + 1, width))
    N0[:L, r3] = gates(W_vel)
    N0[L:2 * L, r3] = gates(W_off)
    N0[L:2 * L, o_] = np.eye(L)
    N0[2 * L:3 * L, r3] = V
    N0[3 * L, r3] = sign * (b_ih + b_hh_ru)
    N0[3 * L, g_] = b_hh[2 * G:]
    N0[3 * L, one_] = 1.0
    # Decoder on [z - b_e2, 1].
    W_d1 = w["decoder.0.weight"]
    dec1 = np.vstack([W_d1.T, W_d1 @ w["encoder.2.bias"] + w["decoder.0.bias"]])
    # Output rows padded to DP columns (a multiple of 32); the last pad column is 1.
    DP = -(-D // 32) * 32
    dec2 = np.zeros((H, DP))
    dec2[:, :D] = (w["decoder.2.weight"] * std[:, None]).T
    P_const = np.zeros((3, DP))
    P_const[0, :D] = w["decoder.2.bias"] * std
    P_const[1, :D] = mean
    P_const[2, DP - 1] = 1.0
    J = (D - 3) // 4
    quat_sum = np.zeros((DP, J + 1))
    quat_sum[3:D, :J] = np.kron(np.eye(J), np.ones((4, 1)))
    quat_sum[DP - 1, J] = 1.0
    quat_spread = quat_sum.T.copy()
    quat_spread[J, :3] = 1.0
    quat_spread[J, D:] = 1.0

    def frozen(a):
        a = _aligned(a)
        a.flags.writeable = False
        return a

    return Fold(
        sizes=(D, L, H, G, None),
        mean=frozen(mean), enc1=frozen(enc1), enc2=frozen(w["encoder.2.weight"].T),
        M=frozen(M), Mt=frozen(M.T), M_o=frozen(M[:, o_]), M_ot=frozen(M[:, o_].T),
        V=frozen(V), Vt=frozen(V.T), V1=frozen(np.vstack([V, M[G + L + 1, r3]])),
        N0_base=N0, N0_time=(sign * w_tau, tau_), N0=None, N0t=None,
        dec1=frozen(dec1), dec2=frozen(dec2), P_const=frozen(P_const), P=None,
        window=None, quat_sum=frozen(quat_sum), quat_spread=frozen(quat_spread),
        gate=bool(cfg["gate"]) and cfg["base"] != "none", gate_weight=frozen(w["gate_weight"]),
        gate_bias=float(w["gate_bias"][0]), code_shift=frozen(np.tile(w["code_mean"] - w["encoder.2.bias"], 4)),
        time_scale=scale, gate_squares=frozen(_gate_weights(D, L, std, w["code_std"], P_const[0])),
        gate_log_weight=frozen(0.5 * w["gate_weight"][:6]), gate_frames=None, gate_const=None,
        line_times=None,
        blend_kind=cfg["base"], window_kind=cfg.get("window", "none"))


def _squares_layout(DP, L):
    """Where the gate's inputs lie in their row (``Workspace.squares``), as offsets
    ``(means, context, codes, one, N)``: ``[means, means + 2 DP)`` the frames' means of the
    correction ``y`` (without its bias ``u``) and of ``y^2``, ``[context, context + 3 DP)``
    the squared context differences ``c1 - c0, c2 - c1, c3 - c2`` (whole padded rows),
    ``[codes, codes + 4 L)`` the squared centred codes, at ``one`` a 1 (for the constant
    terms), ``N`` the row's padded length."""
    one = 5 * DP + 4 * L
    return 0, 2 * DP, 5 * DP, one, -(-(one + 1) // 16) * 16


def _gate_weights(D, L, std, code_std, u):
    """``(6, N)``: the gate's row (:func:`_squares_layout`) -> the mean squares of
    :func:`qtg_runtime.form.gate_features` in its order (the length, the 7th, is
    :attr:`Fold.gate_const`), each plus ``GATE_EPS``. The correction's are of ``y + u``,
    ``u`` the decoder's bias ``(DP,)``: ``mean (y + u)^2 = mean y^2 + 2 u mean y + u^2``."""
    J4, DP = D - 3, len(u)
    means, context, codes, one, N = _squares_layout(DP, L)
    G = np.zeros((6, N))
    per_column = np.zeros((2, DP))
    per_column[0, 3:D] = 1.0 / J4                               # rotations of the correction
    per_column[1, :3] = 1.0 / (3.0 * std[:3] ** 2)              # root of the correction, in root-std units
    G[:2, means:means + DP] = 2.0 * u * per_column
    G[:2, means + DP:context] = per_column
    G[:2, one] = per_column @ (u * u)
    ctx = G[:, context:codes].reshape(6, 3, DP)                 # rows c1 - c0, c2 - c1, c3 - c2
    ctx[2, [0, 2], 3:D] = 1.0 / (2 * J4)                        # velocity of the rotations at both seams
    ctx[3, [0, 2], :3] = 1.0 / (6.0 * std[:3] ** 2)             # velocity of the root
    ctx[4, 1, 3:D] = 1.0 / J4                                   # the gap's rotations
    G[5, codes:one] = np.tile(1.0 / (4 * L * np.asarray(code_std, np.float64) ** 2), 4)  # novelty of the codes
    G[:, one] += form.GATE_EPS
    return G


def _fold_length(base, n):
    """The :class:`Fold` of length ``n``: ``base`` (:func:`_fold`) with its per-length
    fields: step 0's matrix ``N0`` (time inputs ``n / S`` and ``(n - 1) / S``), the
    output weights ``P`` (the blend of ``n`` frames), the seam window and the
    interpolation line's times."""
    D, L, H, G, _ = base.sizes
    S = base.time_scale
    signed_w_tau, tau_ = base.N0_time
    N0 = base.N0_base.copy()
    N0[3 * L, :3 * G] += signed_w_tau * (n / S)
    N0[3 * L, tau_] = (n - 1) / S
    W = form.blend_matrix(base.blend_kind, n)
    window = form.seam_window(base.window_kind, n) if base.blend_kind != "none" else np.ones(n)
    rowsum = W.sum(1)
    P = np.stack([-W[:, 0], W[:, 2] + W[:, 3], W[:, 3], rowsum, window, 1.0 - rowsum, np.ones(n)], axis=1)
    s = np.arange(1, n + 1) / (n + 1)

    def frozen(a):
        a = _aligned(a)
        a.flags.writeable = False
        return a

    return base._replace(sizes=(D, L, H, G, n), N0=frozen(N0), N0t=frozen(N0.T), P=frozen(P),
                         window=None if np.all(window == 1.0) else frozen(window[:, None]),
                         gate_frames=frozen(np.kron(np.eye(2), np.full((1, n), 1.0 / n))),
                         gate_const=float(base.gate_weight[6]) * math.log(n / S) + base.gate_bias,
                         line_times=frozen(np.hstack([np.stack([1.0 - s, s]), [[1.0], [0.0]]])))


def _workspace(fold, B):
    """The :class:`Workspace` for batch ``B`` at the fold's length.

    ``buf`` holds the recurrence: slab ``k + 1`` is step ``k``'s ``q``, whose ``g_n``
    rows end up holding ``h_{k+1}``, so that ``[h_{k+1}, o_k, tau_{k+1}, 1]`` lies
    contiguous in it as the next step's state. Slab 0 holds ``h_0 = 0``; slab ``T + 1``
    gets the last offset.
    """
    D, L, H, G, T = fold.sizes
    S = G + L + 2
    W = fold.M.shape[1]
    DP = fold.dec2.shape[1]

    def zeros(*shape):
        return _aligned(np.zeros(shape, np.float32))

    centred, e, x0 = zeros(B * 4, D + 1), zeros(B * 4, L), zeros(B, 3 * L + 1)
    z, norm = zeros(B, T, L + 1), zeros(B * T, DP)
    y, yy = y_pair = zeros(2, B * T, DP)  # y and y^2 side by side: the gate's frame means take both at once
    K = 9 + 2 * ((D - 3) // 4) if fold.gate else 7  # with a gate, ext has the interpolation line's rows too
    ext, blend = zeros(B, K, DP), zeros(B, T + fold.gate, DP)  # with a gate, the product has the sines' frame too
    centred[:, D] = 1.0
    x0[:, 3 * L] = 1.0
    z[:, :, L] = 1.0
    ext[:, 4:7] = fold.P_const
    e3 = e.reshape(B, 4, L)
    buf = zeros(T + 2, W, B)
    offsets = buf[2:, 4 * G:4 * G + L].transpose(2, 0, 1)  # (B, T, L): o_1 .. o_T
    if B == 1:
        M = _aligned(fold.M)  # private: its constant row takes the call's target-velocity term
        buf = buf[..., 0]
        per_batch = dict(x0_in=x0[0], tv=x0[0, 2 * L:], tv_term=M[S - 1, :3 * G], M=M, one=_aligned(np.ones(2 * G)),
                         e2=e3[0, 2], offsets=offsets[0], z_out=z[0, :, :L], ext2=ext[0], blend_prod=blend[0], blend_out=blend[0, :T],
                         y_add=y)
    else:
        per_batch = dict(x0_in=x0.T, tv=x0[:, 2 * L:3 * L].T, tv_term=zeros(3 * G, B), M=fold.Mt, one=1.0,
                         e2=e3[:, 2:3], offsets=offsets, z_out=z[:, :, :L], ext2=ext, blend_prod=blend, blend_out=blend[:, :T],
                         y_add=y.reshape(B, T, DP))
    steps = []
    for k in range(T):
        q, prev = buf[k + 1], buf[k]
        steps.append(Step(s=prev[3 * G:3 * G + S] if k else None, q=q, rui=q[:3 * G], ru=q[:2 * G], r=q[:G],
                          u=q[G:2 * G], i=q[2 * G:3 * G], g=q[3 * G:4 * G], h=prev[3 * G:4 * G]))
    gated = _gate_workspace(fold, B, ext, y_pair, e) if fold.gate else dict(dict.fromkeys(_GATE_FIELDS), P=fold.P)
    return Workspace(
        centred=centred, centred_x=centred[:, :D].reshape(B, 4, D), a=zeros(B * 4, H), a_tmp=zeros(B * 4, H), e=e,
        e_next=e3[:, 1:], e_prev=e3[:, :-1], x0=x0, x0_diff=x0[:, :3 * L].reshape(B, 3, L),
        buf=buf, q0=buf[1], steps=tuple(steps), last_in=buf[T, 3 * G:3 * G + S], last_out=buf[T + 1, 4 * G:4 * G + L],
        z=z, z2=z.reshape(B * T, L + 1), h1=zeros(B * T, H), h1_tmp=zeros(B * T, H),
        y=y, y_bt=y.reshape(B, T, DP), y_d=y[:, :D], yy=yy, norm_j=zeros(B * T, (D - 3) // 4 + 1),
        norm=norm, norm_d=norm[:, :D], ext=ext, ext_diff=ext[:, :3, :D], ext_c1=ext[:, 3, :D], blend=blend,
        **per_batch, **gated)


def _gate_workspace(fold, B, ext, y_pair, e):
    """The gate's fields of a :class:`Workspace` (batch 1 without the B axis): the gate's
    row, and the blend product's weights ``P`` ``(B, T + 1, K)``, with the columns ``[fold.P, s,
    1, sin((1 - s) theta_j), sin(s theta_j)]`` on ``ext``'s rows ``[c1 - c0, c2 - c1, c3 -
    c2, c1, dec_bias, mean, pad one (1 / g), the root's c2 - c1 and c1, past1's and target0's
    quaternion of each joint]`` (docs/fold.md, "The safety gate"). ``ext``
    ``(B, K, DP)``, ``y_pair`` ``(2, B T, DP)`` (``y``, ``yy``), ``e`` ``(4 B, L)`` are the workspace's."""
    D, L, H, G, T = fold.sizes
    J, DP = (D - 3) // 4, fold.dec2.shape[1]
    means, context, codes, one, N = _squares_layout(DP, L)
    y, yy = y_pair

    def zeros(*shape):
        return _aligned(np.zeros(shape, np.float32))

    squares = zeros(B, N)
    squares[:, one] = 1.0
    # T + 1 frames: the last, at s = 0 (line_times), gives the slerp's rows sin(theta) and 0; its
    # output frame is not used.
    PT = zeros(B, 9 + 2 * J, T + 1)
    PT[:, :7, :T] = fold.P.T                # the model's blend, bias and mean; the pad one (ext holds 1 / g there)
    PT[:, 7, :T] = fold.line_times[1, :T]   # the root's lerp c1 + s (c2 - c1), on rows that carry (1 - g) / g
    PT[:, 8, :T] = 1.0
    # ext row 9 + k J + j holds quaternion k of joint j in columns 3 + 4 j .. 3 + 4 j + 3: a view
    # that steps one row and 4 columns from a joint to the next (zeros elsewhere, never written).
    quat_rows = ext[:, 9:, 3:]
    row, col = quat_rows.strides[1:]
    ext_quat = np.lib.stride_tricks.as_strided(quat_rows, (B, 2, J, 4), (quat_rows.strides[0], J * row, row + 4 * col, col))
    # thetas @ line_times = the angles [(1 - s) theta; s theta] (P_angles): theta_j at [j, 0] and [J + j, 1].
    thetas, quat_scale = zeros(B, 2 * J, 2), zeros(B, J)
    theta = np.lib.stride_tricks.as_strided(thetas, (B, 2, J), (thetas.strides[0], J * thetas.strides[1] + thetas.strides[2],
                                                                 thetas.strides[1]))
    arrays = dict(
        squares=squares, sq_context=squares[:, context:codes].reshape(B, 3, DP), sq_codes=squares[:, codes:one],
        yy_bt=yy.reshape(B, T, DP), ext_diff_rows=ext[:, :3], codes=e.reshape(B, 4 * L), means=zeros(B, 6), logs=zeros(B, 6),
        PT=PT, P_angles=PT[:, 9:], ext_pad=ext[:, 6, DP - 1:], ext_roots=ext[:, 1:4:2, :3],
        ext_root=ext[:, 7:9, :3], ext_quat=ext_quat, thetas=thetas, theta=theta, sin_theta=PT[:, 9:9 + J, T],
        quat_scale=quat_scale)
    if B == 1:
        return dict({k: v[0] for k, v in arrays.items()}, P=PT[0].T, y_gate=y, y_pair=y_pair.reshape(2 * T, DP),
                    frame_means=fold.gate_frames,
                    sq_means=squares[0, means:context].reshape(2, DP), g_col=None, g_max=None, rest_col=None,
                    quat_scale_b=quat_scale[0][:, None])
    return dict(arrays, P=PT.transpose(0, 2, 1), y_gate=y.reshape(B, T, DP), y_pair=y_pair.reshape(2, B, T, DP),
                frame_means=fold.gate_frames[0, :T],
                sq_means=squares[:, means:context].reshape(B, 2, DP).transpose(1, 0, 2), g_col=zeros(B, 1, 1),
                g_max=zeros(B, 1, 1), rest_col=zeros(B, 1, 1), quat_scale_b=quat_scale[:, None, :, None])


def _aligned(a):
    """A C-contiguous float32 copy of ``a`` that starts on an ``_ALIGN``-byte boundary."""
    a = np.asarray(a, dtype=np.float32)
    raw = np.empty(a.size + _ALIGN // 4, np.float32)
    skip = (-raw.ctypes.data % _ALIGN) // 4
    out = raw[skip:skip + a.size].reshape(a.shape)
    out[...] = a
    return out


def _run_fast(f, context, ws, out, gate):
    """``context`` ``(B, 4, D)`` float32 -> ``out`` ``(B, T, D)`` float32 and, with a gate,
    ``gate`` ``(B,)`` (left as it is without one). ``f`` a :class:`Fold`, ``ws`` its
    :class:`Workspace` for ``B``; the steps are those of docs/fold.md."""
    D, L, H, G, T = f.sizes
    B = context.shape[0]
    dot, matmul, add, subtract, multiply, maximum = np.dot, np.matmul, np.add, np.subtract, np.multiply, np.maximum
    # Encoder on the 4 context frames (without its last bias, which cancels).
    subtract(context, f.mean, ws.centred_x)
    a = dot(ws.centred, f.enc1, ws.a)
    maximum(a, multiply(a, LEAKY_SLOPE, ws.a_tmp), out=a)
    dot(a, f.enc2, ws.e)
    subtract(ws.e_next, ws.e_prev, ws.x0_diff)  # [z1 - z0, z_target - z1, target_vel]
    # Step 0's q, the call's target-velocity term, the loop, the last offset.
    if B == 1:
        dot(ws.x0_in, f.N0, ws.q0)
        dot(ws.tv, f.V1, ws.tv_term)
        with np.errstate(over="ignore", under="ignore"):  # exp(-a) may overflow to inf (sigmoid -> 0) or underflow
            _recurrence(ws.steps, ws.M, ws.one, None)
        dot(ws.last_in, f.M_o, ws.last_out)
    else:
        dot(f.N0t, ws.x0_in, ws.q0)
        dot(f.Vt, ws.tv, ws.tv_term)
        with np.errstate(over="ignore", under="ignore"):
            _recurrence(ws.steps, ws.M, ws.one, ws.tv_term)
        dot(f.M_ot, ws.last_in, ws.last_out)
    # Decoder on all T frames at once, rows (b, t): z_t = e2 + b_e2 - o_t.
    subtract(ws.e2, ws.offsets, ws.z_out)
    h1 = dot(ws.z2, f.dec1, ws.h1)
    maximum(h1, multiply(h1, LEAKY_SLOPE, ws.h1_tmp), out=h1)
    y = dot(h1, f.dec2, ws.y)
    subtract(context[:, 1:], context[:, :-1], ws.ext_diff)
    np.copyto(ws.ext_c1, context[:, 1])
    if f.gate:  # g (model) + (1 - g) interpolation line, divided by g: the line's part is in the product below
        _line_rows(f, ws, context, _gate(f, ws, gate))
    if f.window is not None:
        multiply(ws.y_bt, f.window, ws.y_bt)
    # + blend and bias: P @ [c1 - c0, c2 - c1, c3 - c2, c1, dec_bias, mean, pad one] (with a gate, and the line's rows).
    if B == 1:
        dot(ws.P, ws.ext2, ws.blend_prod)
    else:
        matmul(ws.P, ws.ext2, out=ws.blend_prod)
    add(ws.y_add, ws.blend_out, ws.y_add)
    # Unit quaternions (the root's columns are divided by 1).
    norm = dot(multiply(y, y, ws.yy), f.quat_sum, ws.norm_j)
    np.sqrt(norm, norm)
    maximum(norm, 1e-8, out=norm)
    dot(norm, f.quat_spread, ws.norm)
    np.divide(ws.y_d, ws.norm_d, out.reshape(B * T, D))
    return out


def _gate(f, ws, gate):
    """The safety gate (:func:`qtg_runtime.form.gate_features` and :func:`~qtg_runtime.form.gate`)
    from the workspace's correction ``y`` (before its bias), context differences (``ext``)
    and codes: written into ``gate`` ``(B,)`` float32, and returned (a float at batch 1,
    else ``(B, 1, 1)``). The 6 mean squares are one product of ``gate_squares`` with the
    gate's row (:func:`_squares_layout`)."""
    multiply, y = np.multiply, ws.y_gate
    multiply(y, y, ws.yy_bt)
    if ws.g_col is None:  # batch 1: vectors
        np.dot(ws.frame_means, ws.y_pair, ws.sq_means)
    else:
        np.matmul(ws.frame_means, ws.y_pair, out=ws.sq_means)
    multiply(ws.ext_diff_rows, ws.ext_diff_rows, ws.sq_context)
    codes = np.subtract(ws.codes, f.code_shift, ws.sq_codes)
    multiply(codes, codes, codes)
    if ws.g_col is None:
        logs = np.log(np.dot(f.gate_squares, ws.squares, ws.means), ws.logs)
        a = float(np.dot(logs, f.gate_log_weight)) + f.gate_const
        g = gate[0] = 0.5 * (1.0 + math.tanh(0.5 * a))  # sigmoid, without overflow
        return g
    logs = np.log(np.dot(ws.squares, f.gate_squares.T, ws.means), ws.logs)
    a = np.dot(logs, f.gate_log_weight)
    a += f.gate_const
    a *= 0.5
    np.tanh(a, a)
    a += 1.0
    np.multiply(a, 0.5, gate)
    np.copyto(ws.g_col[:, 0, 0], gate)
    return ws.g_col


def _line_rows(f, ws, context, g):
    """With the gate ``g`` (:func:`_gate`) the output is ``g (model) + (1 - g) line``, the
    interpolation line of :func:`qtg_runtime.form.interpolation_line`, or as the fast path
    makes it, that divided by ``g``: ``model + (1 - g) / g line`` (docs/fold.md, "The safety
    gate"; the unit quaternions at the end undo any scale of a whole row). This fills the
    call's part of the blend product: ``P``'s slerp weights ``sin(s theta)`` and ``ext``'s
    line rows, the root's ``c2 - c1`` and ``c1`` times ``(1 - g) / g``, each quaternion
    times ``(1 - g) / (g sin(theta))``, and ``1 / g`` in the pad one's row. ``context``
    ``(B, 4, D)``."""
    J = (context.shape[2] - 3) // 4
    if ws.g_col is None:  # batch 1
        ws.ext_pad[...] = scale = 1.0 / max(g, _MIN_GATE)
        rest = quat_rest = scale - 1.0
        q = context[0, 1:3, 3:].reshape(2, J, 4)  # past1's, target0's quaternions
    else:
        g = np.maximum(g, _MIN_GATE, out=ws.g_max)
        np.divide(1.0, g[:, 0], ws.ext_pad)
        rest = np.divide(np.subtract(1.0, g, ws.rest_col), g, ws.rest_col)
        quat_rest = rest[:, 0]
        q = context[:, 1:3, 3:].reshape(len(context), 2, J, 4)
    np.multiply(ws.ext_roots, rest, ws.ext_root)
    # The slerp's angles. Model space signs target0's quaternions nearest past1's (the dot is >= 0);
    # the minimum keeps equal rotations off theta = 0, where the weights' limit is linear (as
    # form.interpolation_line takes it): at the angle of the float32 just below 1 they are that
    # to float32 rounding.
    cos = _vecdot(q[..., 0, :, :], q[..., 1, :, :])
    if cos.min() <= -1.0:  # opposite rotations (not model space): linear weights, as form.interpolation_line
        cos[cos <= -1.0] = 1.0
    np.minimum(cos, _BELOW_ONE, out=cos)
    np.arccos(cos if ws.g_col is None else cos[:, None], ws.theta)  # into both copies in thetas
    if ws.g_col is None:
        angles = np.dot(ws.thetas, f.line_times, ws.P_angles)
    else:
        angles = np.matmul(ws.thetas, f.line_times, out=ws.P_angles)
    np.sin(angles, angles)
    np.divide(quat_rest, ws.sin_theta, ws.quat_scale)
    np.multiply(q, ws.quat_scale_b, ws.ext_quat)


def _recurrence(steps, M, one, v):
    """The GRU loop over the :class:`Step` views of a workspace: per step the product
    ``q = s @ M`` (batch 1, ``v`` None) or ``q = M s`` plus the call's target-velocity
    term ``v`` (feature-major), then the gates. Step 0's ``q`` is already there. With
    ``e = exp(-a)``, ``sigmoid(a) = 1 / (1 + e)``."""
    dot, add, subtract, divide, exp, tanh = np.dot, np.add, np.subtract, np.divide, np.exp, np.tanh
    for s, q, rui, ru, r, u, i, g, h in steps:
        if s is not None:
            if v is None:
                dot(s, M, q)        # q = [-a_r, -a_u, i_n, g_n, o, tau, 1]
            else:
                dot(M, s, q)
                add(rui, v, rui)
        exp(ru, ru)
        add(ru, one, ru)            # 1 / r, 1 / u
        divide(g, r, g)             # r * g_n
        add(g, i, g)
        tanh(g, g)                  # n
        subtract(h, g, i)           # h - n
        divide(i, u, i)             # u (h - n)
        add(i, g, g)                # h' = n + u (h - n) = (1 - u) n + u h
