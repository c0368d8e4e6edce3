"""``qtg generate --pairs LIST --out FOLDER``: many transitions, batched through the runtime.

LIST is a text file, one transition a line (``#`` starts a comment; blank lines are
skipped; fields separated by spaces, tabs or commas)::

    A.bvh:FRAME  B.bvh:FRAME  [OUT.bvh]

with the meaning of ``--from`` / ``--to`` (A's last past frame, default its last;
B's first target frame, default 0). Relative clip paths are relative to LIST's folder,
relative OUT names to FOLDER; without OUT the name is ``A-FRAME_to_B-FRAME.bvh``.

Nothing is written before every pair is checked: its clips load, its frames lie in them,
and its context passes the check the model makes (:func:`check_pairs`); an error names
LIST and the line. Every clip is loaded once. The transitions are made in three steps: each pair's
context is taken by :func:`qtg_runtime.rig.transition` up to the model call, the model
runs once per ``--batch`` of contexts (``Model.generate_transition`` on ``(P, 2, ...)``
arrays), and :func:`qtg_runtime.rig.transition` puts each result on its clip's skeleton:
the files are the ones ``qtg generate --from A:F --to B:F`` writes. ``--jobs N`` splits
the list over N processes.
"""

import contextlib
import os
import re
from typing import NamedTuple

import numpy as np

from qtg_runtime import rig, validate

from . import generate, paths


class Pair(NamedTuple):
    """One transition of the list: its line, A and A's last past frame, B and B's first
    target frame (file frame numbers), and the output path."""

    line: int
    a: str
    fa: int
    b: str
    fb: int
    out: str


class _Captured(Exception):
    """Raised by :class:`_Recorder` to stop :func:`qtg_runtime.rig.transition` at the model call."""

    def __init__(self, context):
        super().__init__("context captured")
        self.context = context


class _Recorder:
    """A model that records the context it is given and stops the transition there."""

    def __init__(self, model):
        self._model = model

    def __getattr__(self, name):
        return getattr(self._model, name)

    def generate_transition(self, past_root, past_rot, target_root, target_rot, length=None):
        raise _Captured((past_root, past_rot, target_root, target_rot))


class _Replay(_Recorder):
    """A model that answers with a result computed before (in a batch)."""

    def __init__(self, model, result):
        super().__init__(model)
        self._result = result

    def generate_transition(self, past_root, past_rot, target_root, target_rot, length=None):
        return self._result


@contextlib.contextmanager
def at_line(path, number):
    """Errors raised inside name the pairs list and the line: ``LIST:N: ...``."""
    try:
        yield
    except (ValueError, FileNotFoundError) as e:  # a clip's BVHError is a ValueError
        raise ValueError(f"{path}:{number}: {e}") from None


def read_text(path):
    """The text of the pairs list; a ``ValueError`` names the file and the line of a byte
    that is not UTF-8."""
    paths.check_input(path, "--pairs")
    with open(path, "rb") as f:
        data = f.read()
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise ValueError(f"--pairs {path}:{line}: not UTF-8 text (byte {data[e.start]:#04x})") from None


def read_list(path):
    """``[(line number, A path, A frame, B path, B frame, out or None)]`` of a pairs list."""
    folder = os.path.dirname(os.path.abspath(path))
    here = lambda p: p if os.path.isabs(p) else os.path.join(folder, p)  # noqa: E731
    rows = []
    for number, line in enumerate(read_text(path).splitlines(), 1):
        fields = [x for x in re.split(r"[\s,]+", line.split("#", 1)[0].strip()) if x]
        if not fields:
            continue
        if len(fields) not in (2, 3):
            raise ValueError(f"{path}:{number}: expected 'A.bvh:FRAME B.bvh:FRAME [OUT.bvh]', got {line.strip()!r}")
        where = f"{path}:{number}:"
        a, fa = generate.parse_spec(fields[0], -1, where)
        b, fb = generate.parse_spec(fields[1], 0, where)
        out = fields[2] if len(fields) == 3 else None
        if out is not None:
            paths.check_suffix(out, (".bvh", ".bvh.gz"), where)
        rows.append((number, here(a), fa, here(b), fb, out))
    if not rows:
        raise ValueError(f"--pairs {path}: no pairs (lines 'A.bvh:FRAME B.bvh:FRAME [OUT.bvh]')")
    return rows


def default_name(a, fa, b, fb):
    stem = lambda p: re.sub(r"\.bvh(\.gz)?$", "", os.path.basename(p), flags=re.IGNORECASE)  # noqa: E731
    return f"{stem(a)}-{fa}_to_{stem(b)}-{fb}.bvh"


def plan(rows, folder):
    """``[Pair]``: each row with its output path under ``folder``."""
    out = []
    for line, a, fa, b, fb, name in rows:
        name = name or default_name(a, fa, b, fb)
        out.append(Pair(line, a, fa, b, fb, name if os.path.isabs(name) else os.path.join(folder, name)))
    return out


class Clips:
    """Clips loaded once each: ``get(path) -> (motion at the model's rate, frame scale, model joints)``."""

    def __init__(self, model, scale=1.0, joint_map=None):
        self.model, self.scale, self.joint_map, self.cache = model, scale, joint_map, {}

    def get(self, path):
        if path not in self.cache:
            motion, frame_scale = generate.load_clip(path, self.model.fps, self.scale)
            idx = generate.model_indices(motion, self.model.joint_names, path, self.joint_map, self.model)
            self.cache[path] = motion, frame_scale, idx
        return self.cache[path]

    def pair(self, job):
        """``(A, A's last past frame, B, B's first target frame, A's model joints, B's)`` of
        ``job`` (frames at the model's rate; a ValueError names a clip and the range)."""
        A, a_scale, a_idx = self.get(job.a)
        B, b_scale, b_idx = self.get(job.b)
        ka = generate.frame_number(job.fa, a_scale, A.frames, generate.PAST - 1, 0, job.a, "A")
        kb = generate.frame_number(job.fb, b_scale, B.frames, 0, generate.TARGET - 1, job.b, "B")
        return A, ka, B, kb, a_idx, b_idx


