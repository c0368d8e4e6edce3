"""``qtg bench``: every engine side by side, in one run, on the same model and inputs.

    qtg bench [--model MODEL.npz] [--batch 1,64,256] [--json OUT.json] [--rounds N]

Engines (each at every batch size):

- ``numpy run``: the NumPy runtime, ``model.run(past, target)`` in model space;
- ``numpy generate``: ``model.generate_transition(...)`` in world space, with the
  conversions to and from model space;
- ``onnxruntime``: the exported ONNX graph of the same model;
- ``torch``: the PyTorch model, eager, under ``torch.inference_mode()``;
- ``interpolation`` and ``inertialization``: the classical baselines
  (:mod:`qtg_runtime.baselines`), for scale.

Each model engine runs twice: on one thread (threadpoolctl limits every BLAS and
OpenMP pool to 1, torch gets ``set_num_threads(1)``, onnxruntime a session with one
intra-op and one inter-op thread) and with the engine's default threading.

What is timed is the call alone: sessions are created, models loaded and inputs
prepared (real context windows of the dataset cache, or of the shipped sample
clips) before the timed region. The engines are timed in interleaved passes (see
:func:`measure`); each block starts after a 0.3 s busy pause (the previous engine's
spinning worker threads go idle; see :func:`settle`), is warmed up, then timed call by
call with ``time.perf_counter_ns``; the table gives the median and the 99th percentile
per call, the median per transition and transitions per second, the model's MACs
per transition (``qtg ops``: forward hooks on the torch model) and the achieved
GFLOP/s (``2 * MACs * batch / median``), the median per transition over the
0.33 ms budget, and the time per call over onnxruntime's at the same batch and
threading (below 1: faster than onnxruntime).

Top level imports only numpy, the standard library and ``qtg_runtime``; torch,
onnxruntime and threadpoolctl are imported inside functions.
"""

import contextlib
import dataclasses
import json
import os
import platform
import sys
import tempfile
import time

import numpy as np

from qtg_runtime import bvh, space

BUDGET_US = 330.0  # the paper's 0.33 ms per 30-frame transition
JSON_VERSION = 1
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED_NPZ = os.path.join(REPO, "qtg_runtime", "models", "qtg.npz")
DEFAULT_CACHE = os.path.join(REPO, "cache", "bandai.npz")
SAMPLE_DIR = os.path.join(REPO, "qtg_runtime", "data", "sample")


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


def load_inputs(n, data=None, split="test", stride=10):
    """Up to ``n`` real context windows (see :class:`Inputs`).

    ``data``: a dataset cache (``qtg prepare``); default ``cache/bandai.npz`` when
    present, else (or with ``data="sample"``) the shipped sample clips prepared
    into a temporary cache (a fraction of a second). Windows of ``split`` are used
    when it has any, else of every split."""
    from . import dataset

    if data is None and os.path.exists(DEFAULT_CACHE):
        data = DEFAULT_CACHE
    if data is None or data == "sample":
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "sample.npz")
            dataset.prepare(SAMPLE_DIR, path, dataset.Config(), progress=False)
            ds = dataset.load(path)
            source = "shipped sample clips"
            return _windows(ds, n, split, stride, source)
    if not os.path.exists(data):
        raise ValueError(f"--data: no dataset cache at {data}")
    return _windows(dataset.load(data), n, split, stride, os.path.relpath(data))


def _windows(ds, n, split, stride, source):
    index = ds.window_index(split, stride)
    if len(index) == 0:
        index, split = ds.window_index(None, stride), "all"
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


# --- threads -------------------------------------------------------------------

_TORCH_DEFAULT_THREADS = None


@contextlib.contextmanager
def threads(single, torch_too=False):
    """Run the body on one thread (``single``) or with the default threading.

    One thread: threadpoolctl limits every BLAS and OpenMP pool of the process to 1
    (how the runtime is meant to run at batch 1), and torch's intra-op pool too when
    ``torch_too``. Default: nothing is limited and torch keeps its start-up count."""
    global _TORCH_DEFAULT_THREADS
    torch = None
    if torch_too:
        import torch
        if _TORCH_DEFAULT_THREADS is None:
            _TORCH_DEFAULT_THREADS = torch.get_num_threads()
    with contextlib.ExitStack() as stack:
        if single:
            from threadpoolctl import threadpool_limits
            stack.enter_context(threadpool_limits(limits=1))
        if torch is not None:
            before = torch.get_num_threads()
            torch.set_num_threads(1 if single else _TORCH_DEFAULT_THREADS)
            stack.callback(torch.set_num_threads, before)
        yield


