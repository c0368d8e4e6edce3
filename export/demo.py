"""``qtg demo``: the offline demo on the shipped sample clips and the shipped model.

    qtg demo [--out demo-out] [--force] [--no-gif]

Generates a few transitions with the NumPy runtime (no torch), on locomotion and on
standing gestures. Between clips (``--place align``): walk to run, run to walk, walk
into a turn, both hands raised into a left-hand wave. Inside one clip, where the
ground truth exists: the right-turn clip and the right-hand wave clip (motion kinds
the model never trained on), a run clip of the validation split and a both-hands
raise of the test split (see :data:`SPLITS`). Every window of those clips is
generated and scored; the one drawn is the window of median QTG error (typical:
neither the best nor the worst), chosen by that rule each run. Writes to ``--out``:
``<name>.bvh`` (and ``<name>.truth.bvh``), ``<name>.png`` strips, one ``.gif``,
and ``report.md``: the error against the ground truth next to interpolation's and
inertialization's, and the milliseconds per transition, measured here. Every
transition is made before the first file is written, so a bad ``--model`` or a
``--length`` longer than a clip leaves nothing behind.

Top level: numpy, the standard library, ``qtg_runtime`` and modules of ``qtg_export``
that import no more (matplotlib and threadpoolctl are imported inside functions).
"""

import os
import platform
import time

import numpy as np

from qtg_runtime import bvh, validate
from qtg_runtime.files import atomic_write_bytes

from . import exporter, generate, methods, paths, plot, report, timing

# name, what it shows, (clip A, last past frame), (clip B, first target frame) or None for
# a transition inside clip A (ground truth) at the window of median QTG error.
TRANSITIONS = [
    ("walk-to-run", "walk to run", ("dataset-2_walk_normal_013", 100), ("dataset-2_run_normal_001", 20)),
    ("run-to-walk", "run to walk", ("dataset-2_run_normal_005", 40), ("dataset-2_walk_normal_006", 100)),
    ("walk-to-turn", "walk into a left turn", ("dataset-2_walk_normal_006", 80), ("dataset-2_walk-turn-left_normal_001", 40)),
    ("raise-to-wave", "both hands raised into a left-hand wave",
     ("dataset-2_raise-up-both-hands_normal_069", 30), ("dataset-2_wave-left-hand_normal_024", 90)),
    ("turn-right-truth", "inside the right-turn clip, with the ground truth", ("dataset-2_walk-turn-right_normal_001", None), None),
    ("run-truth", "inside a run clip, with the ground truth", ("dataset-2_run_normal_001", None), None),
    ("raise-truth", "inside a both-hands raise, with the ground truth", ("dataset-2_raise-up-both-hands_normal_069", None), None),
    ("wave-right-truth", "inside a right-hand wave, with the ground truth", ("dataset-2_wave-right-hand_normal_026", None), None),
]
GIF = "turn-right-truth"
# The split of each clip a transition is drawn from, in the model's dataset (cache/both.npz:
# by a hash of the clip's name, qtg_export.dataset.clip_split); the report gives it for the
# clips scored against their ground truth.
SPLITS = {"dataset-2_walk_normal_013": "train",
          "dataset-2_walk_normal_006": "train",
          "dataset-2_run_normal_005": "train",
          "dataset-2_walk-turn-left_normal_001": "train",
          "dataset-2_walk-turn-right_normal_001": "holdout: walk-turn-right, never trained on",
          "dataset-2_run_normal_001": "val: model selection only, not trained on",
          "dataset-2_raise-up-both-hands_normal_069": "test: never trained or tuned on",
          "dataset-2_wave-left-hand_normal_024": "test: never trained or tuned on",
          "dataset-2_wave-right-hand_normal_026": "test, of the held-out kind wave-right-hand: never trained on"}


def sample_path(name, folder=exporter.SAMPLE_DIR):
    """The file of sample clip ``name`` (``.bvh.gz`` or ``.bvh``) in ``folder``."""
    for ext in (".bvh.gz", ".bvh"):
        p = os.path.join(folder, name + ext)
        if os.path.isfile(p):
            return p
    raise FileNotFoundError(f"sample clip {name}.bvh.gz not found in {folder}")


def outputs(out, gif=True):
    """Every file the demo writes, as ``(what, path)``."""
    files = []
    for name, _, _, b in TRANSITIONS:
        files.append(("bvh", os.path.join(out, name + ".bvh")))
        if b is None:
            files.append(("ground truth", os.path.join(out, name + ".truth.bvh")))
        files.append(("png", os.path.join(out, name + ".png")))
    if gif:
        files.append(("gif", os.path.join(out, GIF + ".gif")))
    files.append(("report", os.path.join(out, "report.md")))
    return files


