"""``qtg bench``: every engine side by side, in one run, on the same model and inputs.

    qtg bench [--model MODEL.npz] [--batch 1,64,256] [--lengths 30] [--json OUT.json] [--rounds N]

Engines (each at every batch size):

- ``numpy run``: the NumPy runtime, ``model.run(past, target)`` in model space;
- ``numpy generate``: ``model.generate_transition(...)`` in world space, with the
  conversions to and from model space;
- ``onnxruntime``: the exported ONNX graph of the same model;
- ``torch``: the PyTorch model, eager, under ``torch.inference_mode()``;
- ``interpolation`` and ``inertialization``: the classical baselines
  (:mod:`qtg_runtime.baselines`), for scale.

Each model engine runs twice: on one thread and with the engine's default threading
(:func:`qtg_export.timing.threads`; onnxruntime gets a session with one intra-op and
one inter-op thread). ``--lengths`` times the NumPy engines and the baselines at
several transition lengths (frames); onnxruntime and torch run the model's own
length only (their graph and module are built for it).

What is timed is the call alone: sessions are created, models loaded and inputs
prepared (real context windows of the dataset cache, or of the shipped sample
clips) before the timed region. The engines are timed in interleaved passes, each
block after a busy pause and a warm-up (:mod:`qtg_export.timing`); the table gives
the median and the 99th percentile per call, the median per transition and
transitions per second, the model's MACs per transition (``qtg ops``: forward hooks
on the torch model) and the achieved GFLOP/s (``2 * MACs * batch / median``), the
median per transition over the 0.33 ms budget, and the time per call over
onnxruntime's at the same batch, length and threading (below 1: faster).

Top level imports only numpy, the standard library and ``qtg_runtime``; torch,
onnxruntime and threadpoolctl are imported inside functions.
"""

import dataclasses
import functools
import inspect
import json
import math
import os
import platform
import sys
import tempfile
import time

import numpy as np

import qtg_runtime
from qtg_runtime import files, space
from qtg_runtime import model as runtime_model

from . import exporter, methods, timing

BUDGET_US = 330.0  # the paper's 0.33 ms per 30-frame transition
JSON_VERSION = 2   # 2: rows carry the transition length ("length")
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_CACHE = os.path.join(REPO, "cache", "bandai.npz")
ENGINE_KINDS = ("numpy", "onnxruntime", "torch", "baselines")
MAX_BATCH = 65536  # largest --batch: its inputs and every engine's buffers stay well within memory


# --- inputs --------------------------------------------------------------------

@dataclasses.dataclass
class Inputs:
    """Context windows for every engine, one row per transition.

    ``past``, ``target``: model-space pose vectors ``(N, 2, D)`` float32;
    ``past_root`` ``(N, 2, 3)``, ``past_rot`` ``(N, 2, J, 4)``, ``target_root``,
    ``target_rot``: the same windows in world space, float32 (what a game passes);
    ``source``: where they came from."""

    past: np.ndarray
    target: np.ndarray
    past_root: np.ndarray
    past_rot: np.ndarray
    target_root: np.ndarray
    target_rot: np.ndarray
    source: str

    def batch(self, b):
        """The first ``b`` windows (repeated when there are fewer), as contiguous arrays."""
        idx = np.arange(b) % len(self.past)
        return {k: np.ascontiguousarray(getattr(self, k)[idx])
                for k in ("past", "target", "past_root", "past_rot", "target_root", "target_rot")}


def sample_dataset():
    """The shipped sample clips prepared into a temporary dataset cache and loaded
    (a fraction of a second): a :class:`qtg_export.dataset.Dataset`."""
    from . import dataset

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "sample.npz")
        dataset.prepare(exporter.SAMPLE_DIR, path, dataset.Config(), progress=False)
        return dataset.load(path)


def load_inputs(n, data=None, split="test", stride=10):
    """Up to ``n`` real context windows (see :class:`Inputs`).

    ``data``: a dataset cache (``qtg prepare``); default ``cache/bandai.npz`` when
    present, else (or with ``data="sample"``) the shipped sample clips
    (:func:`sample_dataset`: all its windows, of every kind). Windows of ``split``
    are used when it has any, else of every split."""
    from . import dataset

    if data is None and os.path.exists(DEFAULT_CACHE):
        data = DEFAULT_CACHE
    if data is None or data == "sample":  # every window of the few clips: all their kinds of motion
        return _windows(sample_dataset(), n, None, stride, "shipped sample clips")
    if not os.path.exists(data):
        raise ValueError(f"--data: no dataset cache at {data}")
    return _windows(dataset.load(data), n, split, stride, os.path.relpath(data))


