"""The transition dataset, as the QTG paper builds it, from any number of sources.

``prepare([source, ...], out)`` reads every BVH clip of each source (a folder, a
``.tar.xz``/``.tar.gz`` archive, a ``.bvh`` file, or a folder holding archives),
resamples to 30 fps, keeps the model joints, records each clip's *source*, *kind* and
own bone lengths, splits by clip into train / val / test / holdout, and writes a
versioned ``.npz`` cache of the clips in world space (root position, root global
rotation, local joint rotations).

``Dataset.windows(split)`` cuts the clips into overlapping windows of
``2 + T + 2`` frames and relativises each to its first frame
(:mod:`qtg_runtime.space`): pose vectors ``(N, T + 4, 3 + 4 J)``; training cuts windows
of any length on the fly (``qtg_export.train``).

Splits are by clip, deterministic: each clip's from a hash of its file name alone, so
adding clips never moves another clip between splits: 10% test, 10% val, the rest
train, except that every clip of the ``holdout_kinds`` that is not in test goes to
``holdout``: whole motion kinds the model never trains on, the validation set of
generalisation (and of the safety gate's calibration).

One cache holds one *topology* (joint names and parents); each clip keeps its own
offsets (actors differ in bone length): ``Dataset.clip_offsets``.
"""

import dataclasses
import gzip
import hashlib
import json
import lzma
import os
import re
import tarfile
import tempfile
import time
import zipfile
import zlib

import numpy as np
from numpy.lib import format as npy_format

from qtg_runtime import bvh, files, skeleton, space
# The clip <-> model conversion lives in the runtime.
from qtg_runtime.rig import UNITS, clip_arrays, model_skeleton, moving_joints, nominal_fps, resample, scale_motion  # noqa: F401

CACHE_VERSION = 2
# Entries every cache of CACHE_VERSION has.
REQUIRED = {"version", "config", "names", "kinds", "sources", "splits", "starts", "root_pos", "rot",
            "joint_names", "parents", "offsets", "clip_offsets", "fps", "license", "attribution"}
FPS = 30.0
# The licence and attribution of the shared Bandai Namco data: the shipped recipe
# passes them to ``qtg prepare`` (--license, --attribution); other data states its own.
LICENSE = "CC BY-NC 4.0 (https://creativecommons.org/licenses/by-nc/4.0/)"
ATTRIBUTION = ("Bandai Namco Research Motion Dataset, (c) Bandai Namco Research Inc., "
               "https://github.com/BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset ; "
               "locomotion and gesture subsets of dataset-2, channels simplified and values rounded (see DATA_LICENSE.md)")
UNSPECIFIED = "unspecified"
# Files beside the data whose text becomes the licence / attribution when none is given.
LICENSE_FILES = ("LICENSE", "LICENSE.md", "LICENSE.txt")
ATTRIBUTION_FILES = ("ATTRIBUTION", "ATTRIBUTION.md", "ATTRIBUTION.txt")
DEFAULT_HOLDOUT_KINDS = ("walk-turn-right", "wave-right-hand")
# The kind is the second '_'-separated part of a file name (dataset-2_walk-turn-left_active_001.bvh).
KIND_PATTERN = r"^[^_]+_([^_]+)_"
SPLITS = ("train", "val", "test", "holdout")
# What to do when a clip lacks a model joint, as `qtg prepare` says it.
JOINTS_HINT = "choose the model joints with --joints"


@dataclasses.dataclass
class Config:
    """What defines a prepared dataset; its hash names the cache."""

    joints: list = None  # model joint names; None: qtg_runtime.rig.default_joints
    fps: float = FPS
    transition: int = 30
    holdout_kinds: tuple = DEFAULT_HOLDOUT_KINDS
    test_fraction: float = 0.1
    val_fraction: float = 0.1
    kind_pattern: str = KIND_PATTERN
    scale: float = 1.0  # the clips' lengths (positions, offsets) times this are cm: qtg_runtime.rig.UNITS

    def to_json(self):
        config = dataclasses.asdict(self)
        if config["scale"] == 1.0:  # (left out at its default: caches of cm clips keep their names)
            del config["scale"]
        return json.dumps(config, sort_keys=True)


