"""Three engines, one model: the NumPy runtime, onnxruntime on the exported ONNX graph,
and the torch QTG, on the same inputs (real windows of the sample clips and random
contexts, batch 1 and 64). Pose vectors agree within 1e-4 in the model's units, relative
where a value is above 1 (quaternion components; the normalised root translation,
qtg_export.exporter.pose_difference), and global joint positions after forward
kinematics within 0.01 cm: pairwise on real windows, each with the float64 reference on
random ones (check_pair).

Runs on the shipped pair (qtg_runtime/models/qtg.npz + qtg.onnx) and on a fresh
export of a random model with a non-zero correction and the sine seam window.
Needs torch and onnxruntime; skipped with a reason without.
"""

import os

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the cross-check needs torch (pip install '.[train]')")
ort = pytest.importorskip("onnxruntime", reason="the cross-check needs onnxruntime (pip install '.[onnx]')")

import qtg_runtime  # noqa: E402
from qtg_export import cli, dataset, exporter  # noqa: E402
from qtg_runtime import model as rm  # noqa: E402

POSE_TOL = exporter.POSE_TOL  # on real windows, between every pair of engines
# On random contexts, against the float64 reference: five times that (exporter.RANDOM_POSE_TOL). A
# trained recurrence amplifies float32 rounding on input far from any motion (see the exporter); a
# wrong implementation is more than 100 times further (test_engines_are_not_trivially_equal).
RANDOM_POSE_TOL = exporter.RANDOM_POSE_TOL
POS_TOL_CM = 0.01  # joint positions, real windows; five times that on random ones (exporter.RANDOM_POS_TOL_CM)
RANDOM_POS_TOL_CM = 5 * POS_TOL_CM
SHIPPED = os.path.join(os.path.dirname(qtg_runtime.__file__), "models")


@pytest.fixture(scope="module")
def windows(sample_cache):
    """``{"real": (past, target), "random": (past, target)}``, 64 windows each."""
    w = dataset.load(sample_cache).windows(None, stride=10)
    w = w[np.arange(64) % len(w)]
    return {"real": (np.ascontiguousarray(w[:, :2]), np.ascontiguousarray(w[:, -2:])),
            "random": exporter.random_windows(64, w.shape[-1], seed=1)}


@pytest.fixture(scope="module")
def random_pair(sample_cache, tmp_path_factory):
    """A random QTG (sine window, non-zero correction) exported with ``qtg export``."""
    from test_export import make_checkpoint

    ckpt, _ = make_checkpoint(dataset.load(sample_cache), seed=7, window="sine")
    tmp = tmp_path_factory.mktemp("pair")
    torch.save(ckpt, tmp / "c.pt")
    npz, onnx_path = tmp / "m.npz", tmp / "m.onnx"
    assert cli.main(["export", str(tmp / "c.pt"), "--npz", str(npz), "--onnx", str(onnx_path), "--no-check"]) == 0
    return str(npz), str(onnx_path)


def engines(npz, onnx_path):
    model = rm.load_model(npz)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(onnx_path, opts, providers=["CPUExecutionProvider"])
    tm = exporter.torch_from_npz(npz)

    def run_torch(p, t):
        with torch.inference_mode():
            return tm(torch.from_numpy(p), torch.from_numpy(t)).numpy()

    return model, {"numpy": model.run, "onnxruntime": lambda p, t: sess.run(None, {"past": p, "target": t})[0],
                   "torch": run_torch}


