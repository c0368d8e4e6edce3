"""Latency and op count of the NumPy runtime against QTG layer sizes.

The sizes of the shipped model are a joint choice of accuracy and speed (issue:
"sweep sizes against validation error and NumPy latency"). Latency depends only on
the sizes, not on the weight values, so each size is timed on a randomly
initialised model written to a temporary weight file; MACs come from ``qtg ops``'s
counter (forward hooks on the torch model). Validation errors of trained sizes are
in the model card (README), next to the command that trained them.

    .venv/bin/python benchmarks/size_sweep.py [--rounds 2000] [--sizes 48-192-64,...] [--json OUT.json]

Batch 1, numpy's BLAS limited to one thread (threadpoolctl), median of ``rounds``
calls of ``model.run`` and ``model.generate_transition``.
"""

import argparse
import json
import os
import sys
import tempfile

import numpy as np

import qtg_runtime
from qtg_export import bench, ops, timing
from qtg_runtime import files

SIZES = [  # (latent, hidden, gru)
    (32, 128, 64),
    (48, 192, 64),
    (48, 192, 96),
    (64, 256, 128),
    (96, 256, 192),
]


def measure(latent, hidden, gru, rounds, inputs):
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "m.npz")
        bench.random_npz(path, latent=latent, hidden=hidden, gru=gru)
        model = qtg_runtime.load_model(path)
        x = inputs.batch(1)
        with timing.threads(True):
            run = timing.time_calls(lambda: model.run(x["past"], x["target"]), rounds, max_seconds=2.0)
            gen = timing.time_calls(lambda: model.generate_transition(x["past_root"], x["past_rot"], x["target_root"],
                                                                     x["target_rot"]), rounds, max_seconds=2.0)
    macs = ops.count(latent=latent, hidden=hidden, gru=gru)
    return dict(latent=latent, hidden=hidden, gru=gru, qtg_macs=macs["qtg"], rtn_macs=macs["rtn"],
                run_us=float(np.median(run)), generate_us=float(np.median(gen)))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=2000)
    p.add_argument("--sizes", type=_sizes, default=SIZES,
                   help="latent-hidden-gru triples, comma-separated (default: %(default)s)")
    p.add_argument("--json")
    a = p.parse_args(argv)
    data = bench.load_inputs(1)
    rows = [measure(*s, a.rounds, data) for s in a.sizes]
    print(f"{'latent':>6} {'hidden':>6} {'gru':>4} {'MACs/trans':>11} {'% of RTN':>8} {'run µs':>8} {'generate µs':>11}")
    for r in rows:
        print(f"{r['latent']:6d} {r['hidden']:6d} {r['gru']:4d} {r['qtg_macs']:11,d} {100 * r['qtg_macs'] / r['rtn_macs']:7.1f}% "
              f"{r['run_us']:8.1f} {r['generate_us']:11.1f}")
    if a.json:
        files.atomic_write_bytes(a.json, (json.dumps(rows, indent=1) + "\n").encode())
    return 0


def _sizes(text):
    try:
        sizes = [tuple(int(v) for v in item.split("-")) for item in text.split(",")]
    except ValueError:
        sizes = None
    if not sizes or any(len(s) != 3 or min(s) < 1 for s in sizes):
        raise argparse.ArgumentTypeError(f"expected latent-hidden-gru triples like 48-192-64,32-128-64, got {text!r}")
    return sizes


if __name__ == "__main__":
    sys.exit(main())
