"""The checks every command makes on the paths it reads and writes, before any work.

- :func:`check_input`: an input file exists and is a file.
- :func:`check_suffix`: an output name ends as its format needs.
- :func:`check_outputs`: no output is an input or lies in an input folder (ever, even
  with ``--force``), none exists unless ``force``, none is a folder or named twice,
  and each one's folder can be made.
- :func:`check_out_folder`: an output *folder* (``--out`` of ``demo``, ``evaluate``,
  ``train``) is not a file and can be made; :func:`check_not_inside` keeps inputs out of it.
- :func:`new_folder`: make a folder for a command's outputs, gone again if the command
  fails before writing into it.
- :func:`write_output`: run an atomic writer; an ``OSError`` becomes one line naming the output.

Every failure is a ``ValueError`` (``FileNotFoundError`` for a missing input) naming the
option and the path, which ``qtg`` prints as one line (exit code 2). Only the standard
library is imported.
"""

import contextlib
import os


def check_input(path, what):
    """A ``ValueError`` naming ``what`` unless ``path`` is a file."""
    if os.path.isdir(path):
        raise ValueError(f"{what} {path}: is a directory, not a file")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{what} {path}: no such file")


def check_suffix(path, suffixes, what):
    """A ``ValueError`` unless ``path`` (None: nothing to check) ends in one of ``suffixes`` (any case)."""
    if path is not None and not os.fspath(path).lower().endswith(suffixes):
        raise ValueError(f"{what} {path}: expected a name ending in {' or '.join(suffixes)}")


def _inside(path, folder):
    """Whether the real path ``path`` is ``folder`` or lies below it (both real paths)."""
    return os.path.commonpath([path, folder]) == folder


def _folder_problem(path):
    """Why the folder of ``path`` cannot be made, or None: the nearest existing ancestor
    must be a writable folder (``afile/x.png`` with ``afile`` a file cannot be written)."""
    folder = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(folder):
        parent = os.path.dirname(folder)
        if parent == folder:
            return None
        folder = parent
    if not os.path.isdir(folder):
        return f"{folder} is a file, not a folder"
    if not os.access(folder, os.W_OK):
        return f"the folder {folder} is not writable"
    return None


def check_outputs(outputs, inputs, force):
    """Before anything is written: refuse each output ``(what, path)`` of ``outputs`` that
    is one of ``inputs`` ``[(what, path or None)]`` or lies in an input folder (whatever
    ``force`` says: what a command reads is never written over), is named twice, is a
    folder, exists (unless ``force``), or cannot be made."""
    files, folders = {}, []
    for in_what, in_path in inputs:
        if in_path:
            real = os.path.realpath(in_path)
            if os.path.isdir(real):
                folders.append((real, in_what, in_path))
            else:
                files.setdefault(real, (in_what, in_path))
    seen = set()
    for what, path in outputs:
        real = os.path.realpath(path)
        if real in files:
            raise ValueError(f"{what} {path} is an input file ({files[real][0]}); it is never overwritten, "
                             "choose another output name")
        for folder, in_what, in_path in folders:
            if _inside(real, folder):
                where = "is" if real == folder else "lies in"
                raise ValueError(f"{what} {path} {where} the input folder {in_path} ({in_what}); "
                                 "write it outside the folders that are read")
        if real in seen:
            raise ValueError(f"{what} {path} is named twice among the outputs")
        seen.add(real)
        if os.path.isdir(path):
            raise ValueError(f"{what} {path} is a folder")
        if os.path.exists(path) and not force:
            raise ValueError(f"{what} {path} exists; pass --force to overwrite it")
        problem = _folder_problem(path)
        if problem:
            raise ValueError(f"{what} {path}: cannot be written: {problem}")


def check_out_folder(folder, what="--out"):
    """Refuse an output folder that is a file, or whose parent cannot be made."""
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise ValueError(f"{what} {folder} is a file; {what} must be a folder")
    problem = _folder_problem(os.path.join(folder, "x"))
    if problem:
        raise ValueError(f"{what} {folder}: cannot be made: {problem}")


def check_not_inside(folder, inputs, what="--out"):
    """Refuse an output folder that holds one of ``inputs`` ``[(what, path or None)]``:
    a command that writes or clears its files must not reach what it reads."""
    real = os.path.realpath(folder)
    for in_what, in_path in inputs:
        if in_path and _inside(os.path.realpath(in_path), real):
            raise ValueError(f"{what} {folder} holds {in_what} {in_path}, an input; it is never overwritten: "
                             f"choose another {what} folder")


@contextlib.contextmanager
def new_folder(folder):
    """Make ``folder`` (and its missing parents) for the body to write into; when the
    body fails, the folders it made that are still empty go again (those that were
    there stay)."""
    made = []
    path = os.path.abspath(folder)
    while not os.path.exists(path):
        made.append(path)
        path = os.path.dirname(path)
    os.makedirs(folder, exist_ok=True)
    try:
        yield folder
    except BaseException:
        for path in made:  # the deepest first
            if os.listdir(path):
                break
            os.rmdir(path)
        raise


def _makedirs(path, what="output"):
    folder = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{what} {path}: cannot make its folder {folder} ({e.strerror or e})") from None


def write_output(path, what, write):
    """Run ``write()`` (which writes ``path`` atomically); an ``OSError`` becomes a
    ``ValueError`` naming ``what`` and ``path`` (never the temporary file)."""
    _makedirs(path, what)
    try:
        write()
    except OSError as e:
        raise ValueError(f"{what} {path}: cannot write it ({e.strerror or type(e).__name__})") from None
