"""How this machine's speed swings: one call timed in blocks, over and over.

A shared virtual machine runs the same call at different speeds from one second to
the next. This script times one NumPy-runtime call (batch 1, numpy's BLAS on one
thread) in blocks of ``--block`` calls for ``--seconds`` seconds and prints the
spread of the block medians; with ``--pauses`` it instead alternates a 0.3 s pause
before each block, slept (``time.sleep``) or busy (:func:`qtg_export.bench.settle`),
to show what an idle core costs the next block.

    .venv/bin/python benchmarks/swing.py [--call run|generate] [--seconds 20] [--block 200] [--pauses [--warmup S]] [--json OUT]
"""

import argparse
import json
import sys
import time

import numpy as np

from qtg_export import bench


def block_median_us(fn, calls):
    """Median µs per call over ``calls`` consecutive calls of ``fn()``."""
    clock = time.perf_counter_ns
    t = np.empty(calls)
    for i in range(calls):
        t0 = clock()
        fn()
        t[i] = clock() - t0
    return float(np.median(t)) / 1e3


def series(fn, seconds, calls):
    """Block medians (µs) of ``fn`` for about ``seconds`` seconds (at least one block)."""
    out, t_end = [], time.perf_counter() + seconds
    while not out or time.perf_counter() < t_end:
        out.append(block_median_us(fn, calls))
    return out


def pauses(fn, blocks, calls, pause=0.3, warmup=0.05):
    """``{"sleep": [...], "busy": [...]}``: block medians (µs), each block after a
    ``pause``-second pause of that kind and a ``warmup``-second warm-up; the kinds
    alternate in runs of 4 blocks so both see the same minutes."""
    out = {"sleep": [], "busy": []}
    for k in range(blocks):
        kind = ("sleep", "busy")[(k // 4) % 2]
        (time.sleep if kind == "sleep" else bench.settle)(pause)
        t_end = time.perf_counter() + warmup
        while time.perf_counter() < t_end:
            fn()
        out[kind].append(block_median_us(fn, calls))
    return out


def summary(values):
    p = np.percentile(values, [0, 25, 50, 75, 100])
    return dict(blocks=len(values), min=p[0], p25=p[1], median=p[2], p75=p[3], max=p[4])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=None, help="NumPy weight file (default: the shipped model)")
    p.add_argument("--call", choices=("run", "generate"), default="run")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--block", type=int, default=200, help="calls per block (default 200)")
    p.add_argument("--pauses", action="store_true", help="compare slept and busy pauses before each block")
    p.add_argument("--warmup", type=float, default=0.05, help="seconds of warm-up calls after each pause (default 0.05)")
    p.add_argument("--json")
    a = p.parse_args(argv)
    if a.block < 1 or a.seconds < 0:
        p.error("--block must be at least 1 and --seconds not negative")
    from threadpoolctl import threadpool_limits

    model = bench.load_runtime(a.model or bench.SHIPPED_NPZ)
    x = bench.load_inputs(1).batch(1)
    if a.call == "run":
        fn = lambda: model.run(x["past"], x["target"])  # noqa: E731
    else:
        args = (x["past_root"], x["past_rot"], x["target_root"], x["target_rot"])
        fn = lambda: model.generate_transition(*args)  # noqa: E731
    with threadpool_limits(limits=1):
        block_median_us(fn, 50)  # warm up
        if a.pauses:
            per_block = 0.3 + a.warmup + a.block * block_median_us(fn, 50) * 1e-6
            res = {k: summary(v) for k, v in pauses(fn, max(8, 8 * round(a.seconds / per_block / 8)), a.block,
                                                               warmup=a.warmup).items()}
        else:
            res = {"continuous": summary(series(fn, a.seconds, a.block))}
    print(f"model.{a.call if a.call == 'run' else 'generate_transition'}, batch 1, one thread, "
          f"blocks of {a.block} calls: block medians in µs")
    for k, s in res.items():
        print(f"  {k:10s} {s['blocks']:5d} blocks: min {s['min']:.0f}  p25 {s['p25']:.0f}  median {s['median']:.0f}  "
              f"p75 {s['p75']:.0f}  max {s['max']:.0f}")
    if a.json:
        from qtg_runtime import bvh
        bvh.atomic_write_bytes(a.json, (json.dumps(dict(call=a.call, block=a.block, results=res), indent=1) + "\n").encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
