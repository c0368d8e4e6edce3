"""onnxruntime on the exported ONNX graph: one intra-op thread and its default."""

import pytest

from benchutil import BATCHES, THREADS, check_transition, run_benchmark


@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("batch", BATCHES)
def test_onnxruntime(benchmark, ort_sessions, feeds, pose_size, batch, threads):
    sess = ort_sessions[threads]
    past_name, target_name = (i.name for i in sess.get_inputs())
    feed = {past_name: feeds[batch]["past"], target_name: feeds[batch]["target"]}
    out = run_benchmark(benchmark, lambda: sess.run(None, feed), batch, threads, engine="onnxruntime")
    check_transition(out[0], batch, pose_size)
