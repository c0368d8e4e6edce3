"""Where the NumPy runtime's time goes: per stage, per op, NumPy calls per step, and
the arithmetic floor. Prints Markdown tables for benchmarks/README.md.

    .venv/bin/python benchmarks/profile_runtime.py [--model MODEL.npz] [--batch 1,256] [--rounds 300]

Everything runs on one thread (threadpoolctl ``limits=1``), on real context windows
(``cache/bandai.npz`` when present, else the sample clips).

- Stages: manual timing. The runtime's module-level functions (``_to_model_space``,
  ``_run_fast``, ``_recurrence``, ``_to_world``) and the model's ``_context``
  and ``_workspace`` are wrapped with timers for the profiled calls (their own cost: see
  benchmarks/README.md), so every call is split into its stages; the table gives the median over
  the calls of each stage's time, and what is left of its parent.
- Ops: each kind of NumPy call of the fast path timed on its own at the model's
  shapes, with how many of them one transition makes.
- NumPy calls: ``np.<function>`` calls (and ufunc methods such as ``np.add.reduce``)
  counted during one call, ``numpy`` module attributes temporarily replaced by
  counting wrappers; operators such as ``a * b`` and array methods are not seen.
  In all, and inside ``_recurrence``.
- Floor: MACs per transition (``qtg ops``) over the single-thread sgemm rate
  (numpy ``A @ B``, 512 x 512 float32).
"""

import argparse
import collections
import contextlib
import os
import sys
import time

import numpy as np

import qtg_runtime
from qtg_export import bench, exporter, ops, timing
from qtg_runtime import model as runtime_model
from qtg_runtime import model as rt


# --- stages ------------------------------------------------------------------------

class StageTimer:
    """Accumulates the time spent in wrapped functions during one call."""

    def __init__(self):
        self.current = collections.defaultdict(int)

    def wrap(self, name, fn):
        clock = time.perf_counter_ns
        current = self.current

        def timed(*args, **kw):
            t0 = clock()
            try:
                return fn(*args, **kw)
            finally:
                current[name] += clock() - t0
        return timed


@contextlib.contextmanager
def wrapped_stages(model, timer):
    """Replace the runtime's stage functions by timed ones for the duration."""
    names = ["_to_model_space", "_run_fast", "_recurrence", "_to_world"]
    saved = {n: getattr(rt, n) for n in names}
    try:
        for n in names:
            setattr(rt, n, timer.wrap(n, saved[n]))
        for m in ("_context", "_workspace"):
            setattr(model, m, timer.wrap(m, getattr(type(model), m).__get__(model)))
        yield
    finally:
        for n, f in saved.items():
            setattr(rt, n, f)
        for m in ("_context", "_workspace"):
            delattr(model, m)