def clip_kind(name, pattern=KIND_PATTERN, fallback="unknown"):
    """The motion kind of a clip from its file name: the first group of ``pattern``
    (``dataset-2_walk-turn-left_active_001.bvh`` gives ``walk-turn-left``). A name the
    pattern does not fit, or whose match has no letter (``13_01.bvh``), gives the stem
    without its trailing numbers (``walk_03.bvh`` gives ``walk``), else ``fallback``."""
    base = os.path.basename(name)
    m = re.match(pattern, base)
    if m and re.search(r"[A-Za-z]", m.group(1)):
        return m.group(1)
    stem = re.sub(r"(\.bvh)?(\.gz)?$", "", base, flags=re.IGNORECASE)
    stem = re.sub(r"[\d_\-. ]+$", "", stem)
    return stem if re.search(r"[A-Za-z]", stem) else fallback


def clip_split(name, config, kind=None):
    """Deterministic split of a clip from a hash of its base name (``.bvh``; a
    ``.bvh.gz`` copy of a clip lands in the same split)."""
    base = os.path.basename(name)
    if base.endswith(".gz"):
        base = base[:-3]
    u = int(hashlib.sha1(base.encode()).hexdigest()[:8], 16) / 2 ** 32
    if u < config.test_fraction:
        return "test"
    if (kind or clip_kind(base, config.kind_pattern)) in config.holdout_kinds:
        return "holdout"
    if u < config.test_fraction + config.val_fraction:
        return "val"
    return "train"


def mirror_kind(kind):
    """The kind of a clip's left/right mirror image: ``wave-left-hand`` <-> ``wave-right-hand``."""
    swap = {"left": "right", "right": "left", "Left": "Right", "Right": "Left"}
    return re.sub(r"left|right|Left|Right", lambda m: swap[m.group(0)], kind)


def frozen_kind(kind, side):
    """The kind of a clip of ``kind`` with one limb of ``side`` (``"left"``, ``"right"``
    or None) held still: a kind named for both sides becomes the other side's
    (``wave-both-hands`` with its left arm still is ``wave-right-hand``); any other kind
    stays what it is."""
    if side not in ("left", "right"):
        return kind
    other = "right" if side == "left" else "left"
    return re.sub(r"both([-_ ])(\w+?)s\b", lambda m: f"{other}{m.group(1)}{m.group(2)}", kind)


def source_name(source):
    """A source's short name: the file or folder name without ``.tar.xz`` etc."""
    base = os.path.basename(os.path.normpath(os.fspath(source)))
    return re.sub(r"(\.tar)?(\.(xz|gz|bz2))?$|\.tgz$", "", base)


def expand_sources(sources):
    """The sources to read: a folder that holds archives (and no BVH of its own) stands
    for its archives."""
    out = []
    for src in [sources] if isinstance(sources, (str, os.PathLike)) else sources:
        src = os.fspath(src)
        if os.path.isdir(src):
            entries = sorted(os.listdir(src))
            archives = [os.path.join(src, e) for e in entries if re.search(r"\.(tar(\.(xz|gz|bz2))?|tgz)$", e)]
            has_bvh = any(f.endswith((".bvh", ".bvh.gz")) for _, _, fs in os.walk(src) for f in fs)
            if archives and not has_bvh:
                out += archives
                continue
        out.append(src)
    return out


def read_beside(source, names):
    """The text of the first of ``names`` beside (or inside, for a folder) ``source``, or None."""
    source = os.fspath(source)
    folders = [source] if os.path.isdir(source) else []
    folders.append(os.path.dirname(os.path.abspath(source)))
    for folder in folders:
        for n in names:
            path = os.path.join(folder, n)
            if os.path.isfile(path):
                with open(path, encoding="utf-8", errors="replace") as f:
                    text = f.read().strip()
                if text:
                    return text
    return None