def transitions(model, jobs, place="align", method="qtg", length=None, scale=1.0, joint_map=None, batch=256,
                progress=None, checked=None):
    """Make and write the transitions ``jobs`` ``[Pair]``; returns the count.
    ``progress(n)`` is called as each batch is written. ``checked``: what
    :func:`check_pairs` returned for these jobs and options (their clips, loaded, and
    contexts), so that neither is made twice."""
    clips, contexts = checked or (Clips(model, scale, joint_map), None)
    for start in range(0, len(jobs), batch):
        chunk = jobs[start:start + batch]
        items = [clips.pair(job) for job in chunk]
        batch_contexts = (contexts[start:start + batch] if contexts is not None
                          else [_context(model, *item, place, length) for item in items])
        results = _generate(model, method, length, batch_contexts)
        for job, (A, ka, B, kb, a_idx, b_idx), result in zip(chunk, items, results):
            r = rig.transition(_Replay(model, result), A, ka, B, kb, place, "qtg", length, a_idx, b_idx)
            generate.save_bvh(job.out, rig.scale_motion(r["motion"], 1.0 / scale), job.out)
        if progress:
            progress(len(chunk))
    return len(jobs)


def check_pairs(model, jobs, list_path, place="align", method="qtg", length=None, scale=1.0, joint_map=None):
    """Before anything is written: load every clip of ``jobs``, check every frame number
    and every pair's context with the runtime's one check of a context
    (:func:`qtg_runtime.validate.check_context`: shapes, finite values, quaternions, and
    roots within :data:`qtg_runtime.validate.MAX_DISTANCE_CM` of the first past frame, which
    far-apart clips under ``--place keep`` break); a ValueError names ``list_path`` and
    the pair's line. Returns ``(clips, contexts)``: the loaded :class:`Clips` and each
    job's context, for :func:`transitions` (``checked``)."""
    clips, contexts = Clips(model, scale, joint_map), []
    rig.generator(model, method, length)  # the method and the length
    for job in jobs:
        with at_line(list_path, job.line):
            contexts.append(_context(model, *clips.pair(job), place, length))
            validate.check_context(*contexts[-1], model.joint_names)
    return clips, contexts


def _context(model, A, ka, B, kb, a_idx, b_idx, place, length):
    """The ``(past_root, past_rot, target_root, target_rot)`` the runtime gives the generator."""
    try:
        rig.transition(_Recorder(model), A, ka, B, kb, place, "qtg", length, a_idx, b_idx)
    except _Captured as c:
        return c.context
    raise RuntimeError("rig.transition did not call the model")  # pragma: no cover


def _generate(model, method, length, contexts):
    """``[(root (T, 3), rot (T, J, 4))]``: one generator call on the stacked contexts."""
    gen, _ = rig.generator(model, method, length)
    stacked = [np.stack(parts) for parts in zip(*contexts)]
    root, rot = gen(*stacked)
    return list(zip(root, rot))


def _job(args):
    """One process of ``--jobs``: ``(model path, jobs, options)`` -> count."""
    model_path, jobs, options = args
    return transitions(generate.load_model(model_path), jobs, **options)


def run_pairs(a):
    """``qtg generate --pairs``."""
    for flag, value in (("--from", a.src), ("--to", a.dst), ("--clip", a.clip), ("--png", a.png), ("--gif", a.gif)):
        if value:
            raise ValueError(f"--pairs makes its transitions from the list: leave out {flag}")
    if a.jobs < 1:
        raise ValueError(f"--jobs: expected a positive whole number, got {a.jobs}")
    if os.path.isfile(a.out):
        raise ValueError(f"--out {a.out}: with --pairs, --out is a folder, and this is a file")
    scale = a.scale if a.scale is not None else generate.UNITS[a.units or "cm"]
    jobs = plan(read_list(a.pairs), a.out)
    for job in jobs:
        with at_line(a.pairs, job.line):
            paths.check_input(job.a, "clip A")
            paths.check_input(job.b, "clip B")
    inputs = [("a clip of --pairs", p) for job in jobs for p in (job.a, job.b)]
    paths.check_outputs([("--pairs output", job.out) for job in jobs],
                        inputs + [("--pairs", a.pairs), ("--model", a.model), ("--joint-map", a.joint_map)], a.force)
    joint_map = rig.load_joint_map(a.joint_map) if a.joint_map else None
    options = dict(place=a.place, method=a.method, length=a.length, scale=scale, joint_map=joint_map)
    model = generate.load_model(a.model)
    checked = check_pairs(model, jobs, a.pairs, **options)
    from tqdm import tqdm

    with tqdm(total=len(jobs), desc="transitions", unit="pair", disable=getattr(a, "quiet", False)) as bar:
        if a.jobs == 1:
            transitions(model, jobs, progress=bar.update, checked=checked, **options)
        else:
            from concurrent.futures import ProcessPoolExecutor

            size = max(1, min(64, -(-len(jobs) // a.jobs)))
            parts = [jobs[i:i + size] for i in range(0, len(jobs), size)]
            with ProcessPoolExecutor(a.jobs) as pool:
                for n in pool.map(_job, [(a.model, part, options) for part in parts]):
                    bar.update(n)
    print(f"wrote {len(jobs)} transitions to {a.out}")
    return 0