def blas_info():
    """What numpy's (and the process's) thread pools are: threadpoolctl's report."""
    from threadpoolctl import threadpool_info

    return threadpool_info()


def describe_blas(info):
    rows = []
    for lib in info:
        extra = ", ".join(f"{k} {lib[k]}" for k in ("architecture", "threading_layer") if lib.get(k))
        rows.append(f"{lib['user_api']}: {lib['internal_api']} {lib.get('version') or ''} "
                    f"({os.path.basename(lib['filepath'])}), {lib['num_threads']} threads"
                    + (f", {extra}" if extra else ""))
    return rows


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

    @property
    def threads(self):
        return "1" if self.single else "default"


def numpy_engines(model, macs):
    """``model.run`` and ``model.generate_transition`` of the NumPy runtime."""

    def run(b):
        past, target = b["past"], b["target"]
        return lambda: model.run(past, target)

    def generate(b):
        args = (b["past_root"], b["past_rot"], b["target_root"], b["target_rot"])
        return lambda: model.generate_transition(*args)

    return [Engine("numpy run", s, run, macs) for s in (True, False)] + \
           [Engine("numpy generate", s, generate, macs) for s in (True, False)]


def ort_session(path, single):
    """An onnxruntime CPU session; one intra-op and one inter-op thread when ``single``."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    if single:
        so.intra_op_num_threads = 1
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(path, sess_options=so, providers=["CPUExecutionProvider"])


def ort_engines(path, macs):
    engines = []
    for single in (True, False):
        sess = ort_session(path, single)
        names = [i.name for i in sess.get_inputs()]
        if len(names) != 2:
            raise ValueError(f"{path}: expected an ONNX graph with 2 inputs (past, target), got {names}")

        def setup(b, sess=sess, names=names):
            feeds = {names[0]: b["past"], names[1]: b["target"]}
            return lambda: sess.run(None, feeds)

        engines.append(Engine("onnxruntime", single, setup, macs))
    return engines


def torch_engines(model, macs):
    import torch

    def setup(b):
        past, target = torch.from_numpy(b["past"]), torch.from_numpy(b["target"])

        def call():
            with torch.inference_mode():
                return model(past, target)
        return call

    return [Engine("torch", s, setup, macs, torch=True) for s in (True, False)]


def baseline_engines():
    """Interpolation and inertialization of :mod:`qtg_runtime.baselines` (world-space
    context, like ``generate_transition``), one thread; empty when that module is not there."""
    try:
        from qtg_runtime import baselines
    except ImportError:
        return []
    engines = []
    for name in ("interpolation", "inertialization"):
        fn = getattr(baselines, name, None)
        if fn is None:
            continue

        def setup(b, fn=fn):
            args = (b["past_root"], b["past_rot"], b["target_root"], b["target_rot"])
            return lambda: fn(*args)

        engines.append(Engine(name, True, setup))
    return engines


# --- models ----------------------------------------------------------------------

def torch_from_npz(path):
    """The torch QTG holding the weights of a NumPy weight file (its arrays are named
    after the QTG's ``state_dict``), in eval mode."""
    import inspect

    import torch

    from qtg_runtime import model as runtime_model

    from .model import QTG

    weights, meta = runtime_model.read(path)
    cfg = meta["model_config"]
    params = set(inspect.signature(QTG).parameters)
    norm = meta["normalisation"]
    model = QTG(**{k: v for k, v in cfg.items() if k in params},
                root_mean=np.array(norm["root_mean"]), root_std=np.array(norm["root_std"]))
    res = model.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in weights.items()}, strict=False)
    params = {k for k, _ in model.named_parameters()}
    missing = [k for k in res.missing_keys if k in params]  # buffers made from the config may be absent
    if res.unexpected_keys or missing:
        raise ValueError(f"{path}: weights do not fit the torch QTG (unexpected {res.unexpected_keys}, missing {missing})")
    return model.eval()


