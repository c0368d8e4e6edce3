"""What we claim, pinned: ``qtg evaluate`` reproduces the committed results files the README's
tables are made from, within a small tolerance, for every length, kind and method.

- ``results/sample/results.json``: the bundled sample clips (fast; every run).
- ``results/test/results.json``: the test split of a cache prepared from both shared
  archives (when they are present, as in CI; minutes).

A changed model, runtime or protocol fails here until the files are remade (the commands
are in docs/results.md) and the README rebuilt (``python tools/readme_tables.py``). An
untrained model (the pure blend) cannot pass: its errors are the blend's, not the file's.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from qtg_export import cli, dataset

ROOT = Path(__file__).resolve().parent.parent
SAMPLE_RESULTS = ROOT / "results" / "sample" / "results.json"
TEST_RESULTS = ROOT / "results" / "test" / "results.json"
KEYS = ("mpjpe_cm", "l2p", "l2q", "npss")
# The figures are rounded to 6 digits in results.json; float32 products on another BLAS
# move them by far less than this.
TOLERANCE = dict(rel=2e-3, abs=1e-4)


def load(path):
    return json.loads(Path(path).read_text())


def figures(results):
    """``{(length, method, kind): {windows and KEYS}}`` of a results.json (kind ``all``:
    every window), for every method but the ground truth."""
    out = {}
    for n, r in results["by_length"].items():
        for method, s in r["methods"].items():
            if method == "ground_truth":
                continue
            for kind, part in [("all", s)] + list(s["per_kind"].items()):
                out[(n, method, kind)] = {k: part[k] for k in ("windows",) + KEYS}
    return out


def differences(new, committed):
    """The figures of ``committed`` that ``new`` does not reproduce, as readable lines."""
    a, b = figures(new), figures(committed)
    lines = [f"{key}: not evaluated" for key in sorted(set(b) - set(a))]
    lines += [f"{key}: evaluated, not in the committed file" for key in sorted(set(a) - set(b))]
    for key in sorted(set(a) & set(b)):
        if a[key]["windows"] != b[key]["windows"]:
            lines.append(f"{key}: {a[key]['windows']} windows, committed {b[key]['windows']}")
            continue
        for k in KEYS:
            if a[key][k] != pytest.approx(b[key][k], **TOLERANCE):
                lines.append(f"{key} {k}: {a[key][k]:.6g}, committed {b[key][k]:.6g}")
    return lines


def evaluate(data, committed, out):
    """``qtg evaluate`` on ``data`` with the committed file's lengths, stride, split and
    methods; the new results.json."""
    methods = [m for m in committed["by_length"][str(committed["lengths"][0])]["methods"] if m != "ground_truth"]
    argv = ["evaluate"] + [a for d in data for a in ("--data", str(d))] + [
        "--out", str(out), "--lengths", ",".join(map(str, committed["lengths"])), "--stride", str(committed["stride"]),
        "--split", committed["split"], "--methods", ",".join(methods), "--no-plot", "--quiet"]
    assert cli.main(argv) == 0
    return load(out / "results.json")


def assert_reproduced(new, committed, path, remake):
    bad = differences(new, committed)
    assert not bad, (f"qtg evaluate no longer reproduces {path.relative_to(ROOT)} ({len(bad)} figures; remake it with "
                     f"`{remake}` and run python tools/readme_tables.py):\n" + "\n".join(bad[:20]))


# ----------------------------------------------------------------------------- the comparison itself

def test_differences_catch_a_changed_figure_and_a_missing_kind():
    committed = load(SAMPLE_RESULTS)
    assert differences(committed, committed) == []
    changed = json.loads(json.dumps(committed))
    n = str(committed["lengths"][0])
    qtg = changed["by_length"][n]["methods"]["qtg"]
    kind = next(iter(qtg["per_kind"]))
    qtg["per_kind"][kind]["mpjpe_cm"] *= 1.01  # a figure well above the tolerances' floor
    del qtg["per_kind"][next(reversed(qtg["per_kind"]))]
    bad = differences(changed, committed)
    assert any(f"'{kind}') mpjpe_cm" in line for line in bad)
    assert any("not evaluated" in line for line in bad)


def test_the_committed_sample_figures_are_the_shipped_models_not_the_blends():
    """The committed file is a trained model's: at 30 frames, QTG beats interpolation by far
    (an untrained model, the Hermite blend, does not)."""
    r = load(SAMPLE_RESULTS)["by_length"]["30"]
    assert r["vs_interpolation"]["qtg"]["ratio"] < 0.5
    assert r["methods"]["qtg"]["mpjpe_cm"] < r["methods"]["interpolation"]["mpjpe_cm"]


# ----------------------------------------------------------------------------- the pins

def test_evaluate_on_the_sample_clips_reproduces_the_committed_figures(tmp_path):
    committed = load(SAMPLE_RESULTS)
    data = [ROOT / d for d in committed["data"]]
    assert all(d.exists() for d in data), committed["data"]
    new = evaluate(data, committed, tmp_path / "sample")
    assert_reproduced(new, committed, SAMPLE_RESULTS,
                      "qtg evaluate --data qtg_runtime/data/sample --out results/sample --lengths "
                      + ",".join(map(str, committed["lengths"])))


def test_evaluate_on_the_test_split_of_both_archives_reproduces_the_committed_figures(archives, tmp_path):
    if not TEST_RESULTS.is_file():
        pytest.skip(f"{TEST_RESULTS.relative_to(ROOT)} is not committed yet: make it with `qtg prepare --data "
                    f"{archives[0]} --data {archives[1]} --out cache/both.npz` and `qtg evaluate --data cache/both.npz "
                    "--out results/test --lengths 10,30,60`")
    committed = load(TEST_RESULTS)
    cache = tmp_path / "both.npz"
    dataset.prepare([os.fspath(a) for a in archives], cache, dataset.Config(), progress=False)
    new = evaluate([cache], committed, tmp_path / "test")
    assert_reproduced(new, committed, TEST_RESULTS,
                      "qtg evaluate --data cache/both.npz --out results/test --lengths "
                      + ",".join(map(str, committed["lengths"])))


# ----------------------------------------------------------------------------- CI does not skip

def run_pytest(tmp_path, env):
    """A one-test pytest run, beside a copy of tests/conftest.py, in a subprocess with
    ``env`` added; (exit code, output)."""
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "conftest.py").write_text((ROOT / "tests" / "conftest.py").read_text())
    (folder / "test_one.py").write_text("def test_one():\n    assert True\n")
    full = {k: v for k, v in os.environ.items() if k != "CI"}
    full.update(env)
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-c", os.devnull,
                          "--rootdir", str(folder), str(folder / "test_one.py")],
                         capture_output=True, text=True, timeout=300, cwd=folder, env=full)
    return out.returncode, out.stdout + out.stderr


@pytest.fixture
def no_onnxruntime(tmp_path):
    """A PYTHONPATH folder whose ``onnxruntime`` fails to import, as if it were not installed."""
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "onnxruntime.py").write_text("raise ImportError('No module named onnxruntime (test shim)')\n")
    return str(shim)


def test_ci_run_fails_when_a_cross_check_dependency_is_missing(tmp_path, no_onnxruntime):
    code, text = run_pytest(tmp_path, {"CI": "1", "PYTHONPATH": no_onnxruntime})
    assert code != 0, text
    assert "onnxruntime" in text and "CI is set" in text


def test_without_ci_a_missing_dependency_only_skips(tmp_path, no_onnxruntime):
    code, text = run_pytest(tmp_path, {"PYTHONPATH": no_onnxruntime})
    assert code == 0, text
    assert "1 passed" in text


def test_ci_script_sets_ci_and_runs_make_test():
    lines = [x.strip() for x in (ROOT / ".ci" / "run").read_text().splitlines() if x.strip() and not x.startswith("#")]
    assert "export CI=1" in lines
    assert lines[-1] == "make test"
    assert [x for x in lines if x.startswith("make")] == ["make test"]
