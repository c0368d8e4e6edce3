"""The transition dataset, as the QTG paper builds it.

``prepare(source, out)`` reads every BVH clip of a folder or a ``.tar.xz``/``.tar.gz``
archive, resamples to 30 fps, keeps the model joints, splits by clip into
train / val / test / holdout, and writes a versioned ``.npz`` cache of the clips
in world space (root position, root global rotation, local joint rotations).

``Dataset.windows(split)`` cuts the clips into overlapping windows of
``2 + T + 2`` frames and relativises each to its first frame
(:mod:`qtg_runtime.space`): pose vectors ``(N, T + 4, 3 + 4 J)``.

Splits are by clip, deterministic (a hash of the clip's file name): 10% test,
10% val, the rest train, except that every clip of ``holdout_kind`` that is not
in test goes to ``holdout``: a whole motion kind the model never trains on,
used as the second validation set.
"""

import dataclasses
import gzip
import hashlib
import io
import json
import os
import re
import tarfile
import time
import zipfile

import numpy as np

from qtg_runtime import bvh, files, quat, skeleton, space
# The clip <-> model conversion lives in the runtime; ``moving_joints`` here is the
# default joint choice (every joint that moves and the static joints connecting them).
from qtg_runtime.rig import clip_arrays, model_skeleton, nominal_fps, resample  # noqa: F401
from qtg_runtime.rig import default_joints as moving_joints  # noqa: F401

CACHE_VERSION = 1
# Entries every cache of CACHE_VERSION has.
REQUIRED = {"version", "config", "names", "kinds", "splits", "starts", "root_pos", "rot",
            "joint_names", "parents", "offsets", "fps"}
FPS = 30.0
LICENSE = "CC BY-NC 4.0 (https://creativecommons.org/licenses/by-nc/4.0/)"
ATTRIBUTION = ("Bandai Namco Research Motion Dataset, (c) Bandai Namco Research Inc., "
               "https://github.com/BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset ; "
               "locomotion subset of dataset-2, channels simplified and values rounded (see DATA_LICENSE.md)")


@dataclasses.dataclass
class Config:
    """What defines a prepared dataset; its hash names the cache."""

    joints: list = None  # model joint names; None: every joint whose rotation moves
    fps: float = FPS
    transition: int = 30
    holdout_kind: str = "walk-turn-right"
    test_fraction: float = 0.1
    val_fraction: float = 0.1

    def to_json(self):
        return json.dumps(dataclasses.asdict(self), sort_keys=True)


def clip_kind(name):
    """The motion kind of a clip from its file name: ``dataset-2_walk-turn-left_active_001.bvh``
    gives ``walk-turn-left``; a name without that pattern gives ``unknown``."""
    m = re.match(r"^[^_]+_([^_]+)_", os.path.basename(name))
    return m.group(1) if m else "unknown"


def clip_split(name, config):
    """Deterministic split of a clip from a hash of its base name (``.bvh``; a
    ``.bvh.gz`` copy of a clip lands in the same split)."""
    base = os.path.basename(name)
    if base.endswith(".gz"):
        base = base[:-3]
    u = int(hashlib.sha1(base.encode()).hexdigest()[:8], 16) / 2 ** 32
    if u < config.test_fraction:
        return "test"
    if clip_kind(base) == config.holdout_kind:
        return "holdout"
    if u < config.test_fraction + config.val_fraction:
        return "val"
    return "train"


def iter_sources(source):
    """Yield ``(name, loader)`` for every ``.bvh`` / ``.bvh.gz`` in a folder or archive,
    sorted by name; ``loader()`` returns the :class:`~qtg_runtime.bvh.Motion`."""
    source = os.fspath(source)
    if os.path.isdir(source):
        names = []
        for root, _, files in os.walk(source):
            names += [os.path.join(root, f) for f in files if f.endswith((".bvh", ".bvh.gz"))]
        for path in sorted(names):
            yield os.path.basename(path), (lambda p=path: bvh.load(p))
    elif tarfile.is_tarfile(source):
        with tarfile.open(source) as tar:
            members = sorted((m for m in tar.getmembers() if m.isfile() and m.name.endswith((".bvh", ".bvh.gz"))),
                             key=lambda m: m.name)
            for m in members:
                raw = tar.extractfile(m).read()
                if m.name.endswith(".gz"):
                    raw = gzip.decompress(raw)
                text = raw.decode("utf-8")
                yield os.path.basename(m.name), (lambda t=text, n=f"{source}:{m.name}": bvh.loads(t, n))
    elif os.path.isfile(source) and source.endswith((".bvh", ".bvh.gz")):
        yield os.path.basename(source), (lambda: bvh.load(source))
    else:
        raise ValueError(f"{source}: not a folder, a .tar archive or a .bvh file")