def iter_sources(source):
    """Yield ``(name, loader)`` for every ``.bvh`` / ``.bvh.gz`` (any letter case) in a
    folder or archive, sorted by name; ``loader()`` returns the
    :class:`~qtg_runtime.bvh.Motion`. A damaged archive is a ``ValueError`` naming it; a
    member that is not gzip or not UTF-8 text a :class:`~qtg_runtime.bvh.BVHError`
    naming ``archive:member``."""
    source = os.fspath(source)
    is_clip = lambda name: name.lower().endswith((".bvh", ".bvh.gz"))  # noqa: E731
    if os.path.isdir(source):
        names = []
        for root, _, entries in os.walk(source):
            names += [os.path.join(root, f) for f in entries if is_clip(f)]
        for path in sorted(names):
            yield os.path.basename(path), (lambda p=path: bvh.load(p))
    elif not os.path.exists(source):
        raise FileNotFoundError(f"{source}: no such file or folder")
    elif _is_archive(source):
        try:  # (a damaged archive is no tar file to is_tarfile: opening it says what is wrong)
            with tarfile.open(source) as tar:
                members = sorted((m for m in tar.getmembers() if m.isfile() and is_clip(m.name)), key=lambda m: m.name)
                for m in members:
                    name = f"{source}:{m.name}"
                    raw = tar.extractfile(m).read()
                    try:
                        if m.name.lower().endswith(".gz"):
                            raw = gzip.decompress(raw)
                        text = raw.decode("utf-8-sig")
                    except UnicodeDecodeError as e:
                        raise bvh.BVHError(name, 0, f"not a UTF-8 text file ({e})") from None
                    except (OSError, EOFError, zlib.error) as e:  # gzip.BadGzipFile is an OSError
                        raise bvh.BVHError(name, 0, f"not a readable .gz file ({e})") from None
                    yield os.path.basename(m.name), (lambda t=text, n=name: bvh.loads(t, n))
        except (tarfile.TarError, lzma.LZMAError, EOFError, zlib.error) as e:
            raise ValueError(f"{source}: damaged archive ({type(e).__name__}: {e})") from None
        except OSError as e:
            if isinstance(e, (FileNotFoundError, PermissionError)):
                raise
            raise ValueError(f"{source}: damaged archive ({type(e).__name__}: {e})") from None
    elif os.path.isfile(source) and is_clip(source):
        yield os.path.basename(source), (lambda: bvh.load(source))
    else:
        raise ValueError(f"{source}: not a folder, a .tar archive or a .bvh file")


def _is_archive(path):
    """Whether the file ``path`` is a tar archive, by its name or its contents. A damaged or
    truncated file that is no archive by name is none (``tarfile.is_tarfile`` itself fails
    on a cut gzip stream: ``EOFError``), and is read as what its name says."""
    if re.search(r"\.(tar(\.(xz|gz|bz2))?|tgz)$", path.lower()):
        return True
    try:
        return tarfile.is_tarfile(path)
    except (tarfile.TarError, lzma.LZMAError, EOFError, zlib.error, OSError):
        return False


def _same_topology(motion, name, skel):
    """``(indices of the model joints, their offsets (J, 3))`` in clip ``name``, checking
    that its model joints and parents are the first clip's (one cache, one topology;
    bone lengths may differ from clip to clip)."""
    joints, parents, first = skel
    missing = [j for j in joints if j not in motion.names]
    if missing:
        raise ValueError(f"{name}: has no joint {missing[0]!r}, which {first} has: one cache holds clips of one "
                         "skeleton topology (prepare other rigs into caches of their own)")
    try:
        idx, p, o = model_skeleton(motion, joints)
    except (KeyError, ValueError) as e:
        raise ValueError(f"{name}: {e.args[0] if e.args else e}") from None
    if not np.array_equal(p, parents):
        j = int(np.flatnonzero(p != parents)[0])
        raise ValueError(f"{name}: joint {joints[j]!r} has parent {joints[p[j]]!r} (in {first}: {joints[parents[j]]!r}); "
                         "one cache holds clips of one skeleton topology")
    return idx, o


