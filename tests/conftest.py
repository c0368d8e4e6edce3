"""Shared fixtures: the shipped sample clips, the training archive, a prepared sample cache.

Fixture names are part of the test suite's interface (other test files use them):
``sample_dir``, ``sample_clips``, ``archive``, ``archive_source``, ``sample_cache``.
"""

import os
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
# CI runs in a fresh clone with shared/ as a sibling of the repo: <repo>/../shared/data.
ARCHIVE = REPO.parent / "shared" / "data" / ARCHIVE_NAME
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