def profile_stages(model, fn, rounds):
    """Median µs of every stage over ``rounds`` calls of ``fn`` (after a warm-up)."""
    timer = StageTimer()
    with wrapped_stages(model, timer):
        for _ in range(max(3, rounds // 10)):
            fn()
        per_call = collections.defaultdict(list)
        clock = time.perf_counter_ns
        for _ in range(rounds):
            timer.current.clear()
            t0 = clock()
            fn()
            total = clock() - t0
            per_call["total"].append(total)
            for k, v in timer.current.items():
                per_call[k].append(v)
    return {k: float(np.median(v)) / 1e3 for k, v in per_call.items()}, \
           {k: np.array(v, float) / 1e3 for k, v in per_call.items()}


def stage_rows(kind, med, arrays, T):
    """Table rows ``(stage, µs, share)``: children, and what is left of each parent.

    The 'left' rows are medians of the per-call differences."""
    total = med["total"]
    rows = []

    def left(parent, children):
        v = arrays[parent] - sum(arrays[c] for c in children if c in arrays)
        return float(np.median(v))

    if kind == "generate":
        rows.append(("checks, float64 context, quaternion normalisation",
                     left("total", ["_to_model_space", "_workspace", "_run_fast", "_to_world"])))
        rows.append(("world -> model space (`_to_model_space`)", med["_to_model_space"]))
    else:
        rows.append(("checks and float32 context (`_context`)", med["_context"]))
        rows.append(("rest of `run` (reshape)", left("total", ["_context", "_workspace", "_run_fast"])))
    rows.append(("buffers for the batch (`_workspace`: cached up to batch 64, allocated above)", med["_workspace"]))
    rows.append(("encoder, step 0, per-call constants, decoder, unit quaternions (`_run_fast` less the loop)",
                 left("_run_fast", ["_recurrence"])))
    rows.append((f"GRU loop, {T} steps (`_recurrence`)", med["_recurrence"]))
    rows.append(("  per step", med["_recurrence"] / T))
    if kind == "generate":
        rows.append(("model -> world space (`_to_world`)", med["_to_world"]))
    rows.append(("total (median of whole calls)", total))
    return [(name, us, us / total if not name.startswith("  ") else None) for name, us in rows]


# --- NumPy calls ---------------------------------------------------------------------

COUNTED = ["matmul", "dot", "add", "subtract", "multiply", "divide", "exp", "tanh", "maximum", "minimum", "sqrt",
           "concatenate", "stack", "where", "empty", "zeros", "full", "arctan2", "cos", "sin", "asarray"]


def count_numpy_calls(model, fn):
    """``(all, in_loop)`` counts of ``np.<name>`` calls during one ``fn()``."""
    counts = collections.Counter()
    in_loop = [False]
    loop_counts = collections.Counter()
    saved = {n: getattr(np, n) for n in COUNTED}
    saved_rec = rt._recurrence

    def count(name):
        counts[name] += 1
        if in_loop[0]:
            loop_counts[name] += 1

    class counting:
        """Counts calls of a function or ufunc, and of its methods (``np.add.reduce``)."""

        def __init__(self, name, f):
            self.name, self.f = name, f

        def __call__(self, *a, **k):
            count(self.name)
            return self.f(*a, **k)

        def __getattr__(self, attr):
            m = getattr(self.f, attr)
            if not callable(m):
                return m

            def method(*a, **k):
                count(f"{self.name}.{attr}")
                return m(*a, **k)
            return method

    def rec(*a, **k):
        in_loop[0] = True
        try:
            return saved_rec(*a, **k)
        finally:
            in_loop[0] = False

    try:
        for n, f in saved.items():
            setattr(np, n, counting(n, f))
        rt._recurrence = rec
        fn()
    finally:
        for n, f in saved.items():
            setattr(np, n, f)
        rt._recurrence = saved_rec
    return counts, loop_counts


# --- ops -----------------------------------------------------------------------------

def median_us(fn, rounds=2000):
    return float(np.median(timing.time_calls(fn, rounds, max_seconds=0.3, warmup_seconds=0.02)))


def op_rows(model, B, loop):
    """Each kind of NumPy call of the fast path at the shapes the runtime uses (its
    folded matrices, padded as they are, and 64-byte aligned arrays):
    ``(op, shape, µs per call, calls per call of run)``; the loop's counts come from
    ``loop``, the calls :func:`count_numpy_calls` saw in ``_recurrence`` at a batch
    the runtime does not split."""
    f = model._fold_of(model.transition_length)
    D, L, H, G, T = f.sizes
    rng = np.random.default_rng(0)

    def arr(*shape):
        return rt._aligned(rng.standard_normal(shape) * 0.1)

    def shape(a):
        return "(" + ", ".join(map(str, a.shape)) + ")"

    products = loop["dot"] + loop["matmul"]
    other = sum(loop.values()) - products - loop["exp"] - loop["tanh"]
    M = f.M
    s, q = arr(B, M.shape[0]), arr(B, M.shape[1])
    ru, ru2, g, g2, g3 = arr(B, 2 * G), arr(B, 2 * G), arr(B, G), arr(B, G), arr(B, G)
    slab, slab2 = arr(B, M.shape[1]), arr(B, M.shape[1])
    slab_ru, slab_ru2 = slab[:, :2 * G], slab2[:, :2 * G]
    rows = [
        ("step product `s @ M` (`np.dot` with `out`)", f"({B}, {M.shape[0]}) @ {shape(M)}",
         median_us(lambda: np.dot(s, M, q)), products),
        ("`exp` on the gates", f"({B}, {2 * G})", median_us(lambda: np.exp(ru, ru2)), loop["exp"]),
        ("the same on a column slice of a (B, W) slab, as the loop works", f"({B}, {2 * G}) of ({B}, {M.shape[1]})",
         median_us(lambda: np.exp(slab_ru, slab_ru2)), 0),
        ("the loop's other ufuncs (`add`, `divide`, `subtract`; timed on the state)", f"({B}, {G})",
         median_us(lambda: np.add(g, g2, g3)), other),
        ("`tanh` on the state", f"({B}, {G})", median_us(lambda: np.tanh(g, g)), loop["tanh"]),
    ]

    def product(what, rows_, right):
        x, out = arr(rows_, right.shape[0]), arr(rows_, right.shape[1])
        return (what, f"({rows_}, {right.shape[0]}) @ {shape(right)}", median_us(lambda: np.dot(x, right, out)), 1)

    rows.append(product("encoder layer 1", 4 * B, f.enc1))
    rows.append(product("encoder layer 2", 4 * B, f.enc2))
    rows.append(product("step 0's gates (`N0`)", B, f.N0))
    rows.append(product("the call's target-velocity term (`V1`; `V` above batch 1)", B, f.V1))
    rows.append(product("the last offset (`M_o`)", B, f.M_o))
    rows.append(product("decoder layer 1, all frames", T * B, f.dec1))
    a, a2, a3 = arr(T * B, H), arr(T * B, H), arr(T * B, H)
    rows.append(("element-wise on the decoder's hidden layer (LeakyReLU: 2 calls)", f"({T * B}, {H})",
                 median_us(lambda: np.add(a, a2, a3)), 2))
    rows.append(product("decoder layer 2, all frames", T * B, f.dec2))
    DP = f.dec2.shape[1]
    y, y2, y3 = arr(T * B, DP), arr(T * B, DP), arr(T * B, DP)
    rows.append(("element-wise on the output (window, blend, squares, unit quaternions)", f"({T * B}, {DP})",
                 median_us(lambda: np.add(y, y2, y3)), 4))
    P, ext, blend = f.P, arr(B, 7, DP), arr(B, T, DP)
    rows.append(("blend of the context", f"{shape(P)} @ ({B}, 7, {DP})",
                 median_us(lambda: np.matmul(P, ext, out=blend)), 1))
    rows.append(product("quaternion norms", T * B, f.quat_sum))
    rows.append(product("spread over the quaternions' columns", T * B, f.quat_spread))
    return rows


# --- main ------------------------------------------------------------------------------

def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default=None, help="NumPy weight file (default: the shipped model)")
    p.add_argument("--batch", default="1,256")
    p.add_argument("--rounds", type=int, default=300)
    p.add_argument("--data", default=None, help="dataset cache for the inputs (default cache/bandai.npz, else the sample)")
    a = p.parse_args(argv)
    batches = bench.parse_batches(a.batch)
    path = a.model or runtime_model.default_path()
    model = qtg_runtime.load_model(path)
    cfg = model.config
    T = cfg["transition"]
    macs, _ = ops.macs_per_transition(exporter.torch_from_npz(path))
    inputs = bench.load_inputs(max(batches), a.data)
    print(f"model {os.path.relpath(path)}: "
          f"pose {cfg['pose_size']}, latent {cfg['latent']}, hidden {cfg['hidden']}, gru {cfg['gru']}; "
          f"{macs:,d} MACs per transition; inputs {inputs.source}; load average {os.getloadavg()[0]:.2f}")
    for line in timing.describe_blas(timing.blas_info()):
        print(f"  {line}")

    with timing.threads(True):
        sgemm = timing.sgemm_gflops()
        print(f"\nsingle-thread sgemm: {sgemm:.1f} GFLOP/s; floor = 2 x {macs:,d} / {sgemm:.1f} GFLOP/s = "
              f"{2 * macs / (sgemm * 1e3):.1f} µs per transition")
        f1 = inputs.batch(1)
        _, loop1 = count_numpy_calls(model, lambda: model.run(f1["past"], f1["target"]))
        for B in batches:
            f = inputs.batch(B)
            run = lambda: model.run(f["past"], f["target"])  # noqa: E731
            gen = lambda: model.generate_transition(f["past_root"], f["past_rot"], f["target_root"], f["target_rot"])  # noqa: E731
            rounds = max(20, a.rounds // max(1, B // 16))
            for kind, fn in (("run", run), ("generate", gen)):
                med, arrays = profile_stages(model, fn, rounds)
                print(f"\n**`model.{'run' if kind == 'run' else 'generate_transition'}`, batch {B}, one thread** "
                      f"({rounds} calls, medians)\n")
                print("| stage | µs | share |\n|---|---:|---:|")
                for name, us, share in stage_rows(kind, med, arrays, T):
                    print(f"| {name} | {us:.1f} | {'' if share is None else f'{share:.0%}'} |")
                gflops = 2.0 * macs * B / (med["total"] * 1e3)
                print(f"\n{gflops:.2f} GFLOP/s achieved ({gflops / sgemm:.1%} of single-thread sgemm; "
                      f"the arithmetic floor of this call is {2 * macs * B / (sgemm * 1e3):.1f} µs)")
            counts, loop = count_numpy_calls(model, gen)
            run_counts, _ = count_numpy_calls(model, run)
            print(f"\nNumPy calls (np.<function>, batch {B}): `run` {sum(run_counts.values())}, "
                  f"`generate_transition` {sum(counts.values())}, of which in the loop {sum(loop.values())} "
                  f"= {sum(loop.values()) / T:.1f} per step ({', '.join(f'{k} {v}' for k, v in sorted(loop.items()))})")
            print(f"\n**ops at batch {B}, one thread** (the loop's call counts of batch 1)\n")
            print("| op | shapes | µs per call | calls | µs per call of `run` |\n|---|---|---:|---:|---:|")
            total = 0.0
            for name, shape, us, n in op_rows(model, B, loop1):
                total += us * n
                print(f"| {name} | {shape} | {us:.2f} | {n} | {us * n:.1f} |")
            print(f"| sum | | | | {total:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
