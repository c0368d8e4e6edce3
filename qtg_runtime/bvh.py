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
import re
import zlib

import numpy as np

from . import files, quat, validate

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
# Frame times outside 0.1 ms .. 10 s (10 kHz .. 0.1 fps) are refused: resampling such a
# clip to 30 fps would make absurd numbers of frames (and 0.1 ms already is 10,000 fps).
MIN_FRAME_TIME = 1e-4
MAX_FRAME_TIME = 10.0
MAX_FRAMES = 10_000_000
# A number as BVH files write it: ASCII only (Python's float() also takes '1_0' and
# Arabic-Indic digits); 'inf' and 'nan' match so that they are reported as not finite.
_NUMBER = re.compile(r"[+-]?(?:(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|inf|infinity|nan)",
                     re.ASCII | re.IGNORECASE)
_COUNT = re.compile(r"[0-9]+", re.ASCII)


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
    # utf-8-sig: a byte order mark, which some exporters write, is not part of the text.
    if path.lower().endswith(".gz"):
        return gzip.open(path, "rt", encoding="utf-8-sig", errors="strict")
    return open(path, "r", encoding="utf-8-sig", errors="strict")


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
    bad = [t for t in tokens if not _NUMBER.fullmatch(t)]
    if bad:
        raise BVHError(path, lineno, f"{what}: expected numbers, got {bad[0]!r} in {' '.join(tokens)!r}")
    values = [float(t) for t in tokens]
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
            name = " ".join(tokens[1:])
            if not _writable_name(name):
                raise BVHError(path, lineno, f"{key} name {name!r}: a brace is not a name")
            if name in names:
                raise BVHError(path, lineno, f"joint name {name!r} is used twice (joints are found by name)")
            names.append(name)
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
            if len(tokens) < 2 or not _COUNT.fullmatch(tokens[1]) or len(tokens[1]) > 3:
                raise BVHError(path, lineno, f"CHANNELS needs a count (0 to {len(CHANNEL_NAMES)}), got "
                                             f"{tokens[1] if len(tokens) > 1 else 'nothing'!r}")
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
    text = " ".join(lines[i].split())  # any whitespace between the words: 'Frame\tTime:'
    if not text.startswith(label):
        raise BVHError(path, i + 1, f"expected {label!r}, got {lines[i].strip()!r}")
    return text[len(label):].strip()


def _frame_count(path, lineno, text):
    """The ``Frames:`` value: a non-negative ASCII integer up to :data:`MAX_FRAMES`."""
    if not _COUNT.fullmatch(text):
        raise BVHError(path, lineno, f"frame count must be a non-negative integer, got {text!r}")
    if len(text) > len(str(MAX_FRAMES)) or int(text) > MAX_FRAMES:
        raise BVHError(path, lineno, f"frame count {text[:20]}{'...' if len(text) > 20 else ''} is more than "
                                     f"the {MAX_FRAMES:,} frames a BVH file may hold here")
    return int(text)


def _frame_time(path, lineno, text):
    """The ``Frame Time:`` value in seconds, within :data:`MIN_FRAME_TIME` .. :data:`MAX_FRAME_TIME`."""
    if not _NUMBER.fullmatch(text):
        raise BVHError(path, lineno, f"frame time must be a number, got {text!r}")
    frame_time = float(text)
    if not np.isfinite(frame_time) or frame_time <= 0.0:
        raise BVHError(path, lineno, f"frame time must be positive, got {text}")
    if not MIN_FRAME_TIME <= frame_time <= MAX_FRAME_TIME:
        raise BVHError(path, lineno, f"frame time {text} s is outside {MIN_FRAME_TIME:g} .. {MAX_FRAME_TIME:g} s "
                                     f"({1 / MAX_FRAME_TIME:g} to {1 / MIN_FRAME_TIME:g} frames per second)")
    return frame_time


def check_frame_time(frame_time, what="frame_time"):
    """``frame_time`` (seconds per frame, a number) as a float within :data:`MIN_FRAME_TIME`
    .. :data:`MAX_FRAME_TIME`, or a ``ValueError`` naming ``what``."""
    if not (validate.is_number(frame_time) and MIN_FRAME_TIME <= frame_time <= MAX_FRAME_TIME):
        raise ValueError(f"{what}: expected seconds per frame from {MIN_FRAME_TIME:g} to {MAX_FRAME_TIME:g} "
                         f"({1 / MAX_FRAME_TIME:g} to {1 / MIN_FRAME_TIME:g} frames per second), got {frame_time!r}")
    return float(frame_time)