def random_npz(path, ds=None, seed=0, **sizes):
    """Write a randomly initialised QTG (default sizes, or ``sizes``) as a NumPy weight
    file at ``path``, on the skeleton of the sample clips (or of dataset ``ds``), for
    timing where no trained model exists: time depends on the sizes, not the weights.
    The decoder's last layer gets random weights too (a trained one is not zero)."""
    import torch

    from qtg_runtime import model as runtime_model

    from . import dataset, ops
    from .model import QTG

    if ds is None:
        with tempfile.TemporaryDirectory() as tmp:
            cache = os.path.join(tmp, "sample.npz")
            dataset.prepare(SAMPLE_DIR, cache, dataset.Config(), progress=False)
            ds = dataset.load(cache)
    cfg, _ = ops.qtg_config(pose_size=3 + 4 * len(ds.joint_names), path=None, **sizes)
    torch.manual_seed(seed)
    model = QTG(**cfg, root_mean=ds.root_mean, root_std=ds.root_std).eval()
    with torch.no_grad():
        torch.nn.init.normal_(model.decoder[-1].weight, std=0.01)
    names = runtime_model.weight_shapes(model.config)
    weights = {k: v.detach().numpy() for k, v in model.state_dict().items() if k in names}
    meta = dict(kind="qtg", feedback="latent", model_config=model.config, transition_length=model.transition,
                skeleton=dict(names=list(ds.joint_names), parents=[int(p) for p in ds.parents],
                              offsets=np.asarray(ds.offsets, float).tolist()),
                normalisation=dict(root_mean=[float(x) for x in ds.root_mean], root_std=[float(x) for x in ds.root_std]),
                fps=float(ds.fps), license=dataset.LICENSE, note="random initialisation, for timing only")
    runtime_model.save(path, weights, meta)
    return path


def torch_model(npz_path, checkpoint=None):
    """``(model, how it was obtained)``: the torch QTG for the weights of ``npz_path``
    (rebuilt from the file), else of ``checkpoint`` (a ``.pt``), else a random-init QTG
    of the default sizes."""
    from .model import QTG

    if npz_path and os.path.exists(npz_path):
        return torch_from_npz(npz_path), f"rebuilt from {os.path.relpath(npz_path)}"
    if checkpoint:
        from .train import load_checkpoint, model_from_checkpoint
        return model_from_checkpoint(load_checkpoint(checkpoint)), f"checkpoint {os.path.relpath(checkpoint)}"
    from . import ops
    import torch
    cfg, source = ops.qtg_config(path=None)
    torch.manual_seed(0)
    return QTG(**cfg).eval(), f"random init, sizes from {source}"


