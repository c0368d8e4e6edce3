"""The classical baselines (qtg_runtime.baselines) on the same world-space context, for scale."""

import numpy as np
import pytest

from benchutil import BATCHES, T, run_benchmark

baselines = pytest.importorskip("qtg_runtime.baselines")


@pytest.mark.parametrize("name", ["interpolation", "inertialization"])
@pytest.mark.parametrize("batch", BATCHES)
def test_baseline(benchmark, feeds, batch, name):
    b = feeds[batch]
    fn = getattr(baselines, name)
    args = (b["past_root"], b["past_rot"], b["target_root"], b["target_rot"])
    root, rot = run_benchmark(benchmark, lambda: fn(*args), batch, "1", engine=name)
    J = b["past_rot"].shape[-2]
    assert root.shape == (batch, T, 3) and rot.shape == (batch, T, J, 4)
    assert np.isfinite(root).all() and np.isfinite(rot).all()
