"""The torch QTG, eager, under ``torch.inference_mode()``: one thread and the default."""

import pytest

from benchutil import BATCHES, THREADS, check_transition, run_benchmark

torch = pytest.importorskip("torch")


@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("batch", BATCHES)
def test_torch_eager(benchmark, torch_qtg, feeds, pose_size, batch, threads):
    model = torch_qtg
    past, target = torch.from_numpy(feeds[batch]["past"]), torch.from_numpy(feeds[batch]["target"])

    def call():
        with torch.inference_mode():
            return model(past, target)

    out = run_benchmark(benchmark, call, batch, threads, torch_too=True, engine="torch")
    check_transition(out.numpy(), batch, pose_size)