def _same_skeleton(motion, name, skel, tol=1e-3):
    """Indices of the model joints in clip ``name``, checking that its model skeleton
    (parents, and offsets of every joint but the root) is the first clip's: the cache
    stores one skeleton for all clips."""
    joints, parents, offsets, first = skel
    try:
        idx, p, o = model_skeleton(motion, joints)
    except (KeyError, ValueError) as e:
        raise ValueError(f"{name}: {e.args[0] if e.args else e}") from None
    if not np.array_equal(p, parents):
        raise ValueError(f"{name}: its joint hierarchy differs from that of {first}")
    bad = np.flatnonzero(np.abs(o[1:] - offsets[1:]).max(axis=-1) > tol)
    if bad.size:
        j = int(bad[0]) + 1
        raise ValueError(f"{name}: joint {joints[j]!r} has offset {o[j].tolist()}, but {offsets[j].tolist()} "
                         f"in {first}; one cache holds one skeleton")
    return idx


def prepare(source, out, config=None, progress=True):
    """Build the dataset cache from ``source`` and write it atomically to ``out``.

    Returns a summary dict (clips, frames and windows per split, seconds)."""
    config = config or Config()
    t0 = time.perf_counter()
    sources = list(iter_sources(source))
    if not sources:
        raise ValueError(f"{source}: no .bvh clips found")
    bar = _progress(sources, progress, "loading clips")
    names, kinds, splits, starts, pos_all, rot_all = [], [], [], [], [], []
    skel = None
    n = 0
    for name, loader in bar:
        motion = loader()
        if skel is None:
            joints = config.joints or moving_joints(motion)
            try:
                _, parents, offsets = model_skeleton(motion, joints)
            except (KeyError, ValueError) as e:
                raise ValueError(f"{name}: {e.args[0] if e.args else e}") from None
            skel = (joints, parents, offsets, name)
        idx = _same_skeleton(motion, name, skel)
        pos, rot = clip_arrays(motion, idx)
        pos, rot = resample(pos, rot, nominal_fps(motion.frame_time), config.fps)
        names.append(name)
        kinds.append(clip_kind(name))
        splits.append(clip_split(name, config))
        starts.append(n)
        n += len(pos)
        pos_all.append(pos)
        rot_all.append(rot)
    load_seconds = time.perf_counter() - t0
    joints, parents, offsets, _ = skel
    data = dict(
        version=np.array(CACHE_VERSION),
        config=np.array(config.to_json()),
        names=np.array(names), kinds=np.array(kinds), splits=np.array(splits),
        starts=np.array(starts + [n]),
        root_pos=np.concatenate(pos_all).astype(np.float32),
        rot=np.concatenate(rot_all).astype(np.float32),
        joint_names=np.array(joints), parents=parents, offsets=offsets.astype(np.float32),
        fps=np.array(config.fps), license=np.array(LICENSE), attribution=np.array(ATTRIBUTION),
    )
    ds = Dataset(data)
    train = ds.windows("train", stride=5)
    mean, std = root_stats(train)
    data["root_mean"], data["root_std"] = mean, std
    _atomic_savez(out, data)
    summary = ds.summary(stride=10)
    summary.update(seconds=round(time.perf_counter() - t0, 2), load_seconds=round(load_seconds, 2), out=os.fspath(out))
    return summary


def root_stats(windows):
    """Mean and standard deviation ``(3,)`` of the root translation of ``(N, F, D)`` windows."""
    if len(windows) == 0:
        return np.zeros(3, np.float32), np.ones(3, np.float32)
    r = windows[..., :3].reshape(-1, 3)
    return r.mean(0).astype(np.float32), np.maximum(r.std(0), 1e-3).astype(np.float32)


def cache_name(source, config):
    """A cache file name from a hash of the source's clip list, sizes and the configuration."""
    h = hashlib.sha1(config.to_json().encode())
    h.update(str(CACHE_VERSION).encode())
    source = os.fspath(source)
    st = os.stat(source)
    h.update(f"{os.path.abspath(source)}:{st.st_size}:{int(st.st_mtime)}".encode())
    if os.path.isdir(source):
        for root, _, files in sorted(os.walk(source)):
            for f in sorted(files):
                s = os.stat(os.path.join(root, f))
                h.update(f"{f}:{s.st_size}:{int(s.st_mtime)}".encode())
    return f"qtg-dataset-v{CACHE_VERSION}-{h.hexdigest()[:12]}.npz"


def _atomic_savez(out, arrays):
    out = os.fspath(out)
    folder = os.path.dirname(os.path.abspath(out))
    os.makedirs(folder, exist_ok=True)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    bvh.atomic_write_bytes(out, buf.getvalue())


