"""The safety gate and variable lengths: the same numbers in torch, the NumPy runtime
(fast and reference) and ONNX; gate 0 is interpolation; calibration end to end."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import qtg_runtime  # noqa: E402
from qtg_export import calibration, checkpoint, dataset, exporter, train  # noqa: E402
from qtg_export.model import QTG, interpolation_line  # noqa: E402
from qtg_runtime import baselines, form, quat, space  # noqa: E402
from qtg_runtime import model as rm  # noqa: E402


def gated_torch_model(seed=0, D=87, **kw):
    """A QTG with random weights everywhere (the decoder's last layer and the gate
    included), so every term of the output is exercised."""
    torch.manual_seed(seed)
    model = QTG(D, latent=16, hidden=32, gru=24, window="sine", gate=True, root_mean=np.array([1.0, 90.0, 20.0]),
                root_std=np.array([10.0, 3.0, 50.0]), **kw)
    with torch.no_grad():
        for p in model.decoder[-1].parameters():
            p.normal_(std=0.05)
        model.gate_weight.normal_(std=0.5)
        model.gate_bias.fill_(0.3)
        model.code_mean.normal_(std=0.1)
        model.code_std.uniform_(0.5, 2.0)
    return model.eval()


def npz_of(model, tmp_path):
    weights = {k: v.numpy() for k, v in model.state_dict().items()}
    J = (model.config["pose_size"] - 3) // 4
    meta = dict(kind="qtg", feedback="latent", model_config=model.config, transition_length=model.transition, fps=30.0,
                normalisation=dict(root_mean=[float(x) for x in model.norm.mean[:3]],
                                   root_std=[float(x) for x in model.norm.std[:3]]),
                skeleton=dict(names=[f"j{i}" for i in range(J)], parents=[-1] + list(range(J - 1)),
                              offsets=[[0.0, 10.0, 0.0]] * J), license="test", attribution="test")
    path = tmp_path / "gated.npz"
    rm.save(path, weights, meta)
    return path


def test_gate_features_agree_in_numpy_and_torch():
    model = gated_torch_model()
    past, target = exporter.random_windows(6, 87, seed=1)
    context = torch.cat([torch.from_numpy(past), torch.from_numpy(target)], dim=1)
    norm = model.norm(context)
    codes = model.encoder(norm)
    corr = torch.randn(6, 12, 87) * 0.1
    got = model.gate_features(norm, corr, codes, 12).detach().numpy()
    std = model.norm.std.numpy()
    want = form.gate_features(context.numpy(), corr.numpy() * std, codes.detach().numpy(), std[:3],
                              model.code_mean.numpy(), model.code_std.numpy(), model.time_scale)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_interpolation_line_agrees_in_numpy_and_torch():
    past, target = exporter.random_windows(4, 87, seed=2)
    context = np.concatenate([past, target], axis=1).astype(np.float64)
    for n in (1, 9, 60):
        a = interpolation_line(torch.from_numpy(context), n).numpy()
        np.testing.assert_allclose(a, form.interpolation_line(context, n), atol=1e-12)


@pytest.mark.parametrize("n", [1, 10, 30, 60])
def test_gated_model_is_the_same_in_torch_and_numpy(tmp_path, n):
    model = gated_torch_model()
    m = rm.load_model(npz_of(model, tmp_path))
    past, target = exporter.random_windows(70, 87, seed=3)  # 70: across the runtime's chunk of 64
    with torch.no_grad():
        ref, ref_gate = model(torch.from_numpy(past), torch.from_numpy(target), length=n, return_confidence=True)
    out, gate = m.run(past, target, length=n, return_confidence=True)
    slow, slow_gate = m.run_reference(past, target, length=n, return_confidence=True)
    assert 0.05 < float(gate.min()) and float(gate.max()) < 0.999  # the gate is really in play
    np.testing.assert_allclose(gate, ref_gate.numpy(), atol=1e-5)
    np.testing.assert_allclose(slow_gate, ref_gate.numpy(), atol=1e-5)
    np.testing.assert_allclose(out, ref.numpy(), atol=2e-4, rtol=1e-5)
    np.testing.assert_allclose(slow, ref.numpy(), atol=2e-4, rtol=1e-5)
    one, one_gate = m.run(past[:1], target[:1], length=n, return_confidence=True)  # batch 1 has its own path
    np.testing.assert_allclose(one, out[:1], atol=2e-5, rtol=1e-5)
    np.testing.assert_allclose(one_gate, gate[:1], atol=1e-6)


def edge_windows():
    """Random windows whose past1 and target0 hold, in window 0, equal rotations (joints
    0-3, the slerp's theta = 0) and opposite quaternions (joint 4, dot -1: not model
    space, where target0 is signed nearest past1; the line's weights are then linear)."""
    past, target = exporter.random_windows(6, 87, seed=11)
    q_past, q_target = past[:, 1, 3:].reshape(6, 21, 4), target[:, 0, 3:].reshape(6, 21, 4)
    q_target[0, :4] = q_past[0, :4]
    q_past[0, 4], q_target[0, 4] = 0.5, -0.5
    return past, target


@pytest.mark.parametrize("n", [2, 8, 30])
def test_the_line_at_equal_and_opposite_rotations_is_the_reference(tmp_path, n):
    """The fast path's gate and interpolation line at theta = 0 and at dot -1, at batch 1
    and above, with the gate in play; and with the gate shut, the line itself: equal
    rotations stay put, opposite ones give the linear weights' (1 - 2 s) q_a, normalised
    (lengths without a frame at s = 1/2, where that is 0)."""
    past, target = edge_windows()
    model = gated_torch_model()
    m = rm.load_model(npz_of(model, tmp_path))
    out, gate = m.run(past, target, length=n, return_confidence=True)
    ref, ref_gate = m.run_reference(past, target, length=n, return_confidence=True)
    assert 0.05 < float(gate[0]) < 0.999
    np.testing.assert_allclose(gate, ref_gate, atol=1e-5)
    np.testing.assert_allclose(out, ref, atol=2e-4, rtol=1e-5)
    one, one_gate = m.run(past[:1], target[:1], length=n, return_confidence=True)
    np.testing.assert_allclose(one, ref[:1], atol=2e-4, rtol=1e-5)
    np.testing.assert_allclose(one_gate, ref_gate[:1], atol=1e-5)
    with torch.no_grad():
        model.gate_weight.zero_()
        model.gate_bias.fill_(-60.0)
    shut = rm.load_model(npz_of(model, tmp_path))
    for B in (1, 6):
        line = shut.run(past[:B], target[:B], length=n)[0, :, 3:].reshape(n, 21, 4)
        np.testing.assert_allclose(line[:, :4], np.broadcast_to(past[0, 1, 3:19].reshape(4, 4), (n, 4, 4)), atol=1e-6)
        s = np.arange(1, n + 1) / (n + 1)
        np.testing.assert_allclose(line[:, 4], np.sign(1 - 2 * s)[:, None] * np.full(4, 0.5), atol=1e-6)


def test_onnx_graphs_of_a_gated_model_match_the_runtime(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    model = gated_torch_model()
    m = rm.load_model(npz_of(model, tmp_path))
    past, target = exporter.random_windows(5, 87, seed=4)
    for n in (12, 30):
        path = exporter.export_onnx(model, tmp_path / f"g-{n}.onnx", m.meta, length=n)
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        out, conf = sess.run(None, {"past": past, "target": target})
        ref, gate = m.run(past, target, length=n, return_confidence=True)
        assert out.shape == (5, n, 87) and conf.shape == (5,)
        np.testing.assert_allclose(out, ref, atol=2e-4, rtol=1e-5)
        np.testing.assert_allclose(conf, gate, atol=1e-5)
        assert exporter.onnx_meta(path)["onnx_length"] == n


def test_gate_zero_is_interpolation_exactly(tmp_path):
    """A gate shut (bias -60) gives the classical interpolation, at every length."""
    model = gated_torch_model()
    with torch.no_grad():
        model.gate_weight.zero_()
        model.gate_bias.fill_(-60.0)
    m = rm.load_model(npz_of(model, tmp_path))
    rng = np.random.default_rng(5)
    pr = rng.normal(size=(4, 2, 3)) * 20
    tr = pr + rng.normal(size=(4, 2, 3)) * 40
    qp = rng.normal(size=(4, 2, 21, 4))
    qt = qp + rng.normal(size=(4, 2, 21, 4)) * 0.3
    for n in (1, 8, 30, 60):
        root, rot, conf = m.generate_transition(pr, qp, tr, qt, length=n, return_confidence=True)
        b_root, b_rot = baselines.interpolation(pr, qp, tr, qt, length=n)
        assert np.all(conf < 1e-20)
        np.testing.assert_allclose(root, b_root, atol=1e-4)
        np.testing.assert_allclose(np.abs(np.sum(rot * b_rot, axis=-1)), 1.0, atol=1e-6)


def test_a_model_without_a_gate_reports_full_confidence():
    m = qtg_runtime.load_model()
    past, target = exporter.random_windows(3, m.pose_size, seed=6)
    _, conf = m.run(past, target, return_confidence=True)
    if not m.has_gate:
        np.testing.assert_array_equal(conf, np.ones(3, np.float32))
    else:
        assert np.all((conf >= 0) & (conf <= 1))


def test_calibration_end_to_end(sample_cache, tmp_path):
    """Train a few steps, calibrate (soft and hard), export: the weight file has the gate
    on, reports it, and its confidence is what torch computes."""
    run = tmp_path / "run"
    best = train.train(sample_cache, run, max_steps=3, latent=16, hidden=32, gru=24, batch=16, stride=10,
                       progress=False, val_max_windows=8)
    for hard in (False, True):
        out = tmp_path / f"gated-{hard}.pt"
        cal = calibration.calibrate(best, sample_cache, out, hard=hard, steps=5, max_windows=16, progress=False)
        assert cal["kind"] == ("hard" if hard else "soft") and len(cal["weight"]) == len(form.GATE_FEATURES)
        assert any(k.startswith("holdout/") for k in cal["per_kind"])
        ckpt = checkpoint.load(out)
        assert ckpt["model_config"]["gate"] is True
        weights, meta = exporter.weights_and_meta(ckpt, out)
        npz = tmp_path / f"gated-{hard}.npz"
        rm.save(npz, weights, meta)
        m = rm.load_model(npz)
        assert m.has_gate and json.loads(json.dumps(m.training["calibration"]))["kind"] == cal["kind"]
        past, target = exporter.random_windows(4, m.pose_size, seed=7)
        _, conf = m.run(past, target, return_confidence=True)
        with torch.no_grad():
            _, ref = checkpoint.build_model(ckpt)(torch.from_numpy(past), torch.from_numpy(target), return_confidence=True)
        np.testing.assert_allclose(conf, ref.numpy(), atol=1e-5)


@pytest.fixture(scope="module")
def tiny_run(sample_cache, tmp_path_factory):
    """A QTG trained two steps on the sample cache: its best.pt, model and dataset."""
    best = train.train(sample_cache, tmp_path_factory.mktemp("run"), max_steps=2, latent=16, hidden=32, gru=24, batch=16,
                       stride=10, progress=False, val_max_windows=8)
    return best, checkpoint.load_model(best), dataset.load(sample_cache)


def test_calibration_on_reversed_held_out_windows(sample_cache, tiny_run, tmp_path):
    """--reversed-holdout: the held-out windows played backwards are cases too, and their
    truth and interpolation are those of the reversed clips."""
    best, model, ds = tiny_run
    n = 10
    rng = np.random.default_rng(0)
    forward = calibration.Cases(model, ds, "holdout", n, 10, 64, rng)
    backward = calibration.Cases(model, ds, "holdout", n, 10, 64, np.random.default_rng(0), transform="reverse")
    assert backward.split == "holdout reversed" and len(backward) == len(forward) > 0
    index = ds.window_index("holdout", 10, n)
    pos, rot = (a[:, ::-1] for a in ds.world_windows(index, n))
    pos, rot, _, _ = space.relativise(pos, rot)
    want = space.pack(pos, rot)[:, space.PAST:-space.TARGET]
    np.testing.assert_allclose(backward.truth.numpy(), want, atol=1e-5)
    assert not np.allclose(forward.truth.numpy(), want, atol=1e-2)
    cal = calibration.calibrate(best, sample_cache, tmp_path / "gated.pt", steps=2, max_windows=16, progress=False,
                                reversed_holdout=True)
    assert "holdout reversed" in cal["splits"] and any(k.startswith("holdout reversed/") for k in cal["per_kind"])


def test_calibration_on_held_out_windows_with_posture_offsets(sample_cache, tiny_run, tmp_path):
    """--posture-holdout: the held-out windows with posture offsets are cases too: the same
    windows, some joints turned by a constant rotation over all their frames."""
    best, model, ds = tiny_run
    n = 10
    plain = calibration.Cases(model, ds, "holdout", n, 10, 64, np.random.default_rng(0))
    bent = calibration.Cases(model, ds, "holdout", n, 10, 64, np.random.default_rng(0), transform="posture")
    assert bent.split == "holdout with posture offsets" and len(bent) == len(plain) > 0
    a, b = (space.unpack(c.truth.double().numpy())[1] for c in (plain, bent))  # (N, n, J, 4)
    turn = quat.mul_inv(b[:, :, 1:], a[:, :, 1:])
    moved = np.abs(np.abs(np.sum(a[:, :, 1:] * b[:, :, 1:], axis=-1)) - 1).max(axis=1) > 1e-4  # (N, J - 1)
    assert 0.1 < moved.mean() < 0.4
    # Each moved joint's change is one rotation, the same on every frame (in its parent's frame or its own).
    same = lambda q: np.abs(np.abs(np.sum(q * q[:, :1], axis=-1)) - 1).max(axis=1) < 1e-4  # noqa: E731
    own = quat.inv_mul(a[:, :, 1:], b[:, :, 1:])
    assert (same(turn) | same(own))[moved].all()
    with pytest.raises(ValueError, match="transform 'sideways'"):
        calibration.Cases(model, ds, "holdout", n, 10, 64, np.random.default_rng(0), transform="sideways")
    cal = calibration.calibrate(best, sample_cache, tmp_path / "gated.pt", steps=2, max_windows=16, progress=False,
                                posture_holdout=True)
    assert "holdout with posture offsets" in cal["splits"]


def test_the_gate_can_be_turned_off_at_load(tmp_path):
    """load_model(path, gate=False): the full correction, as the model without a gate."""
    model = gated_torch_model()
    path = npz_of(model, tmp_path)
    past, target = exporter.random_windows(5, 87, seed=8)
    off = rm.load_model(path, gate=False)
    out, conf = off.run(past, target, return_confidence=True)
    model.use_gate = False
    with torch.no_grad():
        ref = model(torch.from_numpy(past), torch.from_numpy(target)).numpy()
    np.testing.assert_array_equal(conf, np.ones(5, np.float32))
    np.testing.assert_allclose(out, ref, atol=2e-4, rtol=1e-5)
    on = rm.load_model(path).run(past, target)
    assert np.abs(on - out).max() > 1e-3  # the gate did something when on


def test_top_level_generate_transition_passes_its_options():
    pr, tr = np.zeros((2, 3)), np.array([[0.0, 0.0, 50.0], [0.0, 0.0, 52.0]])
    q = np.tile([1.0, 0.0, 0.0, 0.0], (2, 21, 1))
    root, rot, conf = qtg_runtime.generate_transition(pr, q, tr, q, length=7, return_confidence=True, plant_feet=False)
    assert root.shape == (7, 3) and rot.shape == (7, 21, 4) and conf.shape == ()
