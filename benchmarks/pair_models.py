"""Several weight files timed in turns, at batch 1, one thread: what a change of size costs.

    .venv/bin/python benchmarks/pair_models.py A.npz B.npz ... [--rounds 200] [--turns 7]

On the first window of the shipped sample clips (the window ``qtg bench`` times at batch
1), every model's ``run``, ``generate_transition(..., plant_feet=False)`` and
``generate_transition`` (everything on) are timed in turns, ``--turns`` times, each turn
the best of 3 ``timeit`` loops of ``--rounds`` calls; printed: the median and the best
turn, µs per call. Models timed in turns in one process see the same moments of the
machine, which sequential ``qtg bench`` runs do not (benchmarks/README.md).
"""

import argparse
import os
import timeit

import numpy as np
from threadpoolctl import threadpool_limits

import qtg_runtime
from qtg_export import bench
from qtg_export.cli import positive_int


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("models", nargs="+", help="NumPy weight files (.npz)")
    p.add_argument("--rounds", type=positive_int, default=200, help="calls per timeit loop (default 200)")
    p.add_argument("--turns", type=positive_int, default=7, help="turns over all models (default 7)")
    a = p.parse_args(argv)
    models = []  # a file given twice is timed twice (an A/A check)
    for path in a.models:
        if not os.path.isfile(path):
            p.error(f"{path}: no such weight file")
        try:
            models.append(qtg_runtime.load_model(path))
        except ValueError as e:  # the loader's message names the file and what is wrong
            p.error(str(e))
    b = bench.load_inputs(1, data="sample").batch(1)
    world = (b["past_root"], b["past_rot"], b["target_root"], b["target_rot"])
    past, target = b["past"], b["target"]
    calls = {}
    for i, m in enumerate(models):
        calls[(i, "run")] = lambda m=m: m.run(past, target)
        calls[(i, "generate, no feet")] = lambda m=m: m.generate_transition(*world, plant_feet=False)
        calls[(i, "generate")] = lambda m=m: m.generate_transition(*world)
    times = {key: [] for key in calls}
    with threadpool_limits(1):
        for _ in range(a.turns):
            for key, fn in calls.items():
                fn()
                times[key].append(min(timeit.repeat(fn, number=a.rounds, repeat=3)) / a.rounds)
    for i, (path, m) in enumerate(zip(a.models, models)):
        print(f"{path} (sha256 {m.sha256[:8]}..., hidden {m.config['hidden']}, GRU {m.config['gru']})")
        for what in ("run", "generate, no feet", "generate"):
            t = np.array(times[(i, what)]) * 1e6
            print(f"  {what:18s} median {np.median(t):7.1f} us, best {t.min():7.1f} us over {a.turns} turns")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