def prepare(sources, out, config=None, progress=True, license=None, attribution=None, joints_hint=JOINTS_HINT):
    """Build the dataset cache from ``sources`` (one path or a list) and write it
    atomically to ``out``.

    ``joints_hint``: what the error says to do when the first clip lacks a model joint
    (by default, ``qtg prepare``'s --joints; a command that takes the joints from a
    model says what its clips must be instead).

    ``license`` / ``attribution``: the data's, carried into the cache and every model
    trained on it; by default the text of a ``LICENSE`` / ``ATTRIBUTION`` file beside the
    first source, else "unspecified". ``config.scale``: the factor that makes the clips'
    lengths cm (100 for clips in metres, :data:`qtg_runtime.rig.UNITS`), applied to every
    position and offset and recorded in the cache (its ``config``).

    Returns a summary dict (clips, frames and windows per split and per kind, clips too
    short for a window, the median bone length in cm, seconds)."""
    config = config or Config()
    scale = float(config.scale)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale: expected a finite factor > 0, got {config.scale!r}")
    t0 = time.perf_counter()
    paths = expand_sources(sources)
    clips = [(source_name(src), name, loader) for src in paths for name, loader in iter_sources(src)]
    if not clips:
        raise ValueError(f"{', '.join(paths)}: no .bvh clips found")
    seen = {}
    for src, name, _ in clips:
        if name in seen:
            raise ValueError(f"clip {name!r} is in both {seen[name]} and {src}: clip names must be unique "
                             "(their split comes from the name)")
        seen[name] = src
    # The model joints: --joints, else those that move in any clip (a standing gesture may
    # never move a toe that a walk does), found in a first pass over the clips.
    joints = list(config.joints) if config.joints else union_moving_joints(clips, progress)
    bar = _progress(clips, progress, "loading clips")
    names, kinds, sources_, splits, starts, pos_all, rot_all, offsets_all = [], [], [], [], [], [], [], []
    skel = None
    n = 0
    for src, name, loader in bar:
        motion = scale_motion(loader(), scale)
        if skel is None:
            try:
                _, parents, _ = model_skeleton(motion, joints)
            except (KeyError, ValueError) as e:
                raise ValueError(f"{name}: {e.args[0] if e.args else e} ({joints_hint})") from None
            skel = (joints, parents, name)
        idx, offsets = _same_topology(motion, name, skel)
        pos, rot = clip_arrays(motion, idx)
        pos, rot = resample(pos, rot, nominal_fps(motion.frame_time), config.fps)
        kind = clip_kind(name, config.kind_pattern)
        names.append(name)
        kinds.append(kind)
        sources_.append(src)
        splits.append(clip_split(name, config, kind))
        starts.append(n)
        n += len(pos)
        pos_all.append(pos)
        rot_all.append(rot)
        offsets_all.append(offsets)
    load_seconds = time.perf_counter() - t0
    joints, parents, _ = skel
    clip_offsets = np.stack(offsets_all).astype(np.float32)
    license = license or read_beside(paths[0], LICENSE_FILES) or UNSPECIFIED
    attribution = attribution or read_beside(paths[0], ATTRIBUTION_FILES) or UNSPECIFIED
    data = dict(
        version=np.array(CACHE_VERSION),
        config=np.array(config.to_json()),
        names=np.array(names), kinds=np.array(kinds), sources=np.array(sources_), splits=np.array(splits),
        starts=np.array(starts + [n]),
        root_pos=np.concatenate(pos_all).astype(np.float32),
        rot=np.concatenate(rot_all).astype(np.float32),
        joint_names=np.array(joints), parents=parents,
        offsets=np.median(clip_offsets, axis=0).astype(np.float32), clip_offsets=clip_offsets,
        fps=np.array(config.fps), license=np.array(license), attribution=np.array(attribution),
    )
    ds = Dataset(data)
    mean, std = root_stats(ds.windows("train", stride=5))
    data["root_mean"], data["root_std"] = mean, std
    _atomic_savez(out, data)
    summary = ds.summary(stride=10)
    summary.update(seconds=round(time.perf_counter() - t0, 2), load_seconds=round(load_seconds, 2), out=os.fspath(out),
                   license=license, attribution=attribution, scale=scale, bone_cm=median_bone_cm(clip_offsets))
    return summary