def time_method(fn, context, repeats=50, budget=1.0):
    """Median milliseconds of ``fn(*context)`` over up to ``repeats`` calls (at most
    ``budget`` seconds, at least 5 calls), after 3 warm-up calls. Returns ``(ms, calls)``."""
    t = timing.time_calls(lambda: fn(*context), rounds=repeats, max_seconds=budget, warmup_seconds=0, min_rounds=5)
    return float(np.median(t)) / 1e3, len(t)


def clip_errors(model, path, length=None):
    """Mean joint position error (cm) against the ground truth of QTG, interpolation
    and inertialization of every transition window inside the clip ``path`` (every
    first frame, stride 1), one batch per method. Returns ``({method: (N,) cm},
    last past frame (N,))``; frames at the model's rate."""
    from qtg_runtime import metrics, space

    A, _ = generate.load_clip(path, model.fps)
    idx = generate.model_indices(A, model.joint_names, path)
    root, rot = generate.model_arrays(A, idx)
    T = length or model.transition_length
    L = generate.PAST + T + generate.TARGET
    frames = np.arange(A.frames - L + 1)[:, None] + np.arange(L)
    wr, wq = root[frames], rot[frames]
    true = generate.joint_positions(A, idx)[frames][:, generate.PAST:generate.PAST + T]
    offsets, parents = A.offsets[idx], generate.model_parents(A, idx)
    out = {}
    for name, fn in methods.transition_methods(model, T).items():
        r, q = fn(wr[:, :generate.PAST], wq[:, :generate.PAST], wr[:, -generate.TARGET:], wq[:, -generate.TARGET:])
        out[name] = metrics.mpjpe_cm(space.global_positions(r, q, offsets, parents), true).mean(axis=-1)
    return out, frames[:, generate.PAST - 1]


def timings(model, result, batch=64, length=None):
    """``[(label, ms one at a time, calls, ms per transition in a batch, calls)]``: QTG
    and the baselines on the context of ``result``, one transition per call and a batch
    of ``batch`` per call (ms divided by ``batch``), on one thread (several BLAS threads
    on a busy machine make the batched timings erratic)."""
    ctx = result["context"]
    batched = tuple(np.repeat(c[None], batch, axis=0) for c in ctx)
    rows = []
    with timing.threads(True):
        for name, fn in methods.transition_methods(model, length).items():
            one, n1 = time_method(fn, ctx)
            many, n2 = time_method(fn, batched, repeats=20)
            rows.append((report.LABELS.get(name, name), one, n1, many / batch, n2))
    return rows


THREADS_NOTE = "one BLAS thread (threadpoolctl)"


def _rel(path):
    rel = os.path.relpath(path)
    return path if rel.startswith("..") else rel


def add_demo_arguments(p):
    p.description = ("Offline demo: transitions between the shipped sample clips with the shipped model "
                     "(NumPy runtime), with pictures and a report.")
    p.add_argument("--out", default="demo-out", help="output folder (default demo-out)")
    p.add_argument("--force", action="store_true", help="overwrite the demo's files in --out")
    p.add_argument("--no-gif", dest="gif", action="store_false", help="skip the animated GIF")
    p.add_argument("--model", metavar="MODEL.npz", help="NumPy model file (default: the shipped model)")
    p.add_argument("--length", type=int, help="transition length in frames (default: the model's, 30)")


def run_demo(a):
    """``qtg demo``: every transition made and checked (the model loads, every clip is long
    enough) before anything is written; a new --out folder is left behind only with files in it."""
    t_start = time.perf_counter()
    out = a.out
    paths.check_out_folder(out)
    paths.check_outputs([("--out", path) for _, path in outputs(out, a.gif)], [("--model", a.model)], a.force)
    folder = exporter.SAMPLE_DIR
    model = generate.load_model(a.model)
    T = model.transition_length if a.length is None else validate.check_length(a.length, "--length")
    plot.pyplot()  # matplotlib and pillow are there

    print(f"qtg demo: {len(TRANSITIONS)} transitions of {T} frames between the sample clips in {_rel(folder)}")
    results = [make_transition(model, T, folder, *entry) for entry in TRANSITIONS]
    speed = timings(model, results[0]["result"], length=T)
    with paths.new_folder(out):
        for x in results:
            x["files"] = write_transition(out, x, model.fps, T, a.gif)
            print_transition(x)
        print(f"  speed, with {THREADS_NOTE}:")
        for name, one, n1, many, n2 in speed:
            print(f"  {'':17s} {name:16s} {one:6.3f} ms per transition one at a time, {many:6.3f} ms each in a batch of 64")
        report_path = os.path.join(out, "report.md")
        text = render_report(model, folder, results, speed, time.perf_counter() - t_start, T)
        atomic_write_bytes(report_path, text.encode())
    print(f"report: {_rel(report_path)}")
    print(f"done in {time.perf_counter() - t_start:.1f} s; open {_rel(os.path.join(out, results[0]['name'] + '.png'))} to see a transition")
    return 0


