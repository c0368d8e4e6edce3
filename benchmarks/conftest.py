"""Shared set-up of the pytest-benchmark files: the same engines and inputs as
``qtg bench`` (export/bench.py), built once per session so quick CI runs stay cheap.

Every benchmark is parametrised over the batch sizes ``BATCHES`` and, for the model
engines, over ``THREADS`` ("1": every thread pool limited to one thread, as the
runtime recommends at batch 1; "default": the engine's own threading). Benchmarks
are grouped by batch size, so pytest-benchmark's table puts the engines side by
side. They assert the outputs' shapes, never anything about time. Constants and
helpers the benchmark files import are in ``benchutil.py`` (a unique module name:
``tests/`` has a ``conftest.py`` too).

Inputs are real context windows of the shipped sample clips (prepared in a
fraction of a second), repeated up to the largest batch.
"""

import os

import pytest

from benchutil import BATCHES, THREADS
from qtg_export import bench


@pytest.fixture(scope="session")
def inputs():
    """:class:`qtg_export.bench.Inputs` of the sample clips."""
    return bench.load_inputs(max(BATCHES), data="sample")


@pytest.fixture(scope="session")
def feeds(inputs):
    """``{batch: arrays}`` of contiguous inputs for every batch size (prepared once)."""
    return {b: inputs.batch(b) for b in BATCHES}


@pytest.fixture(scope="session")
def model_npz(tmp_path_factory):
    """The shipped NumPy weight file, or (before a model ships) a random-init QTG of
    the default sizes written to a temporary file: time depends on the sizes only."""
    if os.path.exists(bench.SHIPPED_NPZ):
        return bench.SHIPPED_NPZ
    pytest.importorskip("torch")
    return bench.random_npz(str(tmp_path_factory.mktemp("model") / "random.npz"))


@pytest.fixture(scope="session")
def runtime_model(model_npz):
    """The NumPy runtime model (``qtg_runtime.load_model``)."""
    return bench.load_runtime(model_npz)


@pytest.fixture(scope="session")
def torch_qtg(model_npz):
    """``(model, how it was obtained)``: the torch QTG with the same weights."""
    pytest.importorskip("torch")
    return bench.torch_model(model_npz)


@pytest.fixture(scope="session")
def onnx_path(model_npz, torch_qtg, tmp_path_factory):
    """The shipped ONNX graph next to the weight file, or the torch model exported to
    a temporary file."""
    path = os.path.splitext(model_npz)[0] + ".onnx"
    if os.path.exists(path):
        return path
    pytest.importorskip("onnx")
    return bench.export_onnx(torch_qtg[0], str(tmp_path_factory.mktemp("onnx") / "qtg.onnx"))


@pytest.fixture(scope="session")
def ort_sessions(onnx_path):
    """``{"1": session, "default": session}`` of onnxruntime on the ONNX graph."""
    pytest.importorskip("onnxruntime")
    return {t: bench.ort_session(onnx_path, t == "1") for t in THREADS}


@pytest.fixture(scope="session")
def pose_size(inputs):
    return inputs.past.shape[-1]
