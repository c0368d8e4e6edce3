"""The README's results and benchmark tables, made from committed result files.

    python tools/readme_tables.py                      # rebuild both tables from the files the README names
    python tools/readme_tables.py --results results/test/results.json --bench benchmarks/results/X.json
    python tools/readme_tables.py --check              # exit 1 if README.md is not what this makes

The README holds each table between two markers that name its source files::

    <!-- results:begin results/test/results.json -->
    ... made by this script ...
    <!-- results:end -->
    <!-- bench:begin benchmarks/results/2026-12-13T1254.json -->
    ...
    <!-- bench:end -->
    <!-- model:begin qtg_runtime/models/qtg.npz -->
    ...
    <!-- model:end -->

Without ``--results`` / ``--bench`` the script reads the files the markers name; with
them, it writes the new names into the markers. ``--check`` writes nothing and exits 1
(with a diff) when the README differs from what the files make; ``tests/test_readme.py``
runs the same check, so a README figure cannot drift from its file.

Results files are ``qtg evaluate`` results.json (version 2, :mod:`qtg_export.evaluate`);
benchmark files are ``qtg bench --json`` output; the model card's facts come from the
weight file's metadata (:func:`qtg_runtime.load_model`). Paths are relative to the
repository root. The standard library and ``qtg_runtime`` only.
"""

import argparse
import difflib
import json
import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
BLOCKS = ("model", "results", "bench")
MARKER = re.compile(r"<!-- (?P<name>model|results|bench):begin(?P<files>[^>]*?)-->\n(?P<body>.*?)<!-- (?P=name):end -->\n",
                    re.S)
RESULTS_VERSION = 3
MAIN_LENGTH = 30  # per-kind rows at this length when evaluated (else at the first length)
BUDGET_US = 330.0
COMPARED = ("qtg", "inertialization")
LABELS = {"qtg": "QTG", "interpolation": "interpolation", "inertialization": "inertialization"}


# ----------------------------------------------------------------------------- files

