"""The classical baselines (qtg_runtime.baselines) on the same world-space context, for scale."""

import numpy as np
import pytest

from benchutil import BATCHES, T, run_benchmark
from qtg_export.methods import BASELINES


@pytest.mark.parametrize("name", list(BASELINES))
@pytest.mark.parametrize("batch", BATCHES)
def test_baseline(benchmark, feeds, batch, name):
    b = feeds[batch]
    fn = BASELINES[name]
    args = (b["past_root"], b["past_rot"], b["target_root"], b["target_rot"])
    root, rot = run_benchmark(benchmark, lambda: fn(*args), batch, "1", engine=name)
    J = b["past_rot"].shape[-2]
    assert root.shape == (batch, T, 3) and rot.shape == (batch, T, J, 4)
    assert np.isfinite(root).all() and np.isfinite(rot).all()