def _windows(ds, n, split, stride, source):
    """Up to ``n`` windows of ``split`` (None: every split; also when ``split`` has none)."""
    index = ds.window_index(split, stride)
    if split is not None and len(index) == 0:
        index, split = ds.window_index(None, stride), None
    split = split or "all"
    if len(index) == 0:
        raise ValueError(f"{source}: no windows of {ds.window_length} frames")
    # spread the chosen windows over the whole split
    index = index[np.linspace(0, len(index) - 1, min(n, len(index))).astype(int)]
    root, rot = ds.world_windows(index)
    model_space = ds.windows(index=index)
    P, T = space.PAST, space.TARGET
    return Inputs(
        past=np.ascontiguousarray(model_space[:, :P]), target=np.ascontiguousarray(model_space[:, -T:]),
        past_root=root[:, :P].astype(np.float32), past_rot=rot[:, :P].astype(np.float32),
        target_root=root[:, -T:].astype(np.float32), target_rot=rot[:, -T:].astype(np.float32),
        source=f"{source}, {len(index)} {split} windows")


# --- the engines ---------------------------------------------------------------

@dataclasses.dataclass
class Engine:
    """One row kind of the table: ``setup(batch_inputs) -> fn`` prepares a call
    (outside the timed region) and returns the zero-argument function to time."""

    name: str
    single: bool          # one thread, or the default threading
    setup: object
    macs: int = None      # per transition; None for the baselines
    torch: bool = False   # the engine is torch (threads() also pins torch's pool)
    length: int = None    # frames per transition; None: not stated

    @property
    def threads(self):
        return "1" if self.single else "default"

    @property
    def label(self):
        frames = "" if self.length is None else f", {self.length} frames"
        return f"{self.name} ({self.threads}{frames})"


def check_lengths(model, lengths):
    """A ValueError when ``lengths`` asks for another length than the model's and
    this runtime's ``Model.run`` / ``generate_transition`` take no ``length=``."""
    other = [n for n in lengths if n != model.transition_length]
    for fn in (model.run, model.generate_transition):
        if other and "length" not in inspect.signature(fn).parameters:
            raise ValueError(f"--lengths {','.join(map(str, lengths))}: this qtg_runtime's Model.{fn.__name__} has no "
                             f"length= argument; it generates {model.transition_length} frames only")


def numpy_engines(model, macs, length):
    """``model.run`` and ``model.generate_transition`` of the NumPy runtime, at
    ``length`` frames (``length=`` is passed only when not the model's own)."""
    T = model.transition_length
    run = methods.with_length(model.run, length, T)
    generate = methods.with_length(model.generate_transition, length, T)

    def setup_run(b):
        past, target = b["past"], b["target"]
        return lambda: run(past, target)

    def setup_generate(b):
        args = (b["past_root"], b["past_rot"], b["target_root"], b["target_rot"])
        return lambda: generate(*args)

    def setup_generate_no_feet(b):  # without the foot clean-up (qtg_runtime.feet), which is on by default
        args = (b["past_root"], b["past_rot"], b["target_root"], b["target_rot"])
        return lambda: generate(*args, plant_feet=False)

    engines = [Engine("numpy run", s, setup_run, macs, length=length) for s in (True, False)] + \
              [Engine("numpy generate", s, setup_generate, macs, length=length) for s in (True, False)] + \
              [Engine("numpy generate, no feet", s, setup_generate_no_feet, macs, length=length) for s in (True, False)]
    if model.has_gate:  # the safety gate's cost: the same model loaded with gate=False
        ungated = qtg_runtime.load_model(model.path, gate=False)
        plain = methods.with_length(ungated.generate_transition, length, T)

        def setup_generate_no_gate(b):
            args = (b["past_root"], b["past_rot"], b["target_root"], b["target_rot"])
            return lambda: plain(*args, plant_feet=False)

        engines += [Engine("numpy generate, no feet, no gate", s, setup_generate_no_gate, macs, length=length)
                    for s in (True, False)]
    return engines


