"""Constants and helpers of the benchmark files (fixtures are in conftest.py)."""

import numpy as np

from qtg_export import timing

BATCHES = [1, 64, 256]
THREADS = ["1", "default"]
T = 30


def run_benchmark(benchmark, fn, batch, threads="1", torch_too=False, **info):
    """Time ``fn()`` with pytest-benchmark under the thread setting; returns its result.

    The group is the batch size, so one table row per engine at each batch."""
    benchmark.group = f"batch {batch}"
    benchmark.extra_info.update(batch=batch, threads=threads, **info)
    with timing.threads(threads == "1", torch_too=torch_too):
        return benchmark(fn)


def check_transition(out, batch, pose_size):
    """A model-space transition ``(B, T, D)`` of finite values."""
    out = np.asarray(out)
    assert out.shape == (batch, T, pose_size)
    assert np.isfinite(out).all()
