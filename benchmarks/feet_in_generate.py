"""Where the foot clean-up's time goes inside ``generate_transition``, at batch 1, one thread.

    .venv/bin/python benchmarks/feet_in_generate.py [--rounds 300] [--repeat 7] [--flush 32 4096]

On the first window of the shipped sample clips (the window ``qtg bench`` times at batch
1), best of ``--repeat`` ``timeit`` loops of ``--rounds`` calls each, µs per call:
``generate_transition`` with and without the clean-up; :func:`qtg_runtime.feet.plant`
alone on the same frames; and the call without the clean-up followed by ``plant``, in
turns in one loop (the same work as the call with it). ``plant`` costs more inside the
call than alone when the last two figures agree and exceed the sum of the first two.

Then the same test with no network: a sum over an array of ``--flush`` KiB (default 32 and
4096: one that fits in a core's caches and one larger than this machine's 2 MiB L2 per core),
alone and followed by ``plant`` in turns. When the large one slows ``plant`` as much as the
network does and the small one does not, what the two calls take from each other is cache
room, not a cost of either call.
"""

import argparse
import timeit

import numpy as np
from threadpoolctl import threadpool_limits

import qtg_runtime
from qtg_export import bench
from qtg_export.cli import positive_int
from qtg_runtime import feet


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rounds", type=positive_int, default=300, help="calls per timeit loop (default 300)")
    p.add_argument("--repeat", type=positive_int, default=7, help="timeit loops; the best is kept (default 7)")
    p.add_argument("--flush", type=positive_int, nargs="+", default=[32, 4096], metavar="KIB",
                   help="sizes of the arrays summed between plant calls (default 32 4096)")
    a = p.parse_args()
    model = qtg_runtime.load_model()
    b = bench.load_inputs(1, data="sample").batch(1)
    args = (b["past_root"], b["past_rot"], b["target_root"], b["target_rot"])
    unit = [q / np.linalg.norm(q.astype(np.float64), axis=-1, keepdims=True) for q in (args[1], args[3])]
    context = (args[0], unit[0], args[2], unit[1])
    frames = model.generate_transition(*args, plant_feet=False)

    def alone():
        return feet.plant(*frames, model.offsets, model.parents, model.feet, context=context)

    def in_turns():
        model.generate_transition(*args, plant_feet=False)
        alone()

    calls = {"generate_transition": lambda: model.generate_transition(*args),
             "generate_transition, plant_feet=False": lambda: model.generate_transition(*args, plant_feet=False),
             "feet.plant alone": alone,
             "plant_feet=False, then feet.plant, in turns": in_turns}
    for kib in a.flush:
        block = np.ones(kib * 1024 // 8)

        def flush(block=block):
            np.add.reduce(block)

        def flush_then_plant(flush=flush):
            flush()
            alone()

        calls[f"sum of a {kib} KiB array"] = flush
        calls[f"sum of a {kib} KiB array, then feet.plant, in turns"] = flush_then_plant
    with threadpool_limits(1):
        for name, fn in calls.items():
            fn()
            best = min(timeit.repeat(fn, number=a.rounds, repeat=a.repeat)) / a.rounds
            print(f"{name:55s} {best * 1e6:7.1f} us")


if __name__ == "__main__":
    main()
