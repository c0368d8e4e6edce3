"""The timing core shared by ``qtg bench``, ``qtg demo`` and ``benchmarks/``.

How a call is timed here, and why:

- threads: :func:`threads` runs a body on one thread (threadpoolctl limits every BLAS
  and OpenMP pool of the process to 1, and torch's intra-op pool when asked) or with
  the default threading;
- pause: :func:`settle` waits *busily* before a block, so the worker threads of the
  previous engine (torch's OpenMP pool, onnxruntime's), which spin for a while after
  their last call, are idle, while this core stays awake (an idle core of this virtual
  machine runs slow for a while after it wakes);
- warm-up and timed calls: :func:`time_calls` warms up, then times call by call with
  ``time.perf_counter_ns``; :func:`block_median_us` times one block without warm-up;
- interleaved passes: :func:`interleave` times several jobs in blocks, taking turns
  in a rotated order each pass, so that every job sees the same mix of the machine's
  slow and fast minutes.

The measurements behind the constants are in ``benchmarks/README.md``.
Imports numpy and the standard library; threadpoolctl and torch inside functions.
"""

import contextlib
import dataclasses
import os
import time

import numpy as np

SETTLE_SECONDS = 0.3   # busy pause before each block: the previous engine's spinning thread pools go idle
WARMUP_SECONDS = 0.2   # warm-up of each block: a core runs slow for a while after a pause
PASSES = 5             # interleaved passes over the jobs (see interleave)

_TORCH_DEFAULT_THREADS = None


# --- threads -------------------------------------------------------------------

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
            stack.enter_context(_threadpoolctl().threadpool_limits(limits=1))
        if torch is not None:
            before = torch.get_num_threads()
            torch.set_num_threads(1 if single else _TORCH_DEFAULT_THREADS)
            stack.callback(torch.set_num_threads, before)
        yield


def _threadpoolctl():
    """The threadpoolctl module, or a ValueError saying how to install it."""
    try:
        import threadpoolctl
    except ImportError:
        raise ValueError("timing on one thread needs threadpoolctl: pip install 'qtg[bench]'") from None
    return threadpoolctl


def blas_info():
    """What numpy's (and the process's) thread pools are: threadpoolctl's report,
    a list of dicts."""
    return _threadpoolctl().threadpool_info()


def describe_blas(info):
    """One line of text per thread pool of :func:`blas_info`."""
    rows = []
    for lib in info:
        extra = ", ".join(f"{k} {lib[k]}" for k in ("architecture", "threading_layer") if lib.get(k))
        rows.append(f"{lib['user_api']}: {lib['internal_api']} {lib.get('version') or ''} "
                    f"({os.path.basename(lib['filepath'])}), {lib['num_threads']} threads"
                    + (f", {extra}" if extra else ""))
    return rows


# --- one block -----------------------------------------------------------------

def settle(seconds):
    """Wait ``seconds`` busily, on this thread.

    Not ``time.sleep``: a core of this virtual machine that has idled for a few tenths
    of a second runs slower for a while after it wakes, while a game calls the runtime
    on a core that is busy."""
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        pass


def warm_up(fn, seconds, min_calls=3, max_calls=1000):
    """Call ``fn()`` for about ``seconds``: at least ``min_calls`` and at most
    ``max_calls`` times (None: no limit)."""
    t_end = time.perf_counter() + seconds
    calls = 0
    while (max_calls is None or calls < max_calls) and (calls < min_calls or time.perf_counter() < t_end):
        fn()
        calls += 1


def time_calls(fn, rounds, max_seconds=1.0, warmup_seconds=0.1, min_rounds=10):
    """Per-call times in µs ``(n,)`` of ``fn()``: warm up (at least 3 calls, about
    ``warmup_seconds``), then time up to ``rounds`` calls, stopping early after
    ``max_seconds`` once ``min_rounds`` are in."""
    warm_up(fn, warmup_seconds)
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


def block_median_us(fn, calls):
    """Median µs per call over ``calls`` consecutive calls of ``fn()`` (no warm-up)."""
    clock = time.perf_counter_ns
    t = np.empty(calls)
    for i in range(calls):
        t0 = clock()
        fn()
        t[i] = clock() - t0
    return float(np.median(t)) / 1e3


# --- interleaved passes ----------------------------------------------------------

@dataclasses.dataclass
class Job:
    """One thing to time: ``setup()`` (outside the timed region, once) returns the
    zero-argument function to time; ``single`` / ``torch``: its thread setting
    (see :func:`threads`)."""

    label: str
    setup: object
    single: bool = True
    torch: bool = False


def pass_order(n, k):
    """The order of ``n`` jobs in pass ``k``: rotated by ``k``, reversed on odd passes."""
    order = [(i + k) % n for i in range(n)]
    return order if k % 2 == 0 else order[::-1]


def interleave(jobs, rounds, max_seconds, passes=PASSES, settle_seconds=SETTLE_SECONDS,
               warmup_seconds=WARMUP_SECONDS, progress=None):
    """Time every job in ``passes`` blocks of ``rounds / passes`` calls (at most
    ``max_seconds / passes`` seconds each), the jobs taking turns (:func:`pass_order`).

    Each block runs under the job's thread setting, after a busy pause of
    ``settle_seconds`` and a warm-up of ``warmup_seconds``. ``progress(text)``, when
    given, is called after each block. Returns one list per job, in the order of
    ``jobs``, of its blocks' per-call times in µs (arrays ``(n,)``)."""
    passes = max(1, min(passes, rounds))
    per_pass = -(-rounds // passes)
    fns = [None] * len(jobs)
    times = [[] for _ in jobs]
    for k in range(passes):
        for i in pass_order(len(jobs), k):
            job = jobs[i]
            with threads(job.single, torch_too=job.torch):
                if fns[i] is None:
                    fns[i] = job.setup()
                settle(settle_seconds)
                times[i].append(time_calls(fns[i], per_pass, max_seconds / passes, warmup_seconds=warmup_seconds))
            if progress:
                progress(f"pass {k + 1}/{passes}: {job.label}")
    return times


# --- the machine -----------------------------------------------------------------

def sgemm_gflops(n=512, seconds=0.5):
    """This machine's single-thread float32 matrix-product rate in GFLOP/s (numpy
    ``A @ B`` of ``n x n``, BLAS limited to 1 thread; median)."""
    rng = np.random.default_rng(0)
    a, b = (rng.standard_normal((n, n)).astype(np.float32) for _ in range(2))
    out = np.empty_like(a)
    with threads(True):
        t = time_calls(lambda: np.matmul(a, b, out=out), rounds=1000, max_seconds=seconds, min_rounds=5)
    return 2.0 * n ** 3 / (np.median(t) * 1e3)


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
