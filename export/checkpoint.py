"""Training checkpoints: the one place they are written, read and turned into models.

A checkpoint is a ``torch.save`` dict of tensors and plain values (weights, optimiser,
epoch, step in the epoch, random state, configuration, skeleton, licence), version
:data:`VERSION`. It is read with ``torch.load(weights_only=True)``: no pickled code runs.
"""

import io
import os
import re
import shutil
import tempfile
import warnings
import zipfile
import zlib

import numpy as np

from qtg_runtime import files

VERSION = 1
# Buffers a model computes from its configuration, or that a checkpoint written
# before they existed lacks (blend and window were stored by 30-frame-only models).
DERIVED = {"blend", "window", "gate_weight", "gate_bias", "code_mean", "code_std"}
REQUIRED = ("version", "kind", "model_config", "model", "stats")


def save(obj, path):
    """``torch.save`` through the project's atomic writer (temporary file, rename)."""
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    files.atomic_write_bytes(path, buf.getvalue())


def _safe_globals():
    """The NumPy types older checkpoints carry in their optimiser state (the only
    extra types ``weights_only`` loading allows)."""
    try:
        from numpy._core.multiarray import scalar
    except ImportError:  # numpy < 2
        from numpy.core.multiarray import scalar
    return [scalar, np.dtype, type(np.dtype(np.float64)), type(np.dtype(np.float32)), type(np.dtype(np.int64))]


def _damaged_entry(path):
    """The first entry of a zip-format checkpoint whose data fails its CRC (``torch.load``
    does not check them: a flipped byte in a weight would load silently), else None."""
    if not zipfile.is_zipfile(path):
        return None  # torch.load reports it
    try:
        with zipfile.ZipFile(path) as z:
            return z.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, zlib.error):
        return None  # torch.load reports it


def _load_error(e, path):
    """Why the safe load of ``path`` failed, in one line: torch's reason, not its advice
    (to load with ``weights_only=False``, which would run what the file holds)."""
    if not zipfile.is_zipfile(path):
        return "not a zip-format torch file"
    text = str(e)
    if text.startswith("Weights only load failed"):
        detail = re.search(r"WeightsUnpickler error:\s*(.*?)(?:\s*Please use|\n\n|$)", text, re.S)
        detail = " ".join(detail.group(1).split()).rstrip(".") if detail else ""
        return "it holds objects a safe (weights-only) load refuses" + (f": {detail}" if detail else "")
    return text.splitlines()[0] if text else type(e).__name__


def load(path, kind=None):
    """A checkpoint dict, loaded safely, or a ValueError naming the file and what is
    wrong (damaged, not a checkpoint, another version, another model kind). The file is
    copied first: a running training job may replace it while we read."""
    import torch

    path = os.fspath(path)
    if os.path.isdir(path):
        raise ValueError(f"{path}: is a folder, expected a checkpoint file (.pt)")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such checkpoint")
    with tempfile.TemporaryDirectory() as tmp:
        copy = os.path.join(tmp, "checkpoint.pt")
        shutil.copyfile(path, copy)
        bad = _damaged_entry(copy)
        if bad:
            raise ValueError(f"{path}: not a readable QTG checkpoint (damaged: entry {bad!r} fails its CRC check)")
        try:
            with torch.serialization.safe_globals(_safe_globals()), warnings.catch_warnings():
                # torch's notice on a plain pickle of another protocol (not torch.save's): noise before the one-line error
                warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
                ckpt = torch.load(copy, map_location="cpu", weights_only=True)
        except Exception as e:  # a damaged file fails in many ways (OSError, RuntimeError, UnpicklingError, ...)
            raise ValueError(f"{path}: not a readable QTG checkpoint ({_load_error(e, copy)})") from None
    if not isinstance(ckpt, dict):
        raise ValueError(f"{path}: not a QTG checkpoint (a {type(ckpt).__name__}, expected a dict)")
    if ckpt.get("version") != VERSION:
        raise ValueError(f"{path}: checkpoint version {ckpt.get('version')!r}, expected {VERSION}")
    missing = [k for k in REQUIRED if k not in ckpt]
    if missing:
        raise ValueError(f"{path}: not a complete QTG checkpoint (missing {', '.join(missing)})")
    if kind is not None and ckpt["kind"] != kind:
        raise ValueError(f"{path}: a {ckpt['kind']!r} checkpoint; only {kind!r} models are accepted here"
                         + (" (only QTG models are exported)" if kind == "qtg" else ""))
    return ckpt


