"""Shared fixtures: the shipped sample clips, the training archives, a prepared sample cache.

Fixture names are part of the test suite's interface (other test files use them):
``sample_dir``, ``sample_clips``, ``archive``, ``archive_source``, ``archives``, ``sample_cache``,
``raised_within``.

In CI (the environment variable ``CI`` set, as ``.ci/run`` does) the run fails at the
start when a package that cross-checks depend on is missing (:data:`REQUIRED_IN_CI`):
those tests ``importorskip`` it elsewhere, and a skip there would hide that the NumPy
runtime was never compared with onnxruntime and torch.
"""

import importlib
import os
import threading
from pathlib import Path

import pytest

import qtg_runtime

# Property tests stay small so the suite is fast (50 examples, no per-example deadline:
# the CPUs are shared); HYPOTHESIS_PROFILE=thorough runs a longer search.
try:
    from hypothesis import HealthCheck, settings

    settings.register_profile("qtg", max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    settings.register_profile("thorough", max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "qtg"))
except ImportError:  # hypothesis is in the test extra; tests that need it importorskip
    pass

REPO = Path(__file__).resolve().parent.parent
ARCHIVE_NAME = "bandai-namco-2-locomotion.tar.xz"
GESTURES_NAME = "bandai-namco-2-gestures.tar.xz"
# CI runs in a fresh clone with shared/ as a sibling of the repo: <repo>/../shared/data.
SHARED_DATA = REPO.parent / "shared" / "data"
ARCHIVE = SHARED_DATA / ARCHIVE_NAME
# Both archives, in the order the README's recipe passes them to `qtg prepare`.
ARCHIVES = (ARCHIVE, SHARED_DATA / GESTURES_NAME)
# The test extras whose absence would only skip tests (importorskip): in CI it fails the run.
REQUIRED_IN_CI = ("torch", "onnx", "onnxruntime", "hypothesis", "jsonschema", "matplotlib", "PIL")


def missing_packages(names=REQUIRED_IN_CI):
    """``[(name, error)]`` of the packages ``names`` that do not import."""
    missing = []
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as e:
            missing.append((name, e))
    return missing


def pytest_sessionstart(session):
    """In CI, a missing cross-check dependency fails the run before any test is collected."""
    if not os.environ.get("CI"):
        return
    missing = missing_packages()
    if missing:
        listed = "; ".join(f"{name} ({e})" for name, e in missing)
        pytest.exit(f"CI is set but these packages do not import: {listed}. The cross-checks against "
                    "onnxruntime and torch would be skipped; install the project with make venv ('.[all]')",
                    returncode=3)
# Where a session may have extracted the archive (faster to read than the .tar.xz).
EXTRACTED = Path("/tmp/data/bandai-namco-2-locomotion")
ARCHIVE_CLIPS = 647


@pytest.fixture(scope="session")
def sample_dir():
    """Path of the sample clips shipped in the package (qtg_runtime/data/sample)."""
    path = Path(qtg_runtime.__file__).resolve().parent / "data" / "sample"
    assert path.is_dir(), f"sample folder missing: {path}"
    return path


@pytest.fixture(scope="session")
def sample_clips(sample_dir):
    """Sorted list of the sample ``.bvh.gz`` paths."""
    clips = sorted(sample_dir.glob("*.bvh.gz"))
    assert clips, f"no .bvh.gz in {sample_dir}"
    return clips


@pytest.fixture(scope="session")
def archive():
    """Path of the training archive ``<repo>/../shared/data/bandai-namco-2-locomotion.tar.xz``;
    skips the test when it is absent."""
    if not ARCHIVE.is_file():
        pytest.skip(f"training archive absent: {ARCHIVE} (tests that need the whole dataset are skipped)")
    return ARCHIVE


@pytest.fixture(scope="session")
def archives():
    """Both shared archives (locomotion, gestures), in the README's order; skips the test
    when either is absent."""
    absent = [str(a) for a in ARCHIVES if not a.is_file()]
    if absent:
        pytest.skip(f"shared archives absent: {', '.join(absent)} (tests that need both datasets are skipped)")
    return list(ARCHIVES)


@pytest.fixture(scope="session")
def archive_source():
    """The extracted archive folder when a complete one is present (faster), else the
    archive itself; skips when neither is."""
    if EXTRACTED.is_dir() and len(list(EXTRACTED.glob("*.bvh"))) == ARCHIVE_CLIPS:
        return EXTRACTED
    if ARCHIVE.is_file():
        return ARCHIVE
    pytest.skip(f"training archive absent: {ARCHIVE} (and no extracted copy at {EXTRACTED})")


@pytest.fixture(scope="session")
def sample_cache(sample_dir, tmp_path_factory):
    """Path of a dataset cache prepared (``dataset.prepare``, default Config) from the
    sample clips, once per test session."""
    from qtg_export import dataset

    out = tmp_path_factory.mktemp("sample-cache") / "sample.npz"
    dataset.prepare(sample_dir, out, dataset.Config(), progress=False)
    return out


@pytest.fixture
def raised_within():
    """``raised_within(f, seconds=10.0)``: the exception ``f()`` raises (None if it returns),
    run in a daemon thread; fails the test when ``f`` has not ended after ``seconds`` (an
    endless loop keeps spinning in its thread, the test goes on)."""
    def run_within(f, seconds=10.0):
        box = []

        def run():
            try:
                f()
            except Exception as e:  # noqa: BLE001 - handed to the test
                box.append(e)

        t = threading.Thread(target=run, daemon=True)
        t.start()
        t.join(seconds)
        assert not t.is_alive(), f"{f} did not return within {seconds} s: an endless loop"
        return box[0] if box else None
    return run_within
