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

import qtg_runtime
from benchutil import BATCHES, THREADS
from qtg_export import bench
from qtg_runtime.model import default_path


@pytest.fixture(scope="session")
def inputs():
    """:class:`qtg_export.bench.Inputs` of the sample clips."""
    return bench.load_inputs(max(BATCHES), data="sample")


@pytest.fixture(scope="session")
def sample_cache(tmp_path_factory):
    """A dataset cache of the shipped sample clips, prepared once (for the experiment
    scripts' tests; ``tests/conftest.py`` has its own, as the two folders' conftests
    are kept apart)."""
    from qtg_export import dataset, exporter

    cache = tmp_path_factory.mktemp("sample") / "sample.npz"
    dataset.prepare(exporter.SAMPLE_DIR, cache, dataset.Config(), progress=False)
    return cache


@pytest.fixture(scope="session")
def feeds(inputs):
    """``{batch: arrays}`` of contiguous inputs for every batch size (prepared once)."""
    return {b: inputs.batch(b) for b in BATCHES}


@pytest.fixture(scope="session")
def model_npz():
    """The shipped NumPy weight file."""
    return default_path()


@pytest.fixture(scope="session")
def runtime_model(model_npz):
    """The NumPy runtime model (``qtg_runtime.load_model``)."""
    return qtg_runtime.load_model(model_npz)


@pytest.fixture(scope="session")
def torch_qtg(model_npz):
    """The torch QTG with the same weights."""
    pytest.importorskip("torch")
    from qtg_export import exporter

    return exporter.torch_from_npz(model_npz)


@pytest.fixture(scope="session")
def onnx_path(model_npz, torch_qtg, tmp_path_factory):
    """The shipped ONNX graph next to the weight file, or the torch model exported to
    a temporary file."""
    path = os.path.splitext(model_npz)[0] + ".onnx"
    if os.path.exists(path):
        return path
    pytest.importorskip("onnx")
    from qtg_export import exporter

    return exporter.export_onnx(torch_qtg, str(tmp_path_factory.mktemp("onnx") / "qtg.onnx"))


@pytest.fixture(scope="session")
def ort_sessions(onnx_path):
    """``{"1": session, "default": session}`` of onnxruntime on the ONNX graph."""
    pytest.importorskip("onnxruntime")
    return {t: bench.ort_session(onnx_path, t == "1") for t in THREADS}


@pytest.fixture(scope="session")
def pose_size(inputs):
    return inputs.past.shape[-1]