def union_moving_joints(clips, progress=True):
    """The default model joints of several clips ``[(source, name, loader)]``: every joint
    whose rotation changes in at least one clip, and the static joints that connect them
    (:func:`qtg_runtime.rig.default_joints` over all the clips at once), in the first
    clip's order. A ``ValueError`` when no joint moves in any clip; clips of another
    topology are refused later, by name, when the cache is made."""
    first, moving = None, set()
    for src, name, loader in _progress(clips, progress, "finding the moving joints"):
        motion = loader()
        if first is None:
            first = motion
        moving.update(n for n in moving_joints(motion) if n in first.names)
    if not moving:
        raise ValueError(f"{clips[0][0]}: no joint's rotation changes in any of its {len(clips)} clips; "
                         "name the model joints with --joints")
    picked = skeleton.connected(first.parents, [first.names.index(n) for n in moving])
    return [first.names[j] for j in picked]


def median_bone_cm(clip_offsets):
    """The median length of the bones that have one (offsets ``(C, J, 3)`` in cm, root
    left out): about 10 to 40 cm on a human rig, so far below 1 hints at clips in metres."""
    lengths = np.linalg.norm(np.asarray(clip_offsets, np.float64)[:, 1:], axis=-1).ravel()
    lengths = lengths[lengths > 1e-9]
    return float(np.median(lengths)) if len(lengths) else 0.0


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


# Entries stored uncompressed, so that :func:`load` memory-maps them instead of reading
# them: the frames of every clip, the only arrays that grow with the data.
MAPPED = ("root_pos", "rot")