def export_onnx(model, path):
    """Export a torch QTG to ONNX (dynamic batch) at ``path``: the exporter's
    ``export_onnx`` (the graph ``qtg export`` ships) when there is one."""
    try:
        from .exporter import export_onnx as shipped_export
    except ImportError:
        shipped_export = None
    if shipped_export is not None:
        return shipped_export(model, path)
    import warnings

    import torch

    from . import ops

    past, target = ops.context(model.config["pose_size"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (past, target), path, input_names=["past", "target"], output_names=["transition"],
                          dynamic_axes={n: {0: "batch"} for n in ("past", "target", "transition")}, dynamo=False)
    return path


def load_runtime(npz_path):
    """The NumPy runtime model of ``npz_path`` (``qtg_runtime.load_model``)."""
    import qtg_runtime

    load = getattr(qtg_runtime, "load_model", None)
    if load is None:
        from qtg_runtime.model import load_model as load
    return load(npz_path)


def engines_agree(engines, feed):
    """Largest absolute differences of the model-space transitions of the model engines
    against the first one (root translation in cm, quaternions), on the same inputs: a
    check that every row runs the same model. ``generate_transition`` (world space) is
    left out. Returns ``{"a - b": float}``."""
    outs = {}
    for e in engines:
        if e.macs is None or e.name == "numpy generate" or e.name in outs:
            continue
        with threads(e.single, torch_too=e.torch):
            y = e.setup(feed)()
        y = y[0] if isinstance(y, (list, tuple)) else y
        outs[e.name] = np.asarray(y.numpy() if hasattr(y, "numpy") else y, np.float64)
    names = list(outs)
    return {f"{names[0]} - {n}": float(np.abs(outs[names[0]] - outs[n]).max()) for n in names[1:]}


# --- timing ----------------------------------------------------------------------

def time_calls(fn, rounds, max_seconds=1.0, warmup_seconds=0.1, min_rounds=10):
    """Per-call times in µs ``(n,)`` of ``fn()``: warm up (at least 3 calls, about
    ``warmup_seconds``), then time up to ``rounds`` calls, stopping early after
    ``max_seconds`` once ``min_rounds`` are in."""
    t_end = time.perf_counter() + warmup_seconds
    for i in range(1000):
        fn()
        if i >= 2 and time.perf_counter() > t_end:
            break
    times = []
    t_end = time.perf_counter() + max_seconds
    clock = time.perf_counter_ns
    while len(times) < rounds:
        t0 = clock()
        fn()
        times.append(clock() - t0)
        if len(times) >= min_rounds and time.perf_counter() > t_end:
            break
    return np.array(times, dtype=np.float64) / 1e3


def sgemm_gflops(n=512, seconds=0.5):
    """This machine's single-thread float32 matrix-product rate in GFLOP/s (numpy
    ``A @ B`` of ``n x n``, BLAS limited to 1 thread with threadpoolctl; median)."""
    rng = np.random.default_rng(0)
    a, b = (rng.standard_normal((n, n)).astype(np.float32) for _ in range(2))
    out = np.empty_like(a)
    with threads(True):
        t = time_calls(lambda: np.matmul(a, b, out=out), rounds=1000, max_seconds=seconds, min_rounds=5)
    return 2.0 * n ** 3 / (np.median(t) * 1e3)


SETTLE_SECONDS = 0.3  # pause before each block: the previous engine's spinning thread pools go idle
WARMUP_SECONDS = 0.2  # each block: a core here runs slow for ~0.1-0.2 s after a pause (benchmarks/swing.py --pauses)
PASSES = 5  # interleaved passes over the engines at each batch size (see measure)


def settle(seconds):
    """Wait ``seconds`` busily, on this thread.

    Not ``time.sleep``: on this virtual machine a core that has idled for a few tenths
    of a second runs slower for a while after it wakes (``model.run`` at batch 1, 16
    blocks of 200 calls each after a 0.3 s wait and a 0.05 s warm-up: block medians
    160 to 322 µs, median 166 to 214, after a sleep; 157 to 172, median 161 to 162,
    after a busy wait), while a game calls the runtime on a core that is busy."""
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        pass


def ufunc_call_us(n=64, calls=2000, repeats=7):
    """This machine's cost of one small NumPy call in µs: ``np.add`` on ``n`` float32
    with ``out=``, the kind of call the runtime's loop makes 8 times a step (best of
    ``repeats`` batches of ``calls`` calls). Batch-1 latency follows it."""
    a, out = np.ones(n, np.float32), np.empty(n, np.float32)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            np.add(a, a, out)
        best = min(best, time.perf_counter() - t0)
    return best / calls * 1e6


def measure(engines, inputs, batches, rounds, max_seconds, progress=None, settle_seconds=SETTLE_SECONDS, passes=PASSES):
    """One row per engine and batch: a dict with the timing figures (µs).
    ``progress(text)``, when given, is called after each timed block.

    Interleaved: at each batch size every engine is timed in ``passes`` blocks of
    ``rounds / passes`` calls (``max_seconds / passes`` seconds), the engines taking
    turns, in a rotated order each pass; a row's median is over all its blocks' calls.
    This machine's speed swings by up to 2x over minutes, so engines timed one after
    the other can land in different phases of it; taking turns gives each engine the
    same mix, and the per-pass medians (``pass_medians_us``) show the swing.

    Each block starts after a pause of ``settle_seconds`` (busy: see :func:`settle`),
    so that the worker threads of the previous engine (torch's OpenMP pool,
    onnxruntime's), which spin for a while after their last call, are idle on this
    2-core machine. (Without it the first row, right after the engines' cross-check,
    ran 1.3 to 1.8 times slower than the next row, the same call, in 3 of 6 runs;
    with it, in 2 of 14, no more often than between any two rows here.)"""
    passes = max(1, min(passes, rounds))
    per_pass = -(-rounds // passes)
    rows = []
    for b in batches:
        feed = inputs.batch(b)
        fns, times = {}, {id(e): [] for e in engines}
        for k in range(passes):
            order = engines[k % len(engines):] + engines[:k % len(engines)]
            for e in (order if k % 2 == 0 else order[::-1]):
                with threads(e.single, torch_too=e.torch):
                    if id(e) not in fns:
                        fns[id(e)] = e.setup(feed)
                    settle(settle_seconds)
                    times[id(e)].append(time_calls(fns[id(e)], per_pass, max_seconds / passes,
                                                   warmup_seconds=WARMUP_SECONDS))
                if progress:
                    progress(f"batch {b}, pass {k + 1}/{passes}: {e.name} ({e.threads})")
        for e in engines:
            t = np.concatenate(times[id(e)])
            med = float(np.median(t))
            pass_medians = [float(np.median(x)) for x in times[id(e)]]
            row = dict(engine=e.name, threads=e.threads, batch=b, rounds=len(t), passes=len(pass_medians),
                       median_us=med, p99_us=float(np.percentile(t, 99)), mean_us=float(t.mean()),
                       pass_medians_us=pass_medians, pass_range=_range(pass_medians),
                       per_transition_us=med / b, transitions_per_s=b / med * 1e6,
                       macs_per_transition=e.macs,
                       gflops=(2.0 * e.macs * b / (med * 1e3)) if e.macs else None,
                       budget_ratio=med / b / BUDGET_US)
            rows.append(row)
    for r in rows:
        ort = [o for o in rows if o["engine"] == "onnxruntime" and o["batch"] == r["batch"]
               and o["threads"] == r["threads"]]
        r["vs_onnxruntime"] = r["median_us"] / ort[0]["median_us"] if ort else None
    return rows


# --- the table -------------------------------------------------------------------

COLUMNS = [  # (header, key, format)
    ("engine", "engine", "{:16s}"), ("threads", "threads", "{:>7s}"), ("batch", "batch", "{:>5d}"),
    ("rounds", "rounds", "{:>6d}"), ("median µs", "median_us", "{:>10.1f}"), ("passes µs", "pass_range", "{}"),
    ("p99 µs", "p99_us", "{:>10.1f}"),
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


def parse_batches(text):
    try:
        batches = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--batch: expected comma-separated positive integers like 1,64,256, got {text!r}") from None
    if not batches or min(batches) < 1:
        raise ValueError(f"--batch: expected comma-separated positive integers like 1,64,256, got {text!r}")
    return batches


def add_bench_arguments(p):
    p.add_argument("--model", help="exported NumPy model .npz (default: the shipped qtg_runtime/models/qtg.npz)")
    p.add_argument("--onnx", help="ONNX graph of the same model (default: MODEL with .onnx)")
    p.add_argument("--data", help="dataset cache for the input windows, or 'sample' (default: cache/bandai.npz, else the sample clips)")
    p.add_argument("--batch", default="1,64,256", help="batch sizes, comma-separated (default 1,64,256)")
    p.add_argument("--rounds", type=int, default=1000, help="timed calls per row, at most (default 1000: at batch 1 about 0.2 to 0.4 s, so a row spans the machine's moment-to-moment swings)")
    p.add_argument("--max-time", dest="max_time", type=float, default=1.0,
                   help="seconds per row after which timing stops (with at least 10 calls; default 1)")
    p.add_argument("--passes", type=int, default=PASSES,
                   help=f"time the engines in this many interleaved passes, taking turns (default {PASSES}); "
                        "each row's median is over all its passes")
    p.add_argument("--engines", help="comma-separated subset: numpy,onnxruntime,torch,baselines (default all)")
    p.add_argument("--json", help="also write the rows and the machine description to this JSON file")


def run_bench(a):
    batches = parse_batches(a.batch)
    if a.rounds < 1:
        raise ValueError(f"--rounds must be at least 1, got {a.rounds}")
    if a.passes < 1:
        raise ValueError(f"--passes must be at least 1, got {a.passes}")
    passes = min(a.passes, a.rounds)  # at least one call per pass
    wanted = set((a.engines or "numpy,onnxruntime,torch,baselines").split(","))
    unknown = wanted - {"numpy", "onnxruntime", "torch", "baselines"}
    if unknown:
        raise ValueError(f"--engines: unknown {sorted(unknown)}; use numpy, onnxruntime, torch, baselines")
    notes = []
    tmp = tempfile.TemporaryDirectory()
    npz = a.model or SHIPPED_NPZ
    if a.model and not os.path.exists(a.model):
        raise ValueError(f"--model: no file {a.model}")
    random_weights = not os.path.exists(npz)
    if random_weights:
        npz = random_npz(os.path.join(tmp.name, "random.npz"))
        notes.append(f"no shipped model at {os.path.relpath(SHIPPED_NPZ)}: timing a random-init QTG of the default "
                     f"sizes (time depends on the sizes only)")

    from . import ops

    model_t, torch_source = torch_model(npz)
    if random_weights:
        torch_source = "rebuilt from the same random-init weights"
    macs, _ = ops.macs_per_transition(model_t)
    config = model_t.config
    inputs = load_inputs(max(batches), a.data)
    D = inputs.past.shape[-1]
    if D != config["pose_size"]:
        raise ValueError(f"the input windows have pose size {D}, the model {config['pose_size']}")

    engines = []
    if "numpy" in wanted:
        engines += numpy_engines(load_runtime(npz), macs)
    onnx_path = None
    if "onnxruntime" in wanted:
        onnx_path = a.onnx or os.path.splitext(npz)[0] + ".onnx"
        if not os.path.exists(onnx_path):
            if a.onnx:
                raise ValueError(f"--onnx: no file {a.onnx}")
            onnx_path = export_onnx(model_t, os.path.join(tmp.name, "qtg.onnx"))
            notes.append(f"onnx: no {os.path.relpath(os.path.splitext(npz)[0] + '.onnx') if a.model else 'shipped .onnx'}; "
                         f"exported the torch model ({torch_source}) to a temporary file")
        engines += ort_engines(onnx_path, macs)
    if "torch" in wanted:
        engines += torch_engines(model_t, macs)
    if "baselines" in wanted:
        base = baseline_engines()
        if not base:
            notes.append("baseline rows skipped: qtg_runtime.baselines not available")
        engines += base

    agreement = engines_agree(engines, inputs.batch(min(8, len(inputs.past))))
    info = blas_info()
    sgemm = sgemm_gflops()
    floor_us = 2.0 * macs / (sgemm * 1e3)
    call_us = ufunc_call_us()
    print(f"qtg bench: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}, Python {platform.python_version()}, numpy {np.__version__}")
    for line in describe_blas(info):
        print(f"  {line}")
    env = {k: os.environ[k] for k in sorted(os.environ) if k.startswith(("OPENBLAS", "OMP_", "MKL_"))}
    if env:
        print("  environment: " + ", ".join(f"{k}={v}" for k, v in env.items()))
    def shown(path):
        return "-" if not path else ("temporary file" if path.startswith(tmp.name) else os.path.relpath(path))

    print(f"model: pose {config['pose_size']}, latent {config['latent']}, hidden {config['hidden']}, gru {config['gru']}, "
          f"base {config['base']}; {macs:,d} MACs per transition (qtg ops); numpy {shown(npz)}, onnx {shown(onnx_path)}, "
          f"torch {torch_source}")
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
    tmp.cleanup()
    print()
    print(format_table(rows))
    print(f"\n×budget: median µs per transition / {BUDGET_US:g} µs; ×ORT: median per call / onnxruntime's at the "
          f"same batch and threading; GFLOP/s: 2 x MACs x batch / median.")
    if a.json:
        doc = dict(version=JSON_VERSION, command=" ".join(["qtg"] + sys.argv[1:]) if sys.argv else "qtg bench",
                   time=time.strftime("%Y-%m-%dT%H:%M:%S%z"), machine=dict(
                       processor=platform.processor(), machine=platform.machine(), cpus=os.cpu_count(),
                       load_average=os.getloadavg(), python=platform.python_version(), numpy=np.__version__,
                       threadpool_info=info, environment=env),
                   model=dict(config=config, macs_per_transition=macs, npz=shown(npz), onnx=shown(onnx_path), torch=torch_source),
                   inputs=inputs.source, max_differences=agreement, sgemm_gflops_1thread=sgemm, floor_us_per_transition=floor_us,
                   ufunc_call_us=call_us, passes=passes,
                   budget_us=BUDGET_US, notes=notes, rows=rows)
        bvh.atomic_write_bytes(a.json, (json.dumps(doc, indent=1, default=_jsonable) + "\n").encode())
        print(f"wrote {a.json}")
    return 0


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x)}")