def load(path):
    """Read a ``.bvh`` or ``.bvh.gz`` file into a :class:`Motion`.

    Raises :class:`BVHError` (a ``ValueError``) naming the file and line for any
    malformed content, and ``FileNotFoundError`` for a missing file. ``path``: ``str``,
    ``bytes`` or ``os.PathLike``.
    """
    path = files.path_of(path, "bvh.load path")
    return parse(_read_lines(path), path)


def loads(text, name="<string>"):
    """Parse BVH text; ``name`` is used in error messages."""
    return parse(text.splitlines(), name)


def parse(lines, path="<string>"):
    """Parse the lines of a BVH file into a :class:`Motion`; ``path`` names it in errors."""
    if lines and lines[0].startswith("\ufeff"):  # a byte order mark
        lines = [lines[0][1:]] + list(lines[1:])
    names, parents, offsets, channels, end_sites, m = _parse_hierarchy(path, lines)

    n_frames = _frame_count(path, m + 2, _parse_header_value(path, lines, m + 1, "Frames:"))
    frame_time = _frame_time(path, m + 3, _parse_header_value(path, lines, m + 2, "Frame Time:"))

    first = m + 3
    data_lines = lines[first:]
    # Ignore trailing blank lines, but not blank lines between frames.
    while data_lines and not data_lines[-1].strip():
        data_lines.pop()
    n_channels = sum(len(c) for c in channels)
    counts = np.array([len(line.split()) for line in data_lines], dtype=int)
    blank = np.flatnonzero(counts == 0) if n_channels else ()
    if len(blank):
        k = int(blank[0])
        raise BVHError(path, first + k + 1, f"blank line where frame {k}'s values should be (one line of values "
                                            "per frame; blank lines only after the last)")
    if len(data_lines) < n_frames:
        raise BVHError(path, first + len(data_lines), f"truncated motion: header says {n_frames} frames, file has {len(data_lines)}")
    if len(data_lines) > n_frames:
        raise BVHError(path, first + n_frames + 1, f"more frame lines than the {n_frames} the header declares")

    bad = np.flatnonzero(counts != n_channels)
    if bad.size:
        k = int(bad[0])
        raise BVHError(path, first + k + 1, f"frame {k} has {counts[k]} values, expected {n_channels} (one per channel)")
    text = " ".join(data_lines)
    values = None
    if text.isascii() and "_" not in text:  # else NumPy would read numbers that BVH files do not hold
        try:
            values = np.array(text.split(), dtype=np.float64)
        except ValueError:
            pass
    if values is None:  # the slow way, line by line, which names the line that is wrong
        values = np.array([_floats(path, first + k + 1, line.split(), f"frame {k}") for k, line in enumerate(data_lines)],
                          dtype=np.float64)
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
    ``precision`` decimals. Joints are written depth first, the order a reader sees them.

    A motion that would not read back (several roots, a parent cycle, a joint name used
    twice or that a BVH line cannot hold, unknown channels, a frame time out of range,
    values that are not finite) raises ``ValueError`` saying what is wrong.
    """
    parents = np.asarray(motion.parents)
    channels = motion.channels or _default_channels(motion)
    _check_motion(motion, parents, channels)
    children = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    sites = [[] for _ in parents]
    for p, o in motion.end_sites:
        sites[p].append(o)
    fmt = f"%.{precision}f"
    out, order = _hierarchy_lines(motion.names, parents, children, sites, channels, motion.offsets, fmt)
    if len(order) != len(parents):
        missing = sorted(set(range(len(parents))) - set(order))
        raise ValueError(f"motion: joints {missing} are not below the root (their parents form a cycle): "
                         f"parents are {parents.tolist()}")
    table = _motion_table(motion, order, channels)
    bad = ~np.isfinite(table).all(axis=1)
    if bad.any():
        raise ValueError(f"motion: frame {int(np.flatnonzero(bad)[0])} has a position or rotation that is not finite")
    out.append("MOTION")
    out.append(f"Frames: {table.shape[0]}")
    out.append(f"Frame Time: {motion.frame_time:.10g}")
    buf = io.StringIO()
    np.savetxt(buf, table, fmt=fmt, delimiter=" ")
    return "\n".join(out) + "\n" + buf.getvalue()


def _check_motion(motion, parents, channels):
    """The checks of :func:`dumps` that need no traversal."""
    J = len(motion.names)
    if parents.shape != (J,) or len(np.flatnonzero(parents < 0)) != 1 or parents[0] >= 0 or parents.max(initial=-1) >= J:
        raise ValueError(f"motion: a BVH file holds one skeleton whose root is joint 0; parents are {parents.tolist()}")
    if len(channels) != J or motion.rotations.shape[1:] != (J, 4) or motion.positions.shape[1:] != (J, 3):
        raise ValueError(f"motion: {J} names but channels for {len(channels)} joints, rotations "
                         f"{motion.rotations.shape} and positions {motion.positions.shape} (expected (F, {J}, 4/3))")
    for name in motion.names:
        if not (isinstance(name, str) and _writable_name(name)):
            raise ValueError(f"motion: joint name {name!r} cannot be written to a BVH line (it needs a character "
                             f"that is not a space; no line breaks, braces as words, or repeated spaces)")
    if len(set(motion.names)) != J:
        raise ValueError(f"motion: a joint name is used twice in {motion.names}")
    for name, chans in zip(motion.names, channels):
        n_rot = sum(c.endswith("rotation") for c in chans)
        if any(c not in CHANNEL_NAMES for c in chans) or len(set(chans)) != len(chans) or n_rot not in (0, 3):
            raise ValueError(f"motion: joint {name!r} has channels {list(chans)}; a joint has distinct channels "
                             f"of {', '.join(CHANNEL_NAMES)}, with 0 or 3 rotations")
    for p, o in motion.end_sites:
        if not (isinstance(p, (int, np.integer)) and 0 <= p < J) or np.shape(o) != (3,):
            raise ValueError(f"motion: End Site ({p!r}, {o!r}): expected (joint index, offset (3,))")
    check_finite(motion, "motion")
    check_frame_time(motion.frame_time, "motion: frame time")


def check_finite(motion, what):
    """A ``ValueError`` naming ``what``, the frame and the joint where a rotation or a
    position ``(F, J, ...)`` of ``motion`` is NaN or inf (or naming an offset that is)."""
    for kind, a in (("rotation", motion.rotations), ("position", motion.positions)):
        a = np.asarray(a, dtype=np.float64)
        if not np.isfinite(a).all():
            index = [int(i) for i in np.argwhere(~np.isfinite(a))[0]]
            joint = f" of joint {motion.names[index[1]]!r}" if a.ndim == 3 and index[1] < len(motion.names) else ""
            raise ValueError(f"{what}: frame {index[0]} has a {kind}{joint} that is not finite (NaN or inf)")
    if not (np.isfinite(np.asarray(motion.offsets, dtype=np.float64)).all()
            and all(np.isfinite(np.asarray(o, dtype=np.float64)).all() for _, o in motion.end_sites)):
        raise ValueError(f"{what}: an offset is not finite (NaN or inf)")


def _writable_name(name):
    """Whether a joint name reads back as itself from a ``JOINT name`` line."""
    words = name.split()
    return bool(words) and " ".join(words) == name and "{" not in words and "}" not in words


def _hierarchy_lines(names, parents, children, sites, channels, offsets, fmt):
    """The HIERARCHY lines and the joints in the order they list them (the column
    order), depth first without recursion: a chain of thousands of joints is fine."""
    out = ["HIERARCHY"]
    order = []
    todo = [("joint", int(np.flatnonzero(parents < 0)[0]), 0)]
    while todo:
        what, j, depth = todo.pop()
        tab = "\t" * depth
        if what == "close":
            for o in sites[j]:
                out += [f"{tab}\tEnd Site", f"{tab}\t{{", f"{tab}\t\tOFFSET " + " ".join(fmt % v for v in o), f"{tab}\t}}"]
            out.append(f"{tab}}}")
            continue
        order.append(j)
        out.append(f"{tab}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        out.append(f"{tab}{{")
        out.append(f"{tab}\tOFFSET " + " ".join(fmt % v for v in offsets[j]))
        out.append(f"{tab}\tCHANNELS {len(channels[j])} " + " ".join(channels[j]))
        todo.append(("close", j, depth))
        todo += [("joint", c, depth + 1) for c in reversed(children[j])]
    return out, order


def _motion_table(motion, order, channels):
    """``(F, channels)`` values of the MOTION section, joints in ``order``."""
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
    return np.stack(columns, axis=1) if columns else np.zeros((F, 0))


def save(path, motion, precision=6):
    """Write ``motion`` to ``path`` (``.bvh``, or gzip-compressed ``.bvh.gz``, in any
    letter case) atomically: the file appears complete or not at all."""
    path = os.fspath(path)
    try:
        text = dumps(motion, precision)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    data = text.encode("utf-8")
    if path.lower().endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    atomic_write_bytes(path, data)


# Kept for the modules that import it from here; the one definition is in qtg_runtime.files.
atomic_write_bytes = files.atomic_write_bytes