def check_pair(npz, onnx_path, windows):
    """On real windows every pair of the three engines agrees. On random contexts, far from
    any motion, a trained recurrence can amplify float32 rounding over 30 steps (the network
    shipped on 2026-12-17: numpy and torch 0.011 cm apart on one of these 64 windows, numpy
    0.002 cm and torch 0.010 cm from float64), so there each engine is held to the runtime's
    float64 reference (``Model.run_reference``) instead, at :data:`RANDOM_POSE_TOL`: a wrong
    implementation is far from it, rounding is not."""
    model, fns = engines(npz, onnx_path)
    norm = model.meta["normalisation"]
    worst = {}
    for kind, (past_all, target_all) in windows.items():
        for B in (1, 64):
            past, target = past_all[:B].copy(), target_all[:B].copy()
            outs = {k: np.asarray(f(past, target)) for k, f in fns.items()}
            for out in outs.values():
                assert out.shape == (B, 30, model.pose_size) and np.isfinite(out).all()
            if kind == "random":
                outs["float64"] = model.run_reference(past, target)
            against = "float64" if kind == "random" else None
            for pair, (dp, _, dg) in exporter.compare(outs, model.offsets, model.parents, norm["root_std"],
                                                        norm["root_mean"], against).items():
                worst[(kind, B, pair)] = (dp, dg)
                assert dp <= (RANDOM_POSE_TOL if kind == "random" else POSE_TOL), (kind, B, pair, dp)
                assert dg <= (RANDOM_POS_TOL_CM if kind == "random" else POS_TOL_CM), (kind, B, pair, dg)
    assert len(worst) == 2 * 2 * 3
    return worst


def test_shipped_engines_agree(windows):
    check_pair(os.path.join(SHIPPED, "qtg.npz"), os.path.join(SHIPPED, "qtg.onnx"), windows)


def test_random_export_engines_agree(random_pair, windows):
    check_pair(*random_pair, windows)


def test_engines_are_not_trivially_equal(random_pair, windows):
    """The comparison has teeth: a different model is far outside the tolerance."""
    npz, _ = random_pair
    a = rm.load_model(npz)
    b = rm.load_model(os.path.join(SHIPPED, "qtg.npz"))
    past, target = windows["real"]
    d, _ = exporter.pose_difference(a.run(past, target), b.run(past, target), a.meta["normalisation"]["root_std"])
    assert d > 100 * POSE_TOL


def test_pose_difference_is_relative_above_one():
    """Quaternion components absolute; the root normalised, and relative where its
    normalised value is above 1."""
    std, mean = np.array([10.0, 2.0, 50.0]), np.array([0.0, 90.0, 0.0])
    a = np.zeros((1, 1, 7))
    a[..., :3], a[..., 3] = mean, 1.0
    b = a.copy()
    b[..., 4] = 3e-4  # a quaternion component
    assert exporter.pose_difference(a, b, std, mean) == pytest.approx((3e-4, 0.0))
    b = a.copy()
    b[..., 1] += 2e-3  # 1e-3 in normalised units, at the mean: absolute
    assert exporter.pose_difference(a, b, std, mean) == pytest.approx((1e-3, 2e-3))
    far = a.copy()
    far[..., 1] = 90.0 - 24.0  # normalised -12
    moved = far.copy()
    moved[..., 1] += 2e-3  # 1e-3 normalised, 1e-3 / 12 relative
    assert exporter.pose_difference(far, moved, std, mean) == pytest.approx((1e-3 / 12, 2e-3), rel=1e-6)


def test_fk_difference_is_measured_in_cm(windows):
    """exporter.global_positions is the sample skeleton's FK: moving the root by 1 cm
    moves every joint by 1 cm."""
    model = rm.load_model(os.path.join(SHIPPED, "qtg.npz"))
    pose = windows["real"][0][:2].astype(np.float64)
    moved = pose.copy()
    moved[..., 0] += 1.0
    d = np.linalg.norm(exporter.global_positions(moved, model.offsets, model.parents)
                       - exporter.global_positions(pose, model.offsets, model.parents), axis=-1)
    np.testing.assert_allclose(d, 1.0, atol=1e-9)


