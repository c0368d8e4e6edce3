"""File utilities shared by the runtime and the training side.

* :func:`path_of`: a path argument as a ``str`` (or a ``ValueError`` naming it).
* :func:`atomic_write_bytes`: a file appears complete or not at all.
* :func:`read_npz` and :class:`NpzReader`: read a ``.npz`` archive without pickle and
  without trusting it. Every entry's name, dtype, shape and size is checked from the
  zip directory and the entry's ``.npy`` header *before* its array is read, so a file
  that declares an 800 MB array is refused without allocating it. A truncated,
  byte-flipped or foreign file raises ``ValueError("<path>: ...")``, never a
  ``zipfile`` / ``zlib`` error.
"""

import dataclasses
import math
import os
import tempfile
import tokenize
import zipfile
import zlib

import numpy as np
from numpy.lib import format as npy_format

# Largest total of array bytes read_npz reads by default (uncompressed).
MAX_NPZ_BYTES = 2 ** 31
# Largest .npy header read (numpy's own default).
_MAX_HEADER = 10000
# Exceptions that mean "this file is damaged or not what it claims": reported as ValueError.
# tokenize.TokenError: numpy parses a .npy header with the tokenizer, so a damaged header can raise it.
_DAMAGED = (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, NotImplementedError,
            RuntimeError, OverflowError, KeyError, IndexError, TypeError, SyntaxError, UnicodeDecodeError,
            tokenize.TokenError)
# OSErrors that are about the path, not the contents: raised as they are.
_PATH_ERRORS = (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError)


def path_of(path, what="path"):
    """``path`` (a ``str``, ``bytes`` or ``os.PathLike``) as a ``str``; a ``ValueError``
    naming ``what`` for anything else."""
    if not isinstance(path, (str, bytes, os.PathLike)):
        raise ValueError(f"{what}: expected a file path (str, bytes or os.PathLike), "
                         f"got {type(path).__name__} {path!r}")
    return os.fsdecode(os.fspath(path))


def atomic_write_bytes(path, data):
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.
    The file gets the usual permissions of a new file (0666 less the umask), not
    the temporary file's 0600. A missing folder, a folder that is a file, or a path
    that is a folder raise ``FileNotFoundError`` / ``NotADirectoryError`` /
    ``IsADirectoryError`` naming ``path``."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    # Errors name ``path``, never the temporary file.
    if os.path.isdir(path):
        raise IsADirectoryError(f"{path}: is a folder, cannot write a file there")
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise NotADirectoryError(f"{path}: {folder} is a file, not a folder")
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"{path}: no folder {folder}")
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    except OSError as e:
        raise type(e)(e.errno, f"{path}: cannot write a file in {folder} ({e.strerror})") from None
    try:
        umask = os.umask(0o22)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class NpzError(ValueError):
    """A ``.npz`` file that cannot be read as expected: ``"<path>: <detail>"``."""

    def __init__(self, path, detail):
        super().__init__(f"{path}: {detail}")
        self.path = path
        self.detail = detail


@dataclasses.dataclass(frozen=True)
class Entry:
    """What one ``.npz`` entry must be.

    shape: ``None`` for any shape, else a tuple whose ``None`` items match any length.
    dtype: ``None`` for any (non-object) dtype, else the exact dtype (byte order included).
    kinds: ``None``, or the dtype kinds allowed (``"U"`` for a string, ``"fiu"`` for numbers).
    """

    shape: tuple = None
    dtype: object = None
    kinds: str = None

    def describe(self):
        parts = []
        if self.dtype is not None:
            parts.append(str(np.dtype(self.dtype)))
        if self.kinds is not None:
            parts.append(f"dtype kind {'/'.join(self.kinds)}")
        if self.shape is not None:
            parts.append("shape (" + ", ".join("*" if n is None else str(n) for n in self.shape)
                         + ("," if len(self.shape) == 1 else "") + ")")
        return " ".join(parts) or "any array"

    def matches(self, dtype, shape):
        if self.dtype is not None and dtype != np.dtype(self.dtype):
            return False
        if self.kinds is not None and dtype.kind not in self.kinds:
            return False
        if self.shape is not None and (len(shape) != len(self.shape)
                                       or any(w is not None and w != n for w, n in zip(self.shape, shape))):
            return False
        return True


