"""The NumPy runtime: ``model.run`` (model space) and ``model.generate_transition``
(world space, conversions included), on one thread and with numpy's default BLAS threads."""

import numpy as np
import pytest

from benchutil import BATCHES, T, THREADS, check_transition, run_benchmark


@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("batch", BATCHES)
def test_numpy_run(benchmark, runtime_model, feeds, pose_size, batch, threads):
    past, target = feeds[batch]["past"], feeds[batch]["target"]
    out = run_benchmark(benchmark, lambda: runtime_model.run(past, target), batch, threads, engine="numpy run")
    check_transition(out, batch, pose_size)


@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("batch", BATCHES)
def test_numpy_generate_transition(benchmark, runtime_model, feeds, batch, threads):
    b = feeds[batch]
    args = (b["past_root"], b["past_rot"], b["target_root"], b["target_rot"])
    root, rot = run_benchmark(benchmark, lambda: runtime_model.generate_transition(*args), batch, threads,
                              engine="numpy generate")
    J = b["past_rot"].shape[-2]
    assert np.shape(root) == (batch, T, 3) and np.shape(rot) == (batch, T, J, 4)
    assert np.isfinite(root).all() and np.isfinite(rot).all()
