"""How this machine's speed swings: one call timed in blocks, over and over.

A shared virtual machine runs the same call at different speeds from one second to
the next. This script times one NumPy-runtime call (batch 1 by default, numpy's BLAS
on one thread unless ``--default-threads``) in blocks of ``--block`` calls for
``--seconds`` seconds and prints the spread of the block medians; with ``--pauses``
it instead alternates a 0.3 s pause before each block, slept (``time.sleep``) or busy
(:func:`qtg_export.timing.settle`), to show what an idle core costs the next block;
with ``--neighbour`` it times an element-wise NumPy pass alone and beside a process
that busy-loops on the other core.

    .venv/bin/python benchmarks/swing.py [--call run|generate] [--batch 1] [--default-threads]
        [--seconds 20] [--block 200] [--pauses [--warmup S] | --neighbour] [--json OUT]
"""

import argparse
import json
import subprocess
import sys
import time

import numpy as np

import qtg_runtime
from qtg_export import bench, timing
from qtg_runtime import files
from qtg_runtime import model as runtime_model


def series(fn, seconds, calls):
    """Block medians (µs) of ``fn`` for about ``seconds`` seconds (at least one block)."""
    out, t_end = [], time.perf_counter() + seconds
    while not out or time.perf_counter() < t_end:
        out.append(timing.block_median_us(fn, calls))
    return out


def pauses(fn, blocks, calls, pause=0.3, warmup=0.05):
    """``{"sleep": [...], "busy": [...]}``: block medians (µs), each block after a
    ``pause``-second pause of that kind and a ``warmup``-second warm-up; the kinds
    alternate in runs of 4 blocks so both see the same minutes."""
    out = {"sleep": [], "busy": []}
    for k in range(blocks):
        kind = ("sleep", "busy")[(k // 4) % 2]
        (time.sleep if kind == "sleep" else timing.settle)(pause)
        timing.warm_up(fn, warmup, min_calls=0, max_calls=None)
        out[kind].append(timing.block_median_us(fn, calls))
    return out


def neighbour(blocks=10, n=200_000, calls=200, seconds=1.5):
    """``{"alone": [...], "beside a spinner": [...]}``: µs per ``np.multiply`` of ``n``
    float64 (out=), medians of blocks of ``calls``; each second block runs while a
    separate Python process busy-loops for ``seconds``."""
    a = np.random.default_rng(0).random(n)
    out = np.empty_like(a)
    fn = lambda: np.multiply(a, 1.0001, out=out)  # noqa: E731
    res = {"alone": [], "beside a spinner": []}
    for _ in range(blocks):
        res["alone"].append(timing.block_median_us(fn, calls))
        spin = subprocess.Popen([sys.executable, "-c", f"import time\nt = time.time() + {seconds}\nwhile time.time() < t: pass"])
        try:
            time.sleep(0.2)  # the spinner is up
            res["beside a spinner"].append(timing.block_median_us(fn, calls))
        finally:
            spin.wait()
    return res


def summary(values):
    p = np.percentile(values, [0, 25, 50, 75, 100])
    return dict(blocks=len(values), min=p[0], p25=p[1], median=p[2], p75=p[3], max=p[4])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=None, help="NumPy weight file (default: the shipped model)")
    p.add_argument("--call", choices=("run", "generate"), default="run")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--block", type=int, default=200, help="calls per block (default 200)")
    p.add_argument("--batch", type=int, default=1, help="transitions per call (default 1)")
    p.add_argument("--default-threads", dest="default_threads", action="store_true",
                   help="leave numpy's BLAS its default threads (default: one thread)")
    p.add_argument("--pauses", action="store_true", help="compare slept and busy pauses before each block")
    p.add_argument("--neighbour", action="store_true",
                   help="time an element-wise pass alone and beside a process busy-looping on the other core")
    p.add_argument("--warmup", type=float, default=0.05, help="seconds of warm-up calls after each pause (default 0.05)")
    p.add_argument("--json")
    a = p.parse_args(argv)
    if a.block < 1 or a.seconds < 0 or a.batch < 1:
        p.error("--block and --batch must be at least 1 and --seconds not negative")
    if a.pauses and a.neighbour:
        p.error("--pauses and --neighbour are two different measurements: give one")
    if a.neighbour:
        res = {k: summary(v) for k, v in neighbour().items()}
        what = "np.multiply of 200,000 float64, out=, blocks of 200 calls"
    else:
        model = qtg_runtime.load_model(a.model or runtime_model.default_path())
        x = bench.load_inputs(a.batch).batch(a.batch)
        if a.call == "run":
            fn = lambda: model.run(x["past"], x["target"])  # noqa: E731
        else:
            args = (x["past_root"], x["past_rot"], x["target_root"], x["target_rot"])
            fn = lambda: model.generate_transition(*args)  # noqa: E731
        with timing.threads(not a.default_threads):
            timing.warm_up(fn, 0.2)
            if a.pauses:
                per_block = 0.3 + a.warmup + a.block * timing.block_median_us(fn, 3) * 1e-6
                res = {k: summary(v) for k, v in pauses(fn, max(8, 8 * round(a.seconds / per_block / 8)), a.block,
                                                               warmup=a.warmup).items()}
            else:
                res = {"continuous": summary(series(fn, a.seconds, a.block))}
        what = (f"model.{a.call if a.call == 'run' else 'generate_transition'}, batch {a.batch}, "
                f"{'default threads' if a.default_threads else 'one thread'}, blocks of {a.block} calls")
    print(f"{what}: block medians in µs")
    for k, s in res.items():
        print(f"  {k:16s} {s['blocks']:5d} blocks: min {s['min']:.0f}  p25 {s['p25']:.0f}  median {s['median']:.0f}  "
              f"p75 {s['p75']:.0f}  max {s['max']:.0f}")
    if a.json:
        files.atomic_write_bytes(a.json, (json.dumps(dict(what=what, results=res), indent=1) + "\n").encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