def make_transition(model, T, folder, name, what, a_spec, b_spec):
    """One transition of :data:`TRANSITIONS` (``a_spec`` ``(clip, last past frame)``,
    ``b_spec`` ``(clip, first target frame)`` or None: inside clip A, at the window of
    median QTG error), generated and scored, nothing written. A ValueError names a clip
    too short for a window of ``2 + T + 2`` frames."""
    a_path, a_frame = sample_path(a_spec[0], folder), a_spec[1]
    b_path, b_frame = (sample_path(b_spec[0], folder), b_spec[1]) if b_spec else (None, None)
    within = b_path is None
    clip = None
    if within:
        errors, last_past = clip_errors(model, a_path, T)
        if not len(last_past):
            raise ValueError(f"{_rel(a_path)}: too short for one window of {generate.PAST} + {T} + {generate.TARGET} "
                             f"frames; choose a shorter --length")
        k = int(np.argsort(errors["qtg"], kind="stable")[(len(last_past) - 1) // 2])
        scale = generate.load_clip(a_path, model.fps)[1]
        a_frame = int(round(last_past[k] / scale))
        clip = dict(errors=errors, windows=len(last_past), chosen=int(last_past[k]))
    r = generate.from_files(model, a_path, a_frame, b_path, b_frame, "align", "qtg", within,
                            baselines=("interpolation", "inertialization"), length=T)
    rows, parents = generate.picture_rows(r)
    title = f"{what}: " + generate._title(a_path, r["a_frame"], b_path, r["b_frame"], within)
    return dict(name=name, what=what, a_path=a_path, b_path=b_path, a_file_frame=a_frame, b_file_frame=b_frame,
                result=r, clip=clip, rows=rows, parents=parents, title=title)


def write_transition(out, x, fps, T, gif):
    """Write the files of transition ``x`` (:func:`make_transition`) into ``out``: its
    BVH (and ground truth), its PNG strip, and the GIF of :data:`GIF`; returns their paths."""
    r, name = x["result"], x["name"]
    written = [os.path.join(out, name + ".bvh")]
    bvh.save(written[-1], r["motion"])
    if r["truth"] is not None:
        written.append(os.path.join(out, name + ".truth.bvh"))
        bvh.save(written[-1], r["truth"])
    written.append(os.path.join(out, name + ".png"))
    plot.strip(written[-1], x["rows"], x["parents"], generate.phases(T), title=x["title"])
    if gif and name == GIF:
        written.append(os.path.join(out, name + ".gif"))
        plot.animate(written[-1], x["rows"], x["parents"], generate.phases(T), fps=fps, title=x["title"])
    return written


def print_transition(x):
    """The lines of transition ``x`` on stdout: what it shows, its errors, its files."""
    r, errors = x["result"], x["result"]["errors"]
    print(f"  {x['name']:17s} {x['what']}")
    if x["clip"]:
        e = x["clip"]["errors"]
        print(f"  {'':17s} mean joint error over its {x['clip']['windows']} windows: QTG {e['qtg'].mean():.2f} cm, "
              f"interpolation {e['interpolation'].mean():.2f} cm, inertialization {e['inertialization'].mean():.2f} cm")
        print(f"  {'':17s} drawn: the median-error window, frames {r['a_frame'] - 1}-{r['b_frame'] + 1}: QTG "
              f"{errors['qtg']:.2f} cm, interpolation {errors['interpolation']:.2f} cm, inertialization "
              f"{errors['inertialization']:.2f} cm")
    print(f"  {'':17s} " + "  ".join(_rel(p) for p in x["files"]))


def render_report(model, folder, results, speed, seconds, length=None):
    """The Markdown text of ``report.md``."""
    T = length or model.transition_length
    lines = ["# QTG demo", "",
             f"Transitions of {T} frames at {model.fps:g} fps generated by the NumPy runtime between the sample clips in "
             f"`{_rel(folder)}` (Bandai Namco Research Motion Dataset, CC BY-NC 4.0; see ATTRIBUTION.md there).", "",
             f"Model: `{_rel(model.path)}`" + _model_note(model) + ".", "",
             "Past context: 2 frames of clip A ending at its frame; target context: 2 frames of clip B starting at its "
             "frame; `align` placement turns and moves B so that the character continues along A's path. "
             "In the pictures: past frames green, generated frames red, target frames blue, ground truth grey.", "",
             "| transition | past (A, frames) | target (B, frames) | files |", "| --- | --- | --- | --- |"]
    for x in results:
        r = x["result"]
        a = f"{_base(x['a_path'])} {r['a_frame'] - 1}-{r['a_frame']}{_split_tag(x['a_path'])}"
        b = f"{_base(x['b_path'] or x['a_path'])} {r['b_frame']}-{r['b_frame'] + 1}{_split_tag(x['b_path'] or x['a_path'])}"
        files = ", ".join(f"[{os.path.basename(p)}]({os.path.basename(p)})" for p in x["files"])
        lines.append(f"| {x['what']} | {a} | {b} | {files} |")
    scored = [x for x in results if x["clip"]]
    lines += ["", "## Error against the ground truth", "",
              f"Mean per-joint position error (cm) over the {T} generated frames, {len(results[0]['result']['idx'])} joints, "
              f"against the true in-between frames, for every window of 2 + {T} + 2 frames inside the {len(scored)} clips "
              "(every first frame):", "",
              "| clip (split) | windows | QTG mean | QTG best / median / worst | interpolation mean | inertialization mean |",
              "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for x in results:
        if x["clip"]:
            c, e = x["clip"], x["clip"]["errors"]
            q = e["qtg"]
            split = SPLITS.get(_base(x["a_path"]), "")
            lines.append(f"| {_base(x['a_path'])} ({split}) | {c['windows']} | {q.mean():.2f} | "
                         f"{q.min():.2f} / {np.sort(q)[(len(q) - 1) // 2]:.2f} / {q.max():.2f} | {e['interpolation'].mean():.2f} | "
                         f"{e['inertialization'].mean():.2f} |")
    lines += ["", "The window drawn for each clip is its median-QTG-error window (picked by that rule, so the picture "
              "is typical, neither the best nor the worst):", "",
              "| clip | frames | QTG | interpolation | inertialization |", "| --- | --- | ---: | ---: | ---: |"]
    for x in results:
        if x["clip"]:
            r, e = x["result"], x["result"]["errors"]
            lines.append(f"| {_base(x['a_path'])} | {r['a_frame'] - 1}-{r['b_frame'] + 1} | {e['qtg']:.2f} | "
                         f"{e['interpolation']:.2f} | {e['inertialization']:.2f} |")
    lines += ["", f"These are {len(scored)} clips, not an evaluation; `qtg evaluate` gives the error over the held-out sets.", "",
              "## Speed", "",
              "Milliseconds per transition, measured by this run (median of the calls counted), on the first transition's "
              f"context, with {THREADS_NOTE}; `qtg bench` times every engine more carefully:", "",
              "| method | one transition per call (ms) | calls | per transition, batch of 64 (ms) | calls |",
              "| --- | ---: | ---: | ---: | ---: |"]
    for name, one, n1, many, n2 in speed:
        lines.append(f"| {name} | {one:.3f} | {n1} | {many:.4f} | {n2} |")
    lines += ["", f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, {platform.system()}, Python "
              f"{platform.python_version()}, NumPy {np.__version__}. The demo took {seconds:.1f} s.", "",
              "## The same with `qtg generate`", "", "```sh"]
    for x in results:
        r = x["result"]
        if x["b_path"] is None:
            lines.append(f"qtg generate --clip {_rel(x['a_path'])} --at {x['a_file_frame']} --out {x['name']}.bvh --png {x['name']}.png")
        else:
            lines.append(f"qtg generate --from {_rel(x['a_path'])}:{x['a_file_frame']} --to {_rel(x['b_path'])}:{x['b_file_frame']} "
                         f"--out {x['name']}.bvh --png {x['name']}.png")
    lines += ["```", ""]
    return "\n".join(lines)


def _model_note(model):
    """A few facts about the model: its kind, weights hash, and training where recorded."""
    bits = [str(model.kind), f"weights sha256 {model.sha256[:12]}"]
    t = model.training
    if "epoch" in t:
        bits.append(f"trained {t['epoch']} epochs")
    if "best" in t and "best_metric" in t:
        bits.append(f"{t['best_metric']} {t['best']:.2f}")
    return f" ({', '.join(bits)})"


def _split_tag(path):
    """`` (split)`` of a sample clip, its first word in :data:`SPLITS` (empty when not listed)."""
    split = SPLITS.get(_base(path), "")
    return f" ({split.split(':')[0].split(',')[0]})" if split else ""


def _base(path):
    name = os.path.basename(path)
    for ext in (".bvh.gz", ".bvh"):
        if name.endswith(ext):
            return name[: -len(ext)]
    return name