class NpzReader:
    """A ``.npz`` archive opened for checked reading (a context manager).

    ``names``: the array names (entry names without ``.npy``); :meth:`header` reads
    one entry's ``.npy`` header, :meth:`read` checks it and reads the array.
    ``max_bytes`` bounds the total bytes of the arrays read through this reader.
    Every failure is an :class:`NpzError` (a ``ValueError``) naming the file (and the entry), except a
    missing, unreadable or directory path, which raises its own ``OSError``.
    """

    def __init__(self, path, max_bytes=MAX_NPZ_BYTES):
        self.path = os.fspath(path)
        self.max_bytes = max_bytes
        self.bytes_read = 0
        if os.path.isdir(self.path):
            raise IsADirectoryError(f"{self.path}: is a folder, not a .npz file")
        try:
            self._zip = zipfile.ZipFile(self.path)
        except _PATH_ERRORS:
            raise
        except _DAMAGED as e:
            raise self.error(f"not a zip archive, or a damaged one ({_why(e)})") from None
        self._infos = {}
        for info in self._zip.infolist():
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if name in self._infos or not info.filename.endswith(".npy"):
                self.close()
                what = "twice" if name in self._infos else "which is not a .npy array"
                raise self.error(f"not a .npz file of arrays: entry {info.filename!r} {what}")
            self._infos[name] = info

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        self._zip.close()

    @property
    def names(self):
        """The array names, in file order."""
        return list(self._infos)

    def error(self, message, name=None):
        return NpzError(self.path, f"entry {name!r}: {message}" if name is not None else message)

    def check_names(self, required, optional=(), extra="error"):
        """Refuse a missing name of ``required`` and (``extra="error"``) any name in
        neither ``required`` nor ``optional``; nothing is read."""
        missing = sorted(set(required) - set(self._infos))
        if missing:
            raise self.error(f"missing entries {missing}")
        unexpected = sorted(set(self._infos) - set(required) - set(optional))
        if unexpected and extra == "error":
            raise self.error(f"unexpected entries {unexpected}")

    def header(self, name):
        """``(dtype, shape, fortran_order, stream)`` of entry ``name``: the ``.npy`` header
        checked (a plain, non-object dtype; a size that agrees with the zip directory),
        and the open stream positioned at the array's first byte."""
        info = self._info(name)
        try:
            f = self._zip.open(info)
            version = npy_format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = npy_format.read_array_header_1_0(f, max_header_size=_MAX_HEADER)
            elif version == (2, 0):
                shape, fortran, dtype = npy_format.read_array_header_2_0(f, max_header_size=_MAX_HEADER)
            else:
                raise ValueError(f"unsupported .npy format version {version}")
            header_size = f.tell()
        except _PATH_ERRORS:
            raise
        except _DAMAGED as e:
            raise self.error(f"damaged array header ({_why(e)})", name) from None
        if dtype.hasobject or dtype.subdtype is not None:
            f.close()
            why = "holds Python objects (pickle), which are never loaded" if dtype.hasobject else "is not a plain dtype"
            raise self.error(f"dtype {dtype} {why}", name)
        nbytes = math.prod(shape) * dtype.itemsize
        if info.file_size != header_size + nbytes:
            f.close()
            raise self.error(f"damaged: the header declares {dtype} {shape} ({nbytes} bytes), the archive "
                             f"holds {info.file_size - header_size} bytes", name)
        return dtype, shape, fortran, f

    def read(self, name, entry=None):
        """The array of entry ``name``, checked against ``entry`` (:class:`Entry`) and
        against ``max_bytes`` before it is read."""
        dtype, shape, fortran, f = self.header(name)
        with f:
            if entry is not None and not entry.matches(dtype, shape):
                raise self.error(f"expected {entry.describe()}, got {dtype} shape {shape}", name)
            nbytes = math.prod(shape) * dtype.itemsize
            if self.bytes_read + nbytes > self.max_bytes:
                raise self.error(f"{dtype} {shape} is {nbytes} bytes: more than the {self.max_bytes} bytes "
                                 f"allowed for this file", name)
            flat = np.empty(math.prod(shape), dtype)
            try:
                got = f.readinto(flat.view(np.uint8)) if nbytes else 0
                trailing = f.read(1)  # reaching the end checks the CRC
            except _PATH_ERRORS:
                raise
            except _DAMAGED as e:
                raise self.error(f"damaged data ({_why(e)})", name) from None
        if got != nbytes or trailing:
            raise self.error(f"damaged data: {got} bytes where {nbytes} were declared", name)
        self.bytes_read += nbytes
        return flat.reshape(shape, order="F" if fortran else "C")

    def _info(self, name):
        try:
            return self._infos[name]
        except KeyError:
            raise self.error(f"no entry {name!r} (entries: {', '.join(self._infos)})") from None


def read_npz(path, expected=None, optional=None, max_bytes=MAX_NPZ_BYTES, extra="error"):
    """The arrays ``{name: array}`` of a ``.npz`` file, checked before they are read.

    expected: ``None`` (read every entry) or ``{name: Entry or None}``: the names that
        must be there, each checked against its :class:`Entry` (``None``: any array).
    optional: ``{name: Entry or None}`` read when present.
    extra: ``"error"`` refuses any other name; ``"ignore"`` leaves it unread.
    max_bytes: bound on the total size of the arrays read.

    Raises :class:`NpzError` (a ``ValueError("<path>: ...")``) for a damaged or unexpected file, before
    allocating any array it refuses; ``FileNotFoundError`` etc. for a bad path.
    """
    optional = dict(optional or {})
    with NpzReader(path, max_bytes) as z:
        if expected is None:
            specs = {name: optional.get(name) for name in z.names}
        else:
            z.check_names(expected, optional, extra)
            specs = {**{n: e for n, e in optional.items() if n in z.names}, **expected}
        for name, entry in specs.items():  # every header first: nothing is read from a file that fails one
            dtype, shape, _, f = z.header(name)
            f.close()
            if entry is not None and not entry.matches(dtype, shape):
                raise z.error(f"expected {entry.describe()}, got {dtype} shape {shape}", name)
        total = sum(z._infos[name].file_size for name in specs)
        if total > max_bytes:
            raise z.error(f"its arrays hold {total} bytes, more than the {max_bytes} allowed")
        return {name: z.read(name, entry) for name, entry in specs.items()}


def _why(e):
    text = str(e) or type(e).__name__
    return f"{type(e).__name__}: {text}" if not isinstance(e, ValueError) else text