def _progress(items, enabled, desc):
    if not enabled:
        return items
    try:
        from tqdm import tqdm
    except ImportError:
        return items
    return tqdm(items, desc=desc, unit="clip")


class Dataset:
    """A loaded cache: clips in world space, cut into windows on demand."""

    def __init__(self, data):
        self.data = data
        self.names = [str(x) for x in data["names"]]
        self.kinds = [str(x) for x in data["kinds"]]
        self.splits = [str(x) for x in data["splits"]]
        self.starts = np.asarray(data["starts"])
        self.joint_names = [str(x) for x in data["joint_names"]]
        self.parents = np.asarray(data["parents"])
        self.offsets = np.asarray(data["offsets"], dtype=np.float64)
        self.fps = float(data["fps"])
        self.config = json.loads(str(data["config"]))
        self.transition = int(self.config["transition"])
        self.root_mean = np.asarray(data.get("root_mean", np.zeros(3)), np.float32)
        self.root_std = np.asarray(data.get("root_std", np.ones(3)), np.float32)

    @property
    def window_length(self):
        return space.PAST + self.transition + space.TARGET

    def clips(self, split=None):
        """Indices of the clips of ``split`` (all clips for None; a list of splits is allowed)."""
        wanted = [split] if isinstance(split, str) else split
        return [i for i, s in enumerate(self.splits) if wanted is None or s in wanted]

    def clip(self, i):
        """World-space ``(root_pos (F, 3), rot (F, J, 4))`` of clip ``i``."""
        a, b = self.starts[i], self.starts[i + 1]
        return np.asarray(self.data["root_pos"][a:b], np.float64), np.asarray(self.data["rot"][a:b], np.float64)

    def window_index(self, split=None, stride=10):
        """``(clip index, first frame)`` of every window of ``split``, ``(N, 2)`` int."""
        L = self.window_length
        rows = []
        for i in self.clips(split):
            F = self.starts[i + 1] - self.starts[i]
            for s in range(0, F - L + 1, stride):
                rows.append((i, s))
        return np.array(rows, dtype=int).reshape(-1, 2)

    def world_windows(self, index):
        """World-space ``(root_pos (N, L, 3), rot (N, L, J, 4))`` of windows ``index`` (N, 2)."""
        frames = self.starts[index[:, 0]][:, None] + index[:, 1][:, None] + np.arange(self.window_length)
        pos = np.asarray(self.data["root_pos"], np.float64)[frames]
        rot = np.asarray(self.data["rot"], np.float64)[frames]
        return pos, rot

    def windows(self, split=None, stride=10, index=None, dtype=np.float32):
        """Pose vectors ``(N, L, 3 + 4 J)`` of the windows of ``split`` in model space."""
        if index is None:
            index = self.window_index(split, stride)
        if len(index) == 0:
            return np.zeros((0, self.window_length, 3 + 4 * len(self.joint_names)), dtype)
        pos, rot = self.world_windows(index)
        pos, rot, _, _ = space.relativise(pos, rot)
        return space.pack(pos, rot).astype(dtype)

    def summary(self, stride=10):
        """Clips, frames and windows (at ``stride``) per split."""
        out = {}
        for split in ("train", "val", "test", "holdout"):
            clips = self.clips(split)
            frames = int(sum(self.starts[i + 1] - self.starts[i] for i in clips))
            out[split] = dict(clips=len(clips), frames=frames, windows=len(self.window_index(split, stride)))
        out["joints"] = len(self.joint_names)
        out["stride"] = stride
        return out


def load(path):
    """Load a cache written by :func:`prepare` (no pickle); checks its version."""
    # Names and headers are checked before any array is read; entries this code does not
    # know are left unread. A damaged file is a ValueError naming it.
    known = REQUIRED | {"license", "attribution", "root_mean", "root_std"}
    try:
        with files.NpzReader(path) as reader:
            data = {k: reader.read(k) for k in reader.names if k in known}
    except files.NpzError as e:
        raise ValueError(f"{path}: not a QTG dataset cache ({e.detail})") from None
    if "version" not in data:
        raise ValueError(f"{path}: not a QTG dataset cache (no 'version' entry)")
    if int(data["version"]) != CACHE_VERSION:
        raise ValueError(f"{path}: dataset cache version {int(data['version'])}, this code reads version {CACHE_VERSION}; run `qtg prepare` again")
    missing = sorted(REQUIRED - set(data))
    if missing:
        raise ValueError(f"{path}: not a complete QTG dataset cache (missing {', '.join(missing)}); run `qtg prepare` again")
    return Dataset(data)