def ort_session(path, single):
    """An onnxruntime CPU session; one intra-op and one inter-op thread when ``single``."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    if single:
        so.intra_op_num_threads = 1
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(path, sess_options=so, providers=["CPUExecutionProvider"])


def ort_engines(path, macs, length):
    """onnxruntime on the graph at ``path`` (which generates ``length`` frames)."""
    engines = []
    for single in (True, False):
        sess = ort_session(path, single)
        names = [i.name for i in sess.get_inputs()]
        if len(names) != 2:
            raise ValueError(f"{path}: expected an ONNX graph with 2 inputs (past, target), got {names}")

        def setup(b, sess=sess, names=names):
            feeds = {names[0]: b["past"], names[1]: b["target"]}
            return lambda: sess.run(None, feeds)

        engines.append(Engine("onnxruntime", single, setup, macs, length=length))
    return engines


def torch_engines(model, macs):
    """The torch QTG, eager under ``torch.inference_mode()``, at its own length."""
    import torch

    def setup(b):
        past, target = torch.from_numpy(b["past"]), torch.from_numpy(b["target"])

        def call():
            with torch.inference_mode():
                return model(past, target)
        return call

    return [Engine("torch", s, setup, macs, torch=True, length=model.transition) for s in (True, False)]


def baseline_engines(length):
    """The baselines of :data:`qtg_export.methods.BASELINES` (world-space context,
    like ``generate_transition``) at ``length`` frames, one thread."""
    engines = []
    for name, fn in methods.BASELINES.items():
        fn = methods.with_length(fn, length, qtg_runtime.baselines.LENGTH)

        def setup(b, fn=fn):
            args = (b["past_root"], b["past_rot"], b["target_root"], b["target_rot"])
            return lambda: fn(*args)

        engines.append(Engine(name, True, setup, length=length))
    return engines


def engines_agree(engines, feed, length):
    """Largest absolute differences of the model-space transitions of the model engines
    at ``length`` frames against the first one (root translation in cm, quaternions),
    on the same inputs: a check that every row runs the same model.
    ``generate_transition`` (world space) is left out. Returns ``{"a - b": float}``."""
    outs = {}
    for e in engines:
        if e.macs is None or e.name.startswith("numpy generate") or e.name in outs or e.length != length:
            continue
        with timing.threads(e.single, torch_too=e.torch):
            y = e.setup(feed)()
        y = y[0] if isinstance(y, (list, tuple)) else y
        outs[e.name] = np.asarray(y.numpy() if hasattr(y, "numpy") else y, np.float64)
    names = list(outs)
    return {f"{names[0]} - {n}": float(np.abs(outs[names[0]] - outs[n]).max()) for n in names[1:]}


# --- models ----------------------------------------------------------------------

def random_npz(path, ds=None, seed=0, **sizes):
    """Write a randomly initialised QTG (default sizes, or ``sizes``) as a NumPy weight
    file at ``path``, on the skeleton of the sample clips (or of dataset ``ds``), for
    timing where the sizes matter, not the weights. The decoder's last layer gets
    random weights too (a trained one is not zero). The metadata is the exporter's
    (:func:`qtg_export.exporter.weights_and_meta` of an untrained checkpoint)."""
    import torch

    from . import dataset, ops
    from .model import QTG

    ds = sample_dataset() if ds is None else ds
    cfg, _ = ops.qtg_config(pose_size=3 + 4 * len(ds.joint_names), path=None, **sizes)
    torch.manual_seed(seed)
    model = QTG(**cfg, root_mean=ds.root_mean, root_std=ds.root_std).eval()
    with torch.no_grad():
        torch.nn.init.normal_(model.decoder[-1].weight, std=0.01)
    ckpt = dict(kind="qtg", model_config=model.config, model=model.state_dict(),
                stats=dict(root_mean=ds.root_mean, root_std=ds.root_std),
                skeleton=dict(names=list(ds.joint_names), parents=list(ds.parents), offsets=ds.offsets),
                fps=float(ds.fps), license=dataset.LICENSE, attribution=dataset.ATTRIBUTION)
    weights, meta = exporter.weights_and_meta(ckpt)
    meta["training"] = dict(note="random initialisation, for timing only")
    runtime_model.save(path, weights, meta)
    return path


def macs_at(config, length):
    """MACs per transition of a QTG of ``config`` generating ``length`` frames
    (``qtg ops``: forward hooks, one forward at batch 1)."""
    from . import ops
    from .model import QTG

    return ops.macs_per_transition(QTG(**dict(config, transition=length)).eval())[0]


# --- measuring -------------------------------------------------------------------

def measure(engines, inputs, batches, rounds, max_seconds, progress=None, settle_seconds=timing.SETTLE_SECONDS,
            passes=timing.PASSES):
    """One row per engine and batch: a dict with the timing figures (µs).
    ``progress(text)``, when given, is called after each timed block.

    At each batch size the engines are timed in ``passes`` interleaved blocks of
    ``rounds / passes`` calls (:func:`qtg_export.timing.interleave`); a row's median is
    over all its blocks' calls, and ``pass_medians_us`` keeps each block's median (how
    far the machine's speed swung while it ran)."""
    rows = []
    for b in batches:
        feed = inputs.batch(b)
        jobs = [timing.Job(e.label, functools.partial(e.setup, feed), e.single, e.torch) for e in engines]
        tick = (lambda text, b=b: progress(f"batch {b}, {text}")) if progress else None
        blocks = timing.interleave(jobs, rounds, max_seconds, passes, settle_seconds, progress=tick)
        rows += [_row(e, b, t) for e, t in zip(engines, blocks)]
    for r in rows:
        ort = [o for o in rows if o["engine"] == "onnxruntime" and o["batch"] == r["batch"]
               and o["threads"] == r["threads"] and o["length"] == r["length"]]
        r["vs_onnxruntime"] = r["median_us"] / ort[0]["median_us"] if ort else None
    return rows


def _row(engine, batch, blocks):
    """The table row of ``engine`` at ``batch`` from its blocks' per-call times (µs)."""
    t = np.concatenate(blocks)
    med = float(np.median(t))
    pass_medians = [float(np.median(x)) for x in blocks]
    macs = engine.macs
    return dict(engine=engine.name, threads=engine.threads, batch=batch, length=engine.length, rounds=len(t),
                passes=len(pass_medians), median_us=med, p99_us=float(np.percentile(t, 99)), mean_us=float(t.mean()),
                pass_medians_us=pass_medians, pass_range=_range(pass_medians),
                per_transition_us=med / batch, transitions_per_s=batch / med * 1e6, macs_per_transition=macs,
                gflops=(2.0 * macs * batch / (med * 1e3)) if macs else None, budget_ratio=med / batch / BUDGET_US)


# --- the table -------------------------------------------------------------------

COLUMNS = [  # (header, key, format)
    ("engine", "engine", "{:16s}"), ("threads", "threads", "{:>7s}"), ("batch", "batch", "{:>5d}"),
    ("frames", "length", "{:>6d}"), ("rounds", "rounds", "{:>6d}"), ("median µs", "median_us", "{:>10.1f}"),
    ("passes µs", "pass_range", "{}"), ("p99 µs", "p99_us", "{:>10.1f}"),
    ("µs/trans", "per_transition_us", "{:>9.2f}"), ("trans/s", "transitions_per_s", "{:>10,.0f}"),
    ("MACs/trans", "macs_per_transition", "{:>11,d}"), ("GFLOP/s", "gflops", "{:>7.2f}"),
    ("×budget", "budget_ratio", "{:>7.3f}"), ("×ORT", "vs_onnxruntime", "{:>5.2f}"),
]


def _range(values):
    """``"lo-hi"`` of the values, to 3 significant digits (or one value)."""
    v = sorted(values)
    lo, hi = (f"{x:,.3g}" if x < 1000 else f"{x:,.0f}" for x in (v[0], v[-1]))
    return lo if lo == hi else f"{lo}-{hi}"


def format_table(rows):
    """The rows as a Markdown table."""
    head = "| " + " | ".join(h for h, _, _ in COLUMNS) + " |"
    sep = "|" + "|".join("---" if i < 2 else "---:" for i in range(len(COLUMNS))) + "|"
    lines = [head, sep]
    for r in rows:
        cells = []
        for _, key, fmt in COLUMNS:
            v = r.get(key)
            cells.append("-" if v is None else fmt.format(v).strip())
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# --- the command -----------------------------------------------------------------

def parse_positive_ints(text, option, example, most=None):
    """``"1,64, 256"`` -> ``[1, 64, 256]``; a ValueError naming ``option`` otherwise, or
    when a value is above ``most``."""
    try:
        values = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        values = []
    if not values or min(values) < 1:
        raise ValueError(f"{option}: expected comma-separated positive integers like {example}, got {text!r}")
    if most is not None and max(values) > most:
        raise ValueError(f"{option}: {max(values)} is more than {most}, the largest allowed")
    return values


def parse_batches(text):
    return parse_positive_ints(text, "--batch", "1,64,256", MAX_BATCH)


def parse_lengths(text):
    return parse_positive_ints(text, "--lengths", "10,30,60")


def add_bench_arguments(p):
    p.add_argument("--model", help="exported NumPy model .npz (default: the shipped qtg_runtime/models/qtg.npz)")
    p.add_argument("--onnx", help="ONNX graph of the same model (default: MODEL with .onnx)")
    p.add_argument("--data", help="dataset cache for the input windows, or 'sample' (default: cache/bandai.npz, else the sample clips)")
    p.add_argument("--batch", default="1,64,256", help="batch sizes, comma-separated (default 1,64,256)")
    p.add_argument("--lengths", default=None,
                   help="transition lengths in frames, comma-separated, for the NumPy engines and the baselines "
                        "(default: the model's own, 30); onnxruntime and torch run the model's own length only")
    p.add_argument("--rounds", type=int, default=1000, help="timed calls per row, at most (default 1000: enough for a batch-1 row to span the "
                        "machine's moment-to-moment swings, see benchmarks/README.md)")
    p.add_argument("--max-time", dest="max_time", type=float, default=1.0,
                   help="seconds per row after which timing stops (with at least 10 calls; default 1)")
    p.add_argument("--passes", type=int, default=timing.PASSES,
                   help=f"time the engines in this many interleaved passes, taking turns (default {timing.PASSES}); "
                        "each row's median is over all its passes")
    p.add_argument("--engines", help="comma-separated subset: numpy,onnxruntime,torch,baselines (default all)")
    p.add_argument("--json", help="also write the rows and the machine description to this JSON file (never an input)")


def _wanted_engines(text):
    wanted = set((text or ",".join(ENGINE_KINDS)).split(","))
    unknown = wanted - set(ENGINE_KINDS)
    if unknown:
        raise ValueError(f"--engines: unknown {sorted(unknown)}; use {', '.join(ENGINE_KINDS)}")
    return wanted


def run_bench(a):
    from .paths import check_outputs

    batches = parse_batches(a.batch)
    if a.rounds < 1:
        raise ValueError(f"--rounds must be at least 1, got {a.rounds}")
    if a.passes < 1:
        raise ValueError(f"--passes must be at least 1, got {a.passes}")
    if not (math.isfinite(a.max_time) and a.max_time >= 0):
        raise ValueError(f"--max-time must be a number of seconds >= 0, got {a.max_time:g}")
    passes = min(a.passes, a.rounds)  # at least one call per pass
    wanted = _wanted_engines(a.engines)
    if a.model and not os.path.exists(a.model):
        raise ValueError(f"--model: no file {a.model}")
    npz = a.model or runtime_model.default_path()
    if a.json:  # an existing file is replaced (a new timing run), an input never
        data = DEFAULT_CACHE if a.data is None else None if a.data == "sample" else a.data
        check_outputs([("--json", a.json)], [("--model", npz), ("--onnx", _onnx_path(a, npz)), ("--data", data)],
                      force=True)
    model = qtg_runtime.load_model(npz)
    T = model.transition_length
    lengths = parse_lengths(a.lengths) if a.lengths else [T]
    check_lengths(model, lengths)
    with tempfile.TemporaryDirectory() as tmp:
        return _bench(a, npz, model, lengths, batches, passes, wanted, tmp)


def _onnx_path(a, npz):
    """The ONNX graph ``qtg bench`` times: ``--onnx``, else the one beside the weight file ``npz``."""
    return a.onnx or os.path.splitext(npz)[0] + ".onnx"


def _bench(a, npz, model, lengths, batches, passes, wanted, tmp):
    """``qtg bench`` after the arguments are checked; ``tmp``: a temporary folder."""
    T = model.transition_length
    notes = []

    def shown(path):
        return "-" if not path else ("temporary file" if path.startswith(tmp) else os.path.relpath(path))

    model_t = exporter.torch_from_npz(npz)
    torch_source = f"rebuilt from {shown(npz)}"
    config = model_t.config
    macs = {n: macs_at(config, n) for n in set(lengths) | {T}}
    inputs = load_inputs(max(batches), a.data)
    D = inputs.past.shape[-1]
    if D != config["pose_size"]:
        raise ValueError(f"the input windows have pose size {D}, the model {config['pose_size']}")

    onnx_path = None
    if "onnxruntime" in wanted:
        onnx_path = _onnx_path(a, npz)
        if not os.path.exists(onnx_path):
            if a.onnx:
                raise ValueError(f"--onnx: no file {a.onnx}")
            notes.append(f"onnx: no {shown(onnx_path)}; exported the torch model ({torch_source}) to a temporary file")
            onnx_path = exporter.export_onnx(model_t, os.path.join(tmp, "qtg.onnx"))
    engines = []
    for n in lengths:
        if "numpy" in wanted:
            engines += numpy_engines(model, macs[n], n)
        if "onnxruntime" in wanted and n == T:
            engines += ort_engines(onnx_path, macs[T], T)
        if "torch" in wanted and n == T:
            engines += torch_engines(model_t, macs[T])
        if "baselines" in wanted:
            engines += baseline_engines(n)
    if T not in lengths and wanted & {"onnxruntime", "torch"}:
        notes.append(f"onnxruntime and torch rows skipped: they run the model's {T} frames only, not in --lengths")

    agreement = engines_agree(engines, inputs.batch(min(8, len(inputs.past))), T)
    info = timing.blas_info()
    sgemm = timing.sgemm_gflops()
    floor_us = 2.0 * macs[T] / (sgemm * 1e3)
    call_us = timing.ufunc_call_us()
    print(f"qtg bench: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}, Python {platform.python_version()}, numpy {np.__version__}")
    for line in timing.describe_blas(info):
        print(f"  {line}")
    env = {k: os.environ[k] for k in sorted(os.environ) if k.startswith(("OPENBLAS", "OMP_", "MKL_"))}
    if env:
        print("  environment: " + ", ".join(f"{k}={v}" for k, v in env.items()))
    print(f"model: pose {config['pose_size']}, latent {config['latent']}, hidden {config['hidden']}, gru {config['gru']}, "
          f"base {config['base']}, {T} frames; {macs[T]:,d} MACs per transition (qtg ops); numpy {shown(npz)}, "
          f"onnx {shown(onnx_path)}, torch {torch_source}")
    print(f"inputs: {inputs.source}")
    print(f"single-thread sgemm (numpy, 512^3 float32): {sgemm:.1f} GFLOP/s -> arithmetic floor "
          f"{floor_us:.1f} µs per transition")
    print(f"one small NumPy call (np.add on 64 float32, out=): {call_us:.2f} µs (the batch-1 runtime makes about 300 a transition)")
    if agreement:
        print("same outputs: " + ", ".join(f"max |{k}| = {v:.1e}" for k, v in agreement.items()))
    for n in notes:
        print(f"note: {n}")
    print(f"timing {len(engines)} engines x {len(batches)} batches ({a.rounds} rounds at most, {a.max_time:g} s per row, "
          f"in {passes} interleaved passes)...", file=sys.stderr)
    from tqdm import tqdm

    with tqdm(total=len(batches) * passes * len(engines), unit="block", file=sys.stderr, leave=False,
              disable=None) as bar:
        def tick(text):
            bar.set_postfix_str(text, refresh=False)
            bar.update()

        rows = measure(engines, inputs, batches, a.rounds, a.max_time, progress=tick, passes=passes)
    print()
    print(format_table(rows))
    print(f"\n×budget: median µs per transition / {BUDGET_US:g} µs (the paper's budget for 30 frames); ×ORT: median per "
          f"call / onnxruntime's at the same batch, length and threading; GFLOP/s: 2 x MACs x batch / median.")
    if a.json:
        doc = dict(version=JSON_VERSION, command=" ".join(["qtg"] + sys.argv[1:]) if sys.argv else "qtg bench",
                   time=time.strftime("%Y-%m-%dT%H:%M:%S%z"), machine=dict(
                       processor=platform.processor(), machine=platform.machine(), cpus=os.cpu_count(),
                       load_average=os.getloadavg(), python=platform.python_version(), numpy=np.__version__,
                       threadpool_info=info, environment=env),
                   model=dict(config=config, macs_per_transition=macs[T], npz=shown(npz), onnx=shown(onnx_path),
                              torch=torch_source),
                   lengths=lengths, inputs=inputs.source, max_differences=agreement, sgemm_gflops_1thread=sgemm,
                   floor_us_per_transition=floor_us, ufunc_call_us=call_us, passes=passes,
                   budget_us=BUDGET_US, notes=notes, rows=rows)
        files.atomic_write_bytes(a.json, (json.dumps(doc, indent=1, default=_jsonable) + "\n").encode())
        print(f"wrote {a.json}")
    return 0


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x)}")