def _atomic_savez(out, arrays):
    """Write ``arrays`` as a ``.npz`` atomically (a temporary file in the same folder,
    then a rename), streamed to disk: the entries of :data:`MAPPED` stored uncompressed
    (``ZIP_STORED``, so that they can be memory-mapped), the others deflated."""
    out = os.fspath(out)
    folder = os.path.dirname(os.path.abspath(out))
    try:
        os.makedirs(folder, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise NotADirectoryError(f"{out}: cannot make the folder {folder}: a file is in the way") from None
    if os.path.isdir(out):
        raise IsADirectoryError(f"{out}: is a folder, cannot write the cache there")
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(out))
    try:
        umask = os.umask(0o22)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f, zipfile.ZipFile(f, "w", allowZip64=True) as z:
            for name, value in arrays.items():
                method = zipfile.ZIP_STORED if name in MAPPED else zipfile.ZIP_DEFLATED
                info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = method
                with z.open(info, "w", force_zip64=True) as member:
                    npy_format.write_array(member, np.asanyarray(value), allow_pickle=False)
        os.replace(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _member_offset(path, info):
    """The byte offset in ``path`` of the data of the stored zip member ``info``: after
    its local file header (30 bytes, the name and an extra field of their own lengths)."""
    with open(path, "rb") as f:
        f.seek(info.header_offset)
        local = f.read(30)
    if len(local) != 30 or local[:4] != b"PK\x03\x04":
        raise ValueError(f"entry {info.filename!r}: damaged local header")
    name_len, extra_len = int.from_bytes(local[26:28], "little"), int.from_bytes(local[28:30], "little")
    return info.header_offset + 30 + name_len + extra_len


def _mapped(reader, name):
    """Entry ``name`` of an open :class:`~qtg_runtime.files.NpzReader` as a read-only
    ``np.memmap`` when the archive stores it uncompressed, else None (read it instead).
    The ``.npy`` header is checked first (:meth:`NpzReader.header`: dtype, and size
    against the zip directory); the data's CRC is not (it is never read whole)."""
    info = reader._info(name)
    if info.compress_type != zipfile.ZIP_STORED:
        return None
    dtype, shape, fortran, stream = reader.header(name)
    with stream:
        header_size = stream.tell()
    start = _member_offset(reader.path, info) + header_size
    nbytes = int(np.prod(shape)) * dtype.itemsize
    if start + nbytes > os.path.getsize(reader.path):
        raise reader.error(f"damaged: {dtype} {shape} runs past the end of the file", name)
    if nbytes == 0:
        return np.zeros(shape, dtype)
    return np.memmap(reader.path, dtype=dtype, mode="r", offset=start, shape=shape, order="F" if fortran else "C")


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
        self.sources = [str(x) for x in data["sources"]]
        self.splits = [str(x) for x in data["splits"]]
        self.starts = np.asarray(data["starts"])
        self.lengths = np.diff(self.starts)
        self.joint_names = [str(x) for x in data["joint_names"]]
        self.parents = np.asarray(data["parents"])
        self.offsets = np.asarray(data["offsets"], dtype=np.float64)
        self.clip_offsets = np.asarray(data["clip_offsets"], dtype=np.float64)  # (C, J, 3)
        self.fps = float(data["fps"])
        self.config = json.loads(str(data["config"]))
        self.transition = int(self.config["transition"])
        self.holdout_kinds = tuple(self.config["holdout_kinds"])
        self.scale = float(self.config.get("scale", 1.0))  # what prepare multiplied the clips' lengths by
        self.license = str(data["license"])
        self.attribution = str(data["attribution"])
        self.root_mean = np.asarray(data["root_mean"], np.float32) if "root_mean" in data else np.zeros(3, np.float32)
        self.root_std = np.asarray(data["root_std"], np.float32) if "root_std" in data else np.ones(3, np.float32)

    @property
    def window_length(self):
        return space.PAST + self.transition + space.TARGET

    def clips(self, split=None, kind=None):
        """Indices of the clips of ``split`` (all clips for None; a list of splits is
        allowed), of one ``kind`` when given."""
        wanted = [split] if isinstance(split, str) else split
        return [i for i, s in enumerate(self.splits)
                if (wanted is None or s in wanted) and (kind is None or self.kinds[i] == kind)]

    def clip(self, i):
        """World-space ``(root_pos (F, 3), rot (F, J, 4))`` of clip ``i``."""
        a, b = self.starts[i], self.starts[i + 1]
        return np.asarray(self.data["root_pos"][a:b], np.float64), np.asarray(self.data["rot"][a:b], np.float64)

    def window_index(self, split=None, stride=10, length=None):
        """``(clip index, first frame)`` of every window of ``split``, ``(N, 2)`` int;
        windows of ``2 + length + 2`` frames (default length: the cache's transition)."""
        L = self.window_length if length is None else space.PAST + length + space.TARGET
        rows = [(i, s) for i in self.clips(split) for s in range(0, self.lengths[i] - L + 1, stride)]
        return np.array(rows, dtype=int).reshape(-1, 2)

    def world_windows(self, index, length=None):
        """World-space ``(root_pos (N, L, 3), rot (N, L, J, 4))`` of windows ``index`` (N, 2)."""
        L = self.window_length if length is None else space.PAST + length + space.TARGET
        frames = self.starts[index[:, 0]][:, None] + index[:, 1][:, None] + np.arange(L)
        pos = np.asarray(self.data["root_pos"][frames], np.float64)
        rot = np.asarray(self.data["rot"][frames], np.float64)
        return pos, rot

    def windows(self, split=None, stride=10, index=None, dtype=np.float32, length=None):
        """Pose vectors ``(N, L, 3 + 4 J)`` of the windows of ``split`` in model space."""
        if index is None:
            index = self.window_index(split, stride, length)
        L = self.window_length if length is None else space.PAST + length + space.TARGET
        if len(index) == 0:
            return np.zeros((0, L, 3 + 4 * len(self.joint_names)), dtype)
        pos, rot = self.world_windows(index, length)
        pos, rot, _, _ = space.relativise(pos, rot)
        return space.pack(pos, rot).astype(dtype)

    def summary(self, stride=10):
        """Clips, frames and windows (at ``stride``) per split, the same per kind (with
        each kind's source), and the clips too short for one window, per kind."""
        index = self.window_index(None, stride)
        clip_windows = np.bincount(index[:, 0], minlength=len(self.names)) if len(index) else np.zeros(len(self.names), int)
        out = {}
        for split in SPLITS:
            clips = self.clips(split)
            out[split] = dict(clips=len(clips), frames=int(self.lengths[clips].sum()), windows=int(clip_windows[clips].sum()))
        kinds = {}
        for kind in sorted(set(self.kinds)):
            row = dict(source=sorted({self.sources[i] for i in self.clips(None, kind)}))
            for split in SPLITS:
                clips = self.clips(split, kind)
                row[split] = dict(clips=len(clips), windows=int(clip_windows[clips].sum()))
            short = [i for i in self.clips(None, kind) if self.lengths[i] < self.window_length]
            row["too_short"] = len(short)
            kinds[kind] = row
        out["kinds"] = kinds
        out["too_short"] = int(sum(k["too_short"] for k in kinds.values()))
        out["empty_splits"] = [s for s in ("train", "val", "test") if out[s]["windows"] == 0]
        out["holdout_kinds_missing"] = [k for k in self.holdout_kinds if k not in kinds]
        out["joints"] = len(self.joint_names)
        out["stride"] = stride
        return out


def load(path):
    """Load a cache written by :func:`prepare` (no pickle); checks its version.

    The clips' frames (:data:`MAPPED`: ``root_pos (F, 3)``, ``rot (F, J, 4)``) are
    memory-mapped read-only when the file stores them uncompressed (as :func:`prepare`
    writes them), so a cache larger than memory trains; an older, compressed cache is
    read into memory."""
    # Names and headers are checked before any array is read; entries this code does not
    # know are left unread. A damaged file is a ValueError naming it.
    known = REQUIRED | {"license", "attribution", "root_mean", "root_std"}
    try:
        with files.NpzReader(path) as reader:
            data = {}
            for k in reader.names:
                if k in known:
                    mapped = _mapped(reader, k) if k in MAPPED else None
                    data[k] = reader.read(k) if mapped is None else mapped
    except files.NpzError as e:
        raise ValueError(f"{path}: not a QTG dataset cache ({e.detail})") from None
    except ValueError as e:
        raise ValueError(f"{path}: not a QTG dataset cache ({e})") from None
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such dataset cache (make one with `qtg prepare`)") from None
    if "version" not in data:
        raise ValueError(f"{path}: not a QTG dataset cache (no 'version' entry)")
    if int(data["version"]) != CACHE_VERSION:
        raise ValueError(f"{path}: dataset cache version {int(data['version'])}, this code reads version {CACHE_VERSION}; run `qtg prepare` again")
    missing = sorted(REQUIRED - set(data))
    if missing:
        raise ValueError(f"{path}: not a complete QTG dataset cache (missing {', '.join(missing)}); run `qtg prepare` again")
    _check_skeleton(path, data)
    _check_frames(path, data)
    return Dataset(data)


def _check_skeleton(path, data):
    """The cache's configuration parses, and its skeleton and frame rate agree with its joints."""
    try:
        config = json.loads(str(data["config"]))
        int(config["transition"]), tuple(config["holdout_kinds"])
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a consistent QTG dataset cache (its config entry: {e})") from None
    joints = len(data["joint_names"])
    parents, offsets = np.asarray(data["parents"]), np.asarray(data["offsets"])
    clip_offsets, fps = np.asarray(data["clip_offsets"]), np.asarray(data["fps"])
    for name, a, shape in (("parents", parents, (joints,)), ("offsets", offsets, (joints, 3)),
                           ("clip_offsets", clip_offsets, (len(clip_offsets), joints, 3)), ("fps", fps, ())):
        if a.shape != shape:
            raise ValueError(f"{path}: not a consistent QTG dataset cache ({name} {a.shape}; expected {shape} for "
                             f"{joints} joints)")
    if not (fps.dtype.kind in "fiu" and np.isfinite(fps) and fps > 0):
        raise ValueError(f"{path}: not a consistent QTG dataset cache (fps {fps!r}; expected a positive number)")
    skeleton.check_parents(parents, f"{path}: not a consistent QTG dataset cache")


def _check_frames(path, data):
    """The frame arrays agree with ``starts`` and the joints (a mapped array is used as it
    is, so its shape is checked here, not on first use)."""
    starts = np.asarray(data["starts"])
    if starts.ndim != 1 or len(starts) < 1 or starts[0] != 0 or np.any(np.diff(starts) < 0):
        raise ValueError(f"{path}: not a consistent QTG dataset cache (starts {starts.shape}: expected the first "
                         "frame of every clip, from 0, rising, and the frame count last)")
    clips = len(starts) - 1
    for k in ("names", "kinds", "sources", "splits", "clip_offsets"):
        if len(data[k]) != clips:
            raise ValueError(f"{path}: not a consistent QTG dataset cache ({k} holds {len(data[k])} entries for "
                             f"{clips} clips in starts)")
    frames, joints = int(starts[-1]), len(data["joint_names"])
    pos, rot = data["root_pos"], data["rot"]
    if pos.shape != (frames, 3) or rot.shape != (frames, joints, 4):
        raise ValueError(f"{path}: not a consistent QTG dataset cache (root_pos {pos.shape}, rot {rot.shape}; "
                         f"expected ({frames}, 3) and ({frames}, {joints}, 4) from starts and joint_names)")
    _check_finite(path, data)


# Frames per pass of the cache's finite check (a mapped cache may be larger than memory).
CHECK_FRAMES = 1 << 16


def _check_finite(path, data):
    """A ValueError naming the clip, its frame and the joint of the first NaN or inf in the
    cache's frames (:func:`prepare` never writes one: a damaged or hand-made cache), read
    :data:`CHECK_FRAMES` at a time."""
    pos, rot = data["root_pos"], data["rot"]
    for a in range(0, len(pos), CHECK_FRAMES):
        p, r = np.asarray(pos[a:a + CHECK_FRAMES]), np.asarray(rot[a:a + CHECK_FRAMES])
        bad_p, bad_r = ~np.isfinite(p).all(axis=-1), ~np.isfinite(r).all(axis=-1).all(axis=-1)
        if not (bad_p.any() or bad_r.any()):
            continue
        frame = a + int(np.flatnonzero(bad_p | bad_r)[0])
        clip = int(np.searchsorted(np.asarray(data["starts"]), frame, side="right")) - 1
        name = str(np.asarray(data["names"])[clip])
        where = "the root position" if bad_p[frame - a] else \
            f"joint {data['joint_names'][int(np.flatnonzero(~np.isfinite(r[frame - a]).all(axis=-1))[0])]}"
        raise ValueError(f"{path}: clip {name} (number {clip}), frame {frame - int(data['starts'][clip])}: "
                         f"{where} is not a finite number; run `qtg prepare` again")
