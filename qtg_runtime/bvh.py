"""Read and write BVH motion files (``.bvh`` and ``.bvh.gz``).

``load(path) -> Motion`` and ``save(path, motion)``. Any hierarchy (ROOT, JOINT,
End Site), any rotation-channel order, position channels on any joint. Rotations
are local unit quaternions (w, x, y, z; see :mod:`qtg_runtime.quat`). A malformed
file raises :class:`BVHError` naming the file, the line and what is wrong.
"""

import dataclasses
import gzip
import io
import os
import zlib

import numpy as np

from . import files, quat

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


class BVHError(ValueError):
    """A BVH file that cannot be read; the message names the file and line."""

    def __init__(self, path, line, message):
        where = f"{path}, line {line}" if line else f"{path}"
        super().__init__(f"{where}: {message}")
        self.path = path
        self.line = line


@dataclasses.dataclass
class Motion:
    """A skeleton and its animation.

    names: joint names, ``J`` of them, parents before children.
    parents: ``(J,)`` int, each joint's parent index, ``-1`` for the root.
    offsets: ``(J, 3)`` rest offsets from the parent, in the file's units.
    positions: ``(F, J, 3)`` local positions: the offsets, or the values of the
        position channels where a joint has them.
    rotations: ``(F, J, 4)`` local unit quaternions (w, x, y, z).
    frame_time: seconds per frame.
    channels: for each joint, its channel names in file order (kept so that a
        saved file has the layout of the loaded one).
    end_sites: ``(parent index, offset (3,))`` of each End Site.
    """

    names: list
    parents: np.ndarray
    offsets: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    frame_time: float
    channels: list = None
    end_sites: list = dataclasses.field(default_factory=list)

    @property
    def fps(self):
        return 1.0 / self.frame_time

    @property
    def frames(self):
        return self.rotations.shape[0]

    def index(self, name):
        """The index of joint ``name``; ``KeyError`` naming the joints if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint {name!r}; joints are {self.names}") from None


def _open_text(path):
    path = os.fspath(path)
    if path.endswith(".gz"):
        return gzip.open(path, "rt", encoding="utf-8", errors="strict")
    return open(path, "r", encoding="utf-8", errors="strict")


def _read_lines(path):
    try:
        with _open_text(path) as f:
            return f.read().splitlines()
    except UnicodeDecodeError as e:
        raise BVHError(path, 0, f"not a text file ({e})") from None
    except (OSError, EOFError, zlib.error) as e:
        if isinstance(e, (FileNotFoundError, IsADirectoryError, PermissionError)):
            raise
        raise BVHError(path, 0, f"cannot read: {e}") from None


def _floats(path, lineno, tokens, what):
    """The finite numbers ``tokens`` (strings) of line ``lineno``, or a BVHError."""
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        raise BVHError(path, lineno, f"{what}: expected numbers, got {' '.join(tokens)!r}") from None
    if not all(np.isfinite(values)):
        raise BVHError(path, lineno, f"{what}: a value that is not finite in {' '.join(tokens)!r}")
    return values


def _statements(tokens):
    """The statements of one HIERARCHY line: itself, or, for ``ROOT Hips {`` style
    lines (a declaration with its brace on the same line), the declaration and ``{``."""
    if tokens and tokens[0] in ("ROOT", "JOINT", "End") and "{" in tokens[1:]:
        k = tokens.index("{", 1)
        return [tokens[:k], tokens[k:]]  # what follows the brace is an error, reported by the '{' rule
    return [tokens] if tokens else []


def _parse_hierarchy(path, lines):
    """Returns (names, parents, offsets, channels, end_sites, index of the MOTION line)."""
    names, parents, offsets, channels, end_sites = [], [], [], [], []
    stack = []  # joint index of each open brace; -2 marks an End Site
    pending = None  # the joint (or End Site) declared but whose brace is not open yet
    i = 0
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines) or lines[i].split()[0] != "HIERARCHY":
        raise BVHError(path, i + 1, "expected 'HIERARCHY' at the start of the file")
    i += 1
    statements = ((n, tokens) for n, line in enumerate(lines[i:], start=i + 1) for tokens in _statements(line.split()))
    for lineno, tokens in statements:
        key = tokens[0]
        if pending is not None and key != "{":
            what = "End Site" if pending == -2 else repr(names[pending])
            raise BVHError(path, lineno, f"expected '{{' after {what}, got {key!r}")
        if key in ("ROOT", "JOINT"):
            if key == "ROOT" and (stack or names):
                raise BVHError(path, lineno, "a second ROOT, or a ROOT inside a joint (only one skeleton per file)")
            if key == "JOINT" and not stack:
                raise BVHError(path, lineno, "JOINT outside of any ROOT")
            if len(tokens) < 2:
                raise BVHError(path, lineno, f"{key} without a name")
            if stack and stack[-1] == -2:
                raise BVHError(path, lineno, "JOINT inside an End Site")
            names.append(" ".join(tokens[1:]))
            parents.append(stack[-1] if stack else -1)
            offsets.append(None)
            channels.append([])
            pending = len(names) - 1
        elif key == "End":
            if tokens[1:] != ["Site"]:
                raise BVHError(path, lineno, f"expected 'End Site', got {' '.join(tokens)!r}")
            if not stack:
                raise BVHError(path, lineno, "End Site outside of any joint")
            if stack[-1] == -2:
                raise BVHError(path, lineno, "End Site inside an End Site")
            end_sites.append([stack[-1], None])
            pending = -2
        elif key == "{":
            if len(tokens) > 1:
                raise BVHError(path, lineno, f"unexpected {' '.join(tokens[1:])!r} after '{{'")
            if pending is None:
                raise BVHError(path, lineno, "'{' without a ROOT, JOINT or End Site before it")
            stack.append(pending)
            pending = None
        elif key == "}":
            if not stack:
                raise BVHError(path, lineno, "unbalanced braces: '}' without a matching '{'")
            if len(tokens) > 1:
                raise BVHError(path, lineno, f"unexpected {' '.join(tokens[1:])!r} after '}}'")
            closed = stack.pop()
            if closed >= 0 and offsets[closed] is None:
                raise BVHError(path, lineno, f"joint {names[closed]!r} has no OFFSET")
            if closed == -2 and end_sites[-1][1] is None:
                raise BVHError(path, lineno, "End Site has no OFFSET")
        elif key == "OFFSET":
            if not stack:
                raise BVHError(path, lineno, "OFFSET outside of any joint")
            values = _floats(path, lineno, tokens[1:], "OFFSET")
            if len(values) != 3:
                raise BVHError(path, lineno, f"OFFSET needs 3 values, got {len(values)}")
            if stack[-1] == -2:
                end_sites[-1][1] = np.array(values)
            else:
                offsets[stack[-1]] = values
        elif key == "CHANNELS":
            if not stack or stack[-1] == -2:
                raise BVHError(path, lineno, "CHANNELS outside of a joint")
            if len(tokens) < 2 or not tokens[1].isdigit():
                raise BVHError(path, lineno, "CHANNELS needs a count")
            count = int(tokens[1])
            chans = tokens[2:]
            if len(chans) != count:
                raise BVHError(path, lineno, f"CHANNELS says {count} channels but lists {len(chans)}")
            for c in chans:
                if c not in CHANNEL_NAMES:
                    raise BVHError(path, lineno, f"unknown channel {c!r} (known: {', '.join(CHANNEL_NAMES)})")
            if len(set(chans)) != len(chans):
                raise BVHError(path, lineno, "a channel is listed twice")
            n_rot = sum(c.endswith("rotation") for c in chans)
            if n_rot not in (0, 3):
                raise BVHError(path, lineno, f"a joint needs 0 or 3 rotation channels, got {n_rot}")
            channels[stack[-1]] = chans
        elif key == "MOTION":
            if len(tokens) > 1:
                raise BVHError(path, lineno, f"unexpected {' '.join(tokens[1:])!r} after MOTION")
            if stack:
                raise BVHError(path, lineno, f"unbalanced braces: {len(stack)} '{{' not closed before MOTION")
            if not names:
                raise BVHError(path, lineno, "no ROOT before MOTION")
            return names, parents, offsets, channels, end_sites, lineno - 1
        else:
            raise BVHError(path, lineno, f"unexpected {key!r} in HIERARCHY")
    if stack:
        raise BVHError(path, len(lines), f"unbalanced braces: {len(stack)} '{{' not closed at the end of the file")
    raise BVHError(path, len(lines), "no MOTION section")


def _parse_header_value(path, lines, i, label):
    """The value after ``label`` (e.g. 'Frames:') on line ``i``."""
    if i >= len(lines):
        raise BVHError(path, i + 1, f"truncated file: expected {label!r}")
    text = lines[i].strip()
    if not text.startswith(label):
        raise BVHError(path, i + 1, f"expected {label!r}, got {text!r}")
    return text[len(label):].strip()


def load(path):
    """Read a ``.bvh`` or ``.bvh.gz`` file into a :class:`Motion`.

    Raises :class:`BVHError` (a ``ValueError``) naming the file and line for any
    malformed content, and ``FileNotFoundError`` for a missing file.
    """
    path = os.fspath(path)
    return parse(_read_lines(path), path)


def loads(text, name="<string>"):
    """Parse BVH text; ``name`` is used in error messages."""
    return parse(text.splitlines(), name)


def parse(lines, path="<string>"):
    """Parse the lines of a BVH file into a :class:`Motion`; ``path`` names it in errors."""
    names, parents, offsets, channels, end_sites, m = _parse_hierarchy(path, lines)

    frames_text = _parse_header_value(path, lines, m + 1, "Frames:")
    if not frames_text.isdigit():
        raise BVHError(path, m + 2, f"frame count must be a non-negative integer, got {frames_text!r}")
    n_frames = int(frames_text)
    time_text = _parse_header_value(path, lines, m + 2, "Frame Time:")
    try:
        frame_time = float(time_text)
    except ValueError:
        raise BVHError(path, m + 3, f"frame time must be a number, got {time_text!r}") from None
    if not np.isfinite(frame_time) or frame_time <= 0.0:
        raise BVHError(path, m + 3, f"frame time must be positive, got {frame_time}")

    first = m + 3
    data_lines = lines[first:]
    # Ignore trailing blank lines, but not blank lines between frames.
    while data_lines and not data_lines[-1].strip():
        data_lines.pop()
    n_channels = sum(len(c) for c in channels)
    if len(data_lines) < n_frames:
        raise BVHError(path, first + len(data_lines), f"truncated motion: header says {n_frames} frames, file has {len(data_lines)}")
    if len(data_lines) > n_frames:
        raise BVHError(path, first + n_frames + 1, f"more frame lines than the {n_frames} the header declares")

    counts = np.array([len(line.split()) for line in data_lines], dtype=int)
    bad = np.flatnonzero(counts != n_channels)
    if bad.size:
        k = int(bad[0])
        raise BVHError(path, first + k + 1, f"frame {k} has {counts[k]} values, expected {n_channels} (one per channel)")
    try:
        values = np.array(" ".join(data_lines).split(), dtype=np.float64)
    except ValueError:
        for k, line in enumerate(data_lines):
            _floats(path, first + k + 1, line.split(), f"frame {k}")
        raise
    values = values.reshape(n_frames, n_channels)
    if not np.all(np.isfinite(values)):
        k = int(np.flatnonzero(~np.all(np.isfinite(values), axis=1))[0])
        raise BVHError(path, first + k + 1, f"frame {k} has a value that is not finite")

    offsets = np.array(offsets, dtype=np.float64)
    J = len(names)
    positions = np.repeat(offsets[None], n_frames, axis=0)
    rotations = np.zeros((n_frames, J, 4))
    rotations[..., 0] = 1.0
    col = 0
    for j, chans in enumerate(channels):
        block = values[:, col:col + len(chans)]
        col += len(chans)
        rot_order = ""
        rot_cols = []
        for k, c in enumerate(chans):
            if c.endswith("position"):
                positions[:, j, "XYZ".index(c[0])] = block[:, k]
            else:
                rot_order += c[0].lower()
                rot_cols.append(k)
        if rot_order:
            rotations[:, j] = quat.from_euler(np.radians(block[:, rot_cols]), rot_order)
    end_sites = [(p, o) for p, o in end_sites]
    return Motion(names=names, parents=np.array(parents, dtype=int), offsets=offsets, positions=positions,
                  rotations=quat.normalize(rotations), frame_time=frame_time, channels=channels, end_sites=end_sites)


def _default_channels(motion):
    return [(["Xposition", "Yposition", "Zposition"] if p < 0 else []) + ["Zrotation", "Xrotation", "Yrotation"]
            for p in motion.parents]


def dumps(motion, precision=6):
    """The BVH text of ``motion``: rotations as Euler angles in degrees in each joint's
    channel order (``motion.channels``, or position + ZXY on the root and ZXY elsewhere),
    ``precision`` decimals. Joints are written depth first, the order a reader sees them."""
    parents = np.asarray(motion.parents)
    J = len(motion.names)
    channels = motion.channels or _default_channels(motion)
    roots = np.flatnonzero(parents < 0)
    if len(roots) != 1 or parents[0] >= 0:
        raise ValueError(f"motion: a BVH file holds one skeleton whose root is joint 0; parents are {parents.tolist()}")
    if len(channels) != J or motion.rotations.shape[1:] != (J, 4) or motion.positions.shape[1:] != (J, 3):
        raise ValueError(f"motion: {J} names but channels for {len(channels)} joints, rotations "
                         f"{motion.rotations.shape} and positions {motion.positions.shape} (expected (F, {J}, 4/3))")
    children = [[] for _ in range(J)]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    sites = [[] for _ in range(J)]
    for p, o in motion.end_sites:
        sites[p].append(o)
    fmt = f"%.{precision}f"
    out = ["HIERARCHY"]
    order = []  # joints in the order the file lists them: its column order

    def write(j, depth):
        order.append(j)
        tab = "\t" * depth
        out.append(f"{tab}{'ROOT' if parents[j] < 0 else 'JOINT'} {motion.names[j]}")
        out.append(f"{tab}{{")
        out.append(f"{tab}\tOFFSET " + " ".join(fmt % v for v in motion.offsets[j]))
        out.append(f"{tab}\tCHANNELS {len(channels[j])} " + " ".join(channels[j]))
        for c in children[j]:
            write(c, depth + 1)
        for o in sites[j]:
            out.append(f"{tab}\tEnd Site")
            out.append(f"{tab}\t{{")
            out.append(f"{tab}\t\tOFFSET " + " ".join(fmt % v for v in o))
            out.append(f"{tab}\t}}")
        out.append(f"{tab}}}")

    write(int(roots[0]), 0)
    F = motion.rotations.shape[0]
    columns = []
    for j in order:
        chans = channels[j]
        rot_order = "".join(c[0].lower() for c in chans if c.endswith("rotation"))
        euler = np.degrees(quat.to_euler(motion.rotations[:, j], rot_order)) if rot_order else None
        r = 0
        for c in chans:
            if c.endswith("position"):
                columns.append(motion.positions[:, j, "XYZ".index(c[0])])
            else:
                columns.append(euler[:, r])
                r += 1
    table = np.stack(columns, axis=1) if columns else np.zeros((F, 0))
    out.append("MOTION")
    out.append(f"Frames: {F}")
    out.append(f"Frame Time: {motion.frame_time:.10g}")
    buf = io.StringIO()
    np.savetxt(buf, table, fmt=fmt, delimiter=" ")
    return "\n".join(out) + "\n" + buf.getvalue()


def save(path, motion, precision=6):
    """Write ``motion`` to ``path`` (``.bvh``, or gzip-compressed ``.bvh.gz``) atomically:
    the file appears complete or not at all."""
    path = os.fspath(path)
    text = dumps(motion, precision)
    data = text.encode("utf-8")
    if path.endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    atomic_write_bytes(path, data)


# Kept for the modules that import it from here; the one definition is in qtg_runtime.files.
atomic_write_bytes = files.atomic_write_bytes