GATE_BUFFERS = ("gate_weight", "gate_bias", "code_mean", "code_std")


def from_weight_file(path, gate=False):
    """A checkpoint of a QTG weight file (``.npz``, :func:`qtg_runtime.model.read`):
    its network's weights, model configuration, normalisation, skeleton, training
    settings, and the epoch and step it was trained to; no optimiser state.

    ``gate=False`` (what ``qtg train --init`` needs): the safety gate is left out (off,
    its buffers as an uncalibrated model's): a fine-tune changes what it was calibrated
    on, so calibrate the result again; the file must record its training settings.
    ``gate=True``: the model as exported, gate included (:func:`build_model` of it is
    the torch twin of the NumPy runtime's model)."""
    import torch

    from qtg_runtime import model as weight_files

    weights, meta = weight_files.read(path)
    if meta.get("kind") != "qtg":
        raise ValueError(f"{path}: a {meta.get('kind')!r} weight file; only QTG weight files can be read into a "
                         "torch model")
    training = meta.get("training") or {}
    if not gate and not isinstance(training.get("args"), dict):
        raise ValueError(f"{path}: its metadata has no training settings (meta['training']['args']) to fine-tune with")
    norm = meta["normalisation"]
    config = dict(meta["model_config"])
    if not gate:
        config["gate"] = False
    return {
        "version": VERSION, "kind": "qtg", "model_config": config,
        "model": {k: torch.from_numpy(np.array(v)) for k, v in weights.items() if gate or k not in GATE_BUFFERS},
        "args": training.get("args"), "epoch": int(training.get("epoch") or 0),
        "global_step": int(training.get("global_step") or 0),
        "stats": {"root_mean": list(norm["root_mean"]), "root_std": list(norm["root_std"])},
        "skeleton": meta.get("skeleton"),
        "weights_sha256": meta.get("weights_sha256"),  # which file it was: a path's content can change
    }


def load_weights(model, state, path="checkpoint"):
    """Load a checkpoint's ``state`` (its ``model`` dict) into ``model``. Buffers in
    :data:`DERIVED` may be missing (the model's own, made from its configuration, stay)
    or extra (ignored); anything else that does not fit is an error naming ``path``."""
    import torch

    state = {k: torch.as_tensor(v) for k, v in state.items() if k not in ("blend", "window")}
    missing, unexpected = model.load_state_dict(state, strict=False)
    bad = set(missing) - DERIVED
    if unexpected or bad:
        raise ValueError(f"{path}: its weights do not fit a {model.kind} model: missing {sorted(bad)}, "
                         f"unexpected {sorted(unexpected)}")
    return model


def build_model(ckpt, path="checkpoint"):
    """The model (QTG or RTN) of a checkpoint, in eval mode (:func:`load_weights`)."""
    from .model import build

    kw = dict(ckpt["model_config"])
    if ckpt["kind"] == "rtn":
        kw["decoder"] = tuple(kw["decoder"])
    stats = ckpt["stats"]
    try:
        model = build(ckpt["kind"], **kw, root_mean=np.array(stats["root_mean"]), root_std=np.array(stats["root_std"]))
    except TypeError as e:
        raise ValueError(f"{path}: its model_config does not fit a {ckpt['kind']} model ({e})") from None
    return load_weights(model, ckpt["model"], path).eval()


def load_model(path, kind=None):
    """:func:`build_model` of :func:`load`."""
    return build_model(load(path, kind), path)