def load_json(path, root=ROOT):
    """The JSON document at ``path`` (relative to ``root``); ValueError naming the file."""
    full = Path(root) / path
    try:
        return json.loads(full.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file (the README's tables are made from committed result files)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a JSON file ({e})") from None


def evaluate_command(path, results, root=ROOT):
    """The ``qtg evaluate`` command that wrote ``path``: the ``Command:`` line of the
    results.md beside it, else rebuilt from results.json (data, lengths, stride, split)."""
    md = (Path(root) / path).parent / "results.md"
    if md.is_file():
        found = re.search(r"^Command: `(qtg evaluate [^`]+)`", md.read_text(encoding="utf-8"), re.M)
        if found:
            return found.group(1)
    parts = ["qtg evaluate"] + [f"--data {d}" for d in results["data"]]
    parts += [f"--out {Path(path).parent.as_posix()}", f"--lengths {','.join(map(str, results['lengths']))}",
              f"--stride {results['stride']}", f"--split {results['split']}"]
    return " ".join(parts)


# ----------------------------------------------------------------------------- formatting

def fmt(x, digits=2):
    return "–" if x is None else f"{x:.{digits}f}"


def pct(x):
    return "–" if x is None else f"{100 * x:.0f}%"


def us(x):
    """Microseconds: one decimal below 1,000, whole numbers with thousands commas above."""
    return "–" if x is None else (f"{x:.1f}" if x < 1000 else f"{x:,.0f}")


def row(cells):
    return "| " + " | ".join(cells) + " |"


def header(cells, text_columns):
    return [row(cells), "|" + "|".join("---" if i < text_columns else "---:" for i in range(len(cells))) + "|"]


# ----------------------------------------------------------------------------- results

def check_results(path, results):
    if not isinstance(results, dict) or results.get("version") != RESULTS_VERSION or "by_length" not in results:
        raise ValueError(f"{path}: not a qtg evaluate results.json of version {RESULTS_VERSION} "
                         f"(version {results.get('version') if isinstance(results, dict) else None!r})")


def main_length(results):
    """The length whose windows get one row per kind: 30 frames when evaluated, else the first."""
    return MAIN_LENGTH if MAIN_LENGTH in results["lengths"] else results["lengths"][0]


def compared_cells(r, name, kind=None):
    """cm, ratio to interpolation and share of worse windows of method ``name`` at one
    length ``r`` (all windows, or kind ``kind``); dashes when it was not evaluated."""
    v = r["vs_interpolation"].get(name)
    if v is None:
        return ["–"] * 3
    if kind is not None:
        v = v["per_kind"].get(kind)
        if v is None:
            return ["–"] * 3
    return [fmt(v["mpjpe_cm"]), fmt(v["ratio"]), pct(v["windows_worse"])]


def confidence_cell(r, kind=None):
    c = r["confidence"].get("qtg")
    if c is None:
        return "–"
    if kind is not None:
        c = c["per_kind"].get(kind)
    return "–" if c is None else fmt(c["mean"], 3)


def results_rows(r, kinds):
    """Table rows of one length ``r`` (a ``by_length`` entry): one per kind of ``kinds``,
    then all windows and the mean of the per-kind ratios."""
    n = str(r["length"])
    interp = r["methods"].get("interpolation")
    out = []
    for k in kinds:
        cells = [n, k, str(r["by_kind"][k]["windows"]), fmt(interp["per_kind"][k]["mpjpe_cm"]) if interp else "–"]
        for m in COMPARED:
            cells += compared_cells(r, m, k)
        out.append(row(cells + [confidence_cell(r, k)]))
    cells = [n, "**all windows**", str(r["windows"]), fmt(interp["mpjpe_cm"]) if interp else "–"]
    for m in COMPARED:
        cells += compared_cells(r, m)
    out.append(row(cells + [confidence_cell(r)]))
    cells = [n, "mean of per-kind ratios", "", ""]
    for m in COMPARED:
        v = r["vs_interpolation"].get(m)
        cells += ["", fmt(v["mean_kind_ratio"]) if v else "–", ""]
    out.append(row(cells + [""]))
    return out


def model_note(results):
    """', QTG from `PATH` (sha256 `abcd...`)' when the file records its model (files
    written before results.json had ``model`` do not)."""
    m = results.get("model")
    if not m:
        return ""
    return f", QTG from `{m['path']}` (sha256 `{m['sha256'][:16]}...`{'' if m['gate'] else ', gate off'})"


def results_table(path, results, command):
    """The README's results table of one results.json (Markdown lines)."""
    check_results(path, results)
    main = main_length(results)
    lengths = ", ".join(map(str, results["lengths"]))
    data = ", ".join(f"`{d}`" for d in results["data"])
    report = Path(path).parent / "results.md"
    lines = [f"From [`{path}`]({path}): split `{results['split']}` of {data}, {results['clips']} clips at "
             f"{results['fps']:g} fps, a window of 2 + N + 2 frames every {results['stride']} frames, "
             f"N = {lengths}; one row per motion kind at N = {main}{model_note(results)}. Made by:", "",
             "```sh", command, "```", ""]
    cols = ["N", "kind", "windows", "interpolation cm"]
    for m in COMPARED:
        cols += [f"{LABELS[m]} cm", "× interp.", "worse"]
    lines += header(cols + ["QTG confidence"], 2)
    for n in results["lengths"]:
        r = results["by_length"][str(n)]
        lines += results_rows(r, list(r["by_kind"]) if n == main else [])
    if "qtg" in results.get("unavailable", {}):
        lines += ["", f"QTG was not evaluated: {results['unavailable']['qtg']}."]
    lines += ["", f"Every metric (L2P, L2Q, NPSS, foot skate, seams, per source): [`{report.as_posix()}`]({report.as_posix()})."]
    return lines


# ----------------------------------------------------------------------------- benchmarks

def blas(doc):
    """'OpenBLAS 0.3.31 (SkylakeX, pthreads)' from the machine's threadpool_info."""
    for lib in doc.get("machine", {}).get("threadpool_info", []):
        if lib.get("user_api") == "blas":
            extra = ", ".join(x for x in (lib.get("architecture"), lib.get("threading_layer")) if x)
            return f"{lib.get('internal_api', 'BLAS')} {lib.get('version', '')}".strip() + (f" ({extra})" if extra else "")
    return "BLAS unknown"


def bench_groups(doc):
    """``{(engine, threads, frames): {batch: row}}`` in the file's row order (rows of
    files written before ``length`` existed are at the model's own length)."""
    own = doc["model"]["config"].get("transition", 30)
    groups = {}
    for r in doc["rows"]:
        groups.setdefault((r["engine"], str(r["threads"]), r.get("length") or own), {})[r["batch"]] = r
    return groups


def bench_table(path, doc):
    """The README's benchmark table of one ``qtg bench --json`` file (Markdown lines):
    one row per engine and length, µs per transition and the ratio to onnxruntime's time
    at every batch size, one thread and the default threads in one cell ("1 / default"),
    and the paper's budget at the smallest batch, one thread."""
    if not isinstance(doc, dict) or not isinstance(doc.get("rows"), list) or "model" not in doc:
        raise ValueError(f"{path}: not a qtg bench --json file (no 'rows' and 'model')")
    rows = {}  # (engine, frames) -> {threads: {batch: row}}, in the file's order
    for (engine, threads, frames), by_batch in bench_groups(doc).items():
        rows.setdefault((engine, frames), {})[threads] = by_batch
    batches = sorted({b for g in rows.values() for t in g.values() for b in t})
    threads = sorted({t for g in rows.values() for t in g}, key=lambda t: (t != "1", t))
    m, c = doc.get("machine", {}), doc["model"]["config"]
    lines = [f"From [`{path}`]({path}), {doc.get('time', '')}: {m.get('machine', '')}, {m.get('cpus', '?')} CPUs, "
             f"{blas(doc)}, numpy {m.get('numpy', '?')}, Python {m.get('python', '?')}; model `{doc['model'].get('npz')}` "
             f"(latent {c.get('latent')}, hidden {c.get('hidden')}, GRU {c.get('gru')}); "
             f"{doc.get('passes', 1)} interleaved passes; medians. Made by:", "",
             "```sh", doc.get("command", "qtg bench"), "```", ""]
    both = " / ".join("1 thread" if t == "1" else t for t in threads)
    cols = ["engine", "frames"]
    for b in batches:
        cols += [f"batch {b}: µs/transition ({both})", "× ORT"]
    lines += header(cols + [f"batch {batches[0]}, 1 thread: × budget"], 1)

    def cell(by_threads, b, value):
        values = [value(by_threads[t][b]) if b in by_threads.get(t, {}) else "–" for t in threads]
        return "–" if all(v in ("–", "") for v in values) else " / ".join(values)

    for (engine, frames), by_threads in rows.items():
        cells = [engine, str(frames)]
        for b in batches:
            cells += [cell(by_threads, b, lambda r: us(r["per_transition_us"])),
                      cell(by_threads, b, lambda r: fmt(r.get("vs_onnxruntime")))]
        first = by_threads.get(threads[0], {}).get(batches[0])
        cells.append(fmt(first["per_transition_us"] / BUDGET_US) if first else "–")
        lines.append(row(cells))
    lines += ["", f"× ORT: time per call over onnxruntime's at the same batch and threading (below 1: faster); "
                  f"× budget: µs per transition over the paper's {BUDGET_US:g} µs. Every column, p99 and the "
                  f"machine's swings: [benchmarks/README.md](benchmarks/README.md)."]
    return lines


# ----------------------------------------------------------------------------- model card

TRAIN_OPTIONS = ("model", "latent", "hidden", "gru", "base", "window", "batch", "lr", "epochs", "lr_decay_epochs",
                 "lengths", "augment", "p_mirror", "p_reverse", "p_tempo", "tempo", "p_splice", "p_posture", "posture_deg",
                 "p_freeze", "stride", "seed", "threads", "w_safe", "init")
# An augmentation's own options, shown only when it is on.
AUGMENT_OPTIONS = {"p_mirror": "mirror", "p_reverse": "reverse", "p_tempo": "tempo", "tempo": "tempo",
                   "p_splice": "splice", "p_posture": "posture", "posture_deg": "posture",
                   "p_freeze": "freeze"}


def train_command(training):
    """The ``qtg train`` options the model was trained with (from its metadata's ``args``)."""
    args = training.get("args", {})
    parts = ["qtg train", f"--data {training.get('data', 'CACHE')}"]
    augment = set(str(args.get("augment") or "").split(","))
    for k in TRAIN_OPTIONS:
        v = args.get(k)
        if v is None or v == "" or (k in AUGMENT_OPTIONS and AUGMENT_OPTIONS[k] not in augment):
            continue
        v = ",".join(map(str, v)) if isinstance(v, (list, tuple)) else (f"{v:g}" if isinstance(v, float) else v)
        parts.append(f"--{k.replace('_', '-')} {v}")
    return " ".join(parts)


def _started(training):
    """Where a fine-tuned model started (its metadata's ``init``), or nothing."""
    init = training.get("init")
    if not isinstance(init, dict):
        return ""
    sha = f"sha256 `{init['weights_sha256'][:16]}...`, " if init.get("weights_sha256") else ""
    return (f"fine-tuned from `{init.get('checkpoint', '?')}` ({sha}epoch {init.get('epoch', '?')}, step "
            f"{init.get('global_step', '?')}), then its own ")


def model_table(path, root=ROOT):
    """The README's short model card: facts read from the weight file's metadata."""
    sys.path.insert(0, str(root))
    import qtg_runtime

    m = qtg_runtime.load_model(Path(root) / path)
    c, meta, t = m.config, m.meta, m.training or {}
    params = sum(int(w.size) for w in m.weights.values())
    sizes = f"latent {c.get('latent')}, hidden {c.get('hidden')}, GRU {c.get('gru')}; pose {c.get('pose_size')} values"
    gate = "calibrated (`qtg calibrate`)" if m.has_gate else "none (confidence always 1)"
    best = t.get("best")
    rows = [("file", f"`{path}`, weight format v{meta.get('format_version')}, sha256 `{m.sha256[:16]}...`"),
            ("model", f"{m.kind.upper()}, {sizes}, {params:,} parameters, blend `{c.get('base')}`, "
                      f"window `{c.get('window')}`"),
            ("skeleton", f"{m.num_joints} joints, `{m.joint_names[0]}` to `{m.joint_names[-1]}`, {m.fps:g} fps"),
            ("default length", f"{m.transition_length} frames (any length with `length=`)"),
            ("safety gate", gate),
            ("data", f"`{t.get('data', '?')}`: {m.attribution}"),
            ("licence", m.license),
            ("training", _started(t) + f"epoch {t.get('epoch', '?')}, step {t.get('global_step', '?')}; checkpoint "
                         f"`{t.get('checkpoint', '?')}` chosen on the {t.get('best_metric', '?')}"
                         + (f" ({best:.2f})" if isinstance(best, (int, float)) else "")),
            ("recipe", f"`{train_command(t)}`")]
    return ["| | |", "| --- | --- |"] + [row([k, v]) for k, v in rows]


# ----------------------------------------------------------------------------- the README

def block_body(name, files, root=ROOT):
    """The Markdown between the markers of block ``name`` made from ``files``."""
    lines = []
    for path in files:
        if lines:
            lines.append("")
        if name == "model":
            lines += model_table(path, root)
            continue
        doc = load_json(path, root)
        if name == "results":
            check_results(path, doc)
            lines += results_table(path, doc, evaluate_command(path, doc, root))
        else:
            lines += bench_table(path, doc)
    return "\n".join(lines) + "\n"


def blocks(text):
    """``{name: [files]}`` of the README's marked blocks; ValueError when one is missing or doubled."""
    found = {}
    for m in MARKER.finditer(text):
        if m.group("name") in found:
            raise ValueError(f"README: two '<!-- {m.group('name')}:begin -->' blocks")
        found[m.group("name")] = m.group("files").split()
    missing = [b for b in BLOCKS if b not in found]
    if missing:
        raise ValueError(f"README: no '<!-- {missing[0]}:begin FILE -->' ... '<!-- {missing[0]}:end -->' block")
    return found


def build(text, files=None, root=ROOT):
    """``text`` (the README) with every marked block remade. ``files``: ``{name: [paths]}``
    replacing the files the markers name (default: those files)."""
    named = blocks(text)
    named.update({k: v for k, v in (files or {}).items() if v})
    for name, paths in named.items():
        if not paths:
            raise ValueError(f"README: the {name} block names no file")

    def remake(m):
        name = m.group("name")
        paths = named[name]
        return f"<!-- {name}:begin {' '.join(paths)} -->\n{block_body(name, paths, root)}<!-- {name}:end -->\n"

    return MARKER.sub(remake, text)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", action="append", help="qtg evaluate results.json (repeatable; default: the README's)")
    p.add_argument("--bench", action="append", help="qtg bench --json file (repeatable; default: the README's)")
    p.add_argument("--model", action="append", help="weight file (.npz) of the model card (default: the README's)")
    p.add_argument("--readme", default=str(README), help="the README to rebuild (default README.md)")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if the README differs")
    a = p.parse_args(argv)
    readme = Path(a.readme)
    try:
        old = readme.read_text(encoding="utf-8")
        new = build(old, {"model": a.model, "results": a.results, "bench": a.bench})
    except (OSError, ValueError) as e:
        print(f"readme_tables: error: {e}", file=sys.stderr)
        return 2
    if a.check:
        if new != old:
            sys.stdout.writelines(difflib.unified_diff(old.splitlines(True), new.splitlines(True), str(readme), "made"))
            print(f"{readme}: tables differ from their result files; run python tools/readme_tables.py", file=sys.stderr)
            return 1
        return 0
    if new != old:
        tmp = readme.with_name(f".{readme.name}.tmp-{os.getpid()}")
        tmp.write_text(new, encoding="utf-8")
        os.replace(tmp, readme)
        print(f"wrote {readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