def test_compare_against_one_engine(windows):
    """``against``: only the pairs with that engine, each with the figures the full
    comparison gives it; an engine not there is a ValueError naming it."""
    model = rm.load_model(os.path.join(SHIPPED, "qtg.npz"))
    past, target = windows["real"]
    base = model.run(past[:2], target[:2]).astype(np.float64)
    outs = {"a": base, "b": base + 1e-3, "ref": base + 3e-3}
    norm = model.meta["normalisation"]
    full = exporter.compare(outs, model.offsets, model.parents, norm["root_std"], norm["root_mean"])
    assert list(full) == ["a vs b", "a vs ref", "b vs ref"]
    some = exporter.compare(outs, model.offsets, model.parents, norm["root_std"], norm["root_mean"], "ref")
    assert list(some) == ["a vs ref", "b vs ref"]
    assert some == {k: full[k] for k in some}
    assert some["a vs ref"][0] > some["b vs ref"][0] > 0
    with pytest.raises(ValueError, match="'float64' is not one of the engines"):
        exporter.compare(outs, model.offsets, model.parents, norm["root_std"], norm["root_mean"], "float64")


def test_qtg_check_command(random_pair, capsys):
    npz, onnx_path = random_pair
    assert cli.main(["check", npz, onnx_path]) == 0
    out = capsys.readouterr().out
    assert "numpy vs onnxruntime" in out and "numpy vs torch" in out and "real B=64" in out
    # Other lengths: on the real windows, NumPy and torch each against the float64 reference.
    for n in exporter.CHECK_LENGTHS:
        for pair in ("numpy vs torch", "numpy vs float64", "torch vs float64"):
            assert f"real B=4 N={n}" in out and any(line.startswith(f"real B=4 N={n}") and pair in line
                                                    for line in out.splitlines()), (n, pair)
    assert "random B=4" not in out
    # Random contexts: each engine against the float64 reference, no float32 pair.
    random_rows = [line for line in out.splitlines() if line.startswith("random B=")]
    assert len(random_rows) == 2 * 3 and all(line.split()[4] == "float64" for line in random_rows), random_rows
    assert out.strip().splitlines()[-1].startswith("OK")


def test_check_lengths_fall_back_to_random_windows_without_real_ones(random_pair, monkeypatch):
    """A model whose skeleton the bundled sample does not fit, checked without --data: the
    other lengths run on random windows (the only ones there are)."""
    npz, onnx_path = random_pair
    monkeypatch.setattr(exporter, "_sample_fits", lambda model: False)
    report = exporter.crosscheck(npz, onnx_path)
    cases = {case for case, *_ in report["rows"]}
    assert {f"random B=4 N={n}" for n in exporter.CHECK_LENGTHS} <= cases
    assert not any(case.startswith("real") for case in cases) and "real windows" in report["skipped"]


def test_qtg_check_catches_a_mismatched_pair(random_pair, capsys):
    npz, _ = random_pair
    assert cli.main(["check", npz, os.path.join(SHIPPED, "qtg.onnx")]) == 1
    assert "FAILED" in capsys.readouterr().out
    # The random-context rows catch it too, against float64, at their wider tolerance.
    report = exporter.crosscheck(npz, os.path.join(SHIPPED, "qtg.onnx"))
    rows = [(dp, dg) for case, pair, dp, _, dg in report["rows"] if case == "random B=64" and pair == "onnxruntime vs float64"]
    assert max(dp for dp, _ in rows) > 10 * exporter.RANDOM_POSE_TOL, rows
    assert max(dg for _, dg in rows) > 10 * exporter.RANDOM_POS_TOL_CM, rows


def test_pose_tolerance_by_case():
    assert exporter.pose_tolerance("random B=64") == exporter.RANDOM_POSE_TOL == 5 * exporter.POSE_TOL
    assert exporter.pose_tolerance("real B=1") == exporter.pose_tolerance("real B=4 N=60") == exporter.POSE_TOL
    assert exporter.position_tolerance("random B=1") == exporter.RANDOM_POS_TOL_CM == 5 * exporter.POS_TOL_CM
    assert exporter.position_tolerance("real B=64") == exporter.position_tolerance("real B=4 N=10") == POS_TOL_CM


def test_qtg_check_missing_file(tmp_path, capsys):
    assert cli.main(["check", str(tmp_path / "a.npz"), str(tmp_path / "a.onnx")]) == 2
    assert "no such file" in capsys.readouterr().err
