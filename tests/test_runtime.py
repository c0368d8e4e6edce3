"""The NumPy runtime (qtg_runtime.model): the fast path against the plain reference
and hand-computed cases, world-space conversions against qtg_runtime.space,
invariances, input validation, the weight file's checks, and thread safety.

Only numpy is needed (the torch / onnxruntime comparisons are in test_crosscheck.py).
Pose differences are compared in the model's units: quaternion components as they
are, the root translation over its scale (model_units; qtg_export.exporter.pose_difference
reads the engines' differences the same way).
"""

import json
import math
import os
import pathlib
import subprocess
import sys
import threading
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import qtg_runtime
from qtg_runtime import model as rm
from qtg_runtime import feet, form, quat, space

FAST_TOL = 1e-5  # fast path vs float64 reference, model units


def model_units(a, b, model):
    """Largest difference of two pose arrays ``(..., D)``: quaternion components as they
    are, the root translation over its scale, the larger of root_std and the value's
    own magnitude (float32 holds 7 significant digits: a root 89 cm above the floor,
    whose height has a std of 2.8 cm, is only resolved to 3e-6 of that std)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = np.abs(a - b)
    std = np.asarray(model.meta["normalisation"]["root_std"])
    scale = np.maximum(std, np.abs(b[..., :3]))
    return max(float(d[..., 3:].max(initial=0.0)), float((d[..., :3] / scale).max(initial=0.0)))


def random_weights(cfg, rng, scale=1.0):
    """Every array of a weight file, random (a plain NumPy stand-in for a trained QTG)."""
    w = {}
    for name, shape in rm.weight_shapes(cfg).items():
        fan_in = shape[1] if len(shape) == 2 else 16
        w[name] = (rng.normal(size=shape) * scale / np.sqrt(fan_in)).astype(np.float32)
    D = cfg["pose_size"]
    w["norm.mean"] = np.zeros(D, np.float32)
    w["norm.std"] = np.ones(D, np.float32)
    w["norm.mean"][:3] = [4.0, 89.0, 81.0]
    w["norm.std"][:3] = [13.8, 2.8, 67.4]
    w["code_std"] = np.abs(w["code_std"]) + 0.5  # positive, like the statistics of real codes
    return w


def random_meta(cfg, mean, std):
    J = (cfg["pose_size"] - 3) // 4
    return dict(kind="qtg", feedback="latent", model_config=cfg, transition_length=cfg["transition"], fps=30.0,
                normalisation=dict(root_mean=[float(x) for x in mean[:3]], root_std=[float(x) for x in std[:3]]),
                skeleton=dict(names=[f"j{i}" for i in range(J)], parents=[-1] + list(range(J - 1)),
                              offsets=[[0.0, 10.0, 0.0]] * J),
                license="test", attribution="test")


def make_model(tmp_path, cfg, seed=0, scale=1.0, edit=None):
    rng = np.random.default_rng(seed)
    w = random_weights(cfg, rng, scale)
    if edit:
        edit(w)
    path = tmp_path / f"model-{seed}.npz"
    rm.save(path, w, random_meta(cfg, w["norm.mean"], w["norm.std"]))
    return rm.load_model(path)


def random_context(n, D, rng):
    """Pose-like model-space context ``(n, 4, D)``: roots of tens of cm, near-identity unit quaternions."""
    J = (D - 3) // 4
    ctx = np.empty((n, 4, D), np.float32)
    ctx[..., :3] = rng.normal([0.0, 90.0, 50.0], [20.0, 5.0, 60.0], size=(n, 4, 3))
    q = rng.normal(size=(n, 4, J, 4)) * 0.3
    q[..., 0] += 1.0
    ctx[..., 3:] = (q / np.linalg.norm(q, axis=-1, keepdims=True)).reshape(n, 4, 4 * J)
    return ctx


@pytest.fixture(scope="module")
def model():
    return qtg_runtime.load_model()


@pytest.fixture(scope="module")
def sample(sample_cache):
    """Real model-space windows ``(N, 34, D)`` and world windows of the sample clips."""
    from qtg_export import dataset

    ds = dataset.load(sample_cache)
    index = ds.window_index(None, stride=10)
    root, rot = ds.world_windows(index)
    return ds.windows(None, index=index), root, rot


def context_of(windows):
    return np.concatenate([windows[:, :2], windows[:, -2:]], axis=1)


# ----------------------------------------------------------------------------- shipped model

def test_load_shipped_model(model):
    meta = model.meta
    assert model.path.endswith("qtg.npz")
    assert model.pose_size == 3 + 4 * len(model.joint_names) == 87
    assert model.transition_length == 30 and model.fps == 30.0
    assert model.joint_names[0] == "Hips" and len(model.joint_names) == 21
    assert model.parents.shape == (21,) and model.parents[0] == -1 and (model.parents[1:] < np.arange(1, 21)).all()
    assert model.offsets.shape == (21, 3) and np.isfinite(model.offsets).all()
    assert "CC BY-NC" in model.license and "Bandai Namco" in model.attribution
    assert meta["format_version"] == rm.FORMAT_VERSION and meta["feedback"] == "latent"
    assert model.sha256 == rm.weights_hash(model.weights)
    assert "epoch" in model.training
    assert qtg_runtime.default_model() is qtg_runtime.default_model()


def test_fast_matches_reference_on_real_windows(model, sample):
    windows = sample[0]
    ctx = context_of(windows)
    for B in (1, 2, 5, 64, 130):  # 130: chunks of 64, 64 and 2
        c = ctx[np.arange(B) % len(ctx)]
        fast = model.run(c[:, :2], c[:, 2:])
        ref = model.run_reference(c[:, :2], c[:, 2:])
        assert fast.shape == (B, 30, 87) and fast.dtype == np.float32
        assert model_units(fast, ref, model) < FAST_TOL, B


def test_batch_items_are_independent(model, sample):
    """A window gives the same transition alone, in a batch, and across chunk boundaries."""
    ctx = context_of(sample[0])
    big = np.concatenate([ctx] * 3)[:150]  # 150 windows: chunks of 64, 64, 22
    out = model.run(big[:, :2], big[:, 2:])
    for i in (0, 63, 64, 100, 149):
        alone = model.run(big[i:i + 1, :2], big[i:i + 1, 2:])[0]
        assert model_units(out[i], alone, model) < FAST_TOL


def test_output_quaternions_are_unit(model, sample):
    ctx = context_of(sample[0])[:8]
    out = model.run(ctx[:, :2], ctx[:, 2:])
    q = out[..., 3:].reshape(8, 30, -1, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)


def test_untrained_correction_gives_the_blend(model, sample):
    """With the decoder's last layer at zero (an untrained model), the output is the
    classical blend of the context, computed here directly from the blend matrix."""
    w = dict(model.weights)
    w["decoder.2.weight"] = np.zeros_like(w["decoder.2.weight"])
    w["decoder.2.bias"] = np.zeros_like(w["decoder.2.bias"])
    meta = dict(model.meta, weights_sha256=rm.weights_hash(w))
    m0 = rm.Model(w, meta, gate=False)  # the gate would move it towards interpolation (tests/test_gate.py)
    ctx = context_of(sample[0])[:16].astype(np.float64)
    blend = form.blend_matrix(model.config["base"], 30)
    mean = np.asarray(w["norm.mean"], np.float64)
    expect = np.einsum("tk,bkd->btd", blend, ctx) + (1.0 - blend.sum(1))[:, None] * mean
    q = expect[..., 3:].reshape(16, 30, -1, 4)
    expect[..., 3:] = (q / np.linalg.norm(q, axis=-1, keepdims=True)).reshape(16, 30, -1)
    out = m0.run(ctx[:, :2], ctx[:, 2:])
    assert model_units(out, expect, model) < 1e-5


# ----------------------------------------------------------------------------- random models

CONFIGS = [
    dict(pose_size=87, latent=48, hidden=192, gru=96, base="hermite", transition=30, window="sine", time_scale=30, gate=True),
    dict(pose_size=87, latent=48, hidden=192, gru=96, base="lerp", transition=30, window="none", time_scale=30, gate=False),
    dict(pose_size=87, latent=48, hidden=192, gru=96, base="none", transition=30, window="none", time_scale=30, gate=False),
    dict(pose_size=23, latent=16, hidden=40, gru=24, base="hermite", transition=7, window="none", time_scale=10, gate=True),
    dict(pose_size=11, latent=8, hidden=12, gru=8, base="lerp", transition=2, window="sine", time_scale=2, gate=False),
]


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: f"D{c['pose_size']}-L{c['latent']}-G{c['gru']}-{c['base']}-T{c['transition']}")
def test_fast_matches_reference_on_random_models(tmp_path, cfg):
    # Weights at half the usual init scale: at full scale a random GRU is chaotic
    # enough that float32 itself (torch's forward included) is 2e-5 from float64.
    m = make_model(tmp_path, cfg, seed=1, scale=0.5)
    rng = np.random.default_rng(2)
    for B in (1, 3, 70):
        ctx = random_context(B, cfg["pose_size"], rng)
        for n in (None, 1, 13, 60):
            fast, gate = m.run(ctx[:, :2], ctx[:, 2:], length=n, return_confidence=True)
            ref, ref_gate = m.run_reference(ctx[:, :2], ctx[:, 2:], length=n, return_confidence=True)
            assert fast.shape == (B, n or cfg["transition"], cfg["pose_size"]) and gate.shape == (B,)
            assert model_units(fast, ref, m) < FAST_TOL, (B, n)
            np.testing.assert_allclose(gate, ref_gate, atol=1e-5)
            if cfg["gate"]:  # random gate weights: the gate is somewhere inside (0, 1), not pinned at 1
                assert (gate < 0.999).any() and (gate > 0.001).all(), gate
            else:
                assert (gate == 1.0).all()


def test_saturated_gates_are_exact_and_quiet(tmp_path):
    """Gate biases of +-1000 drive the sigmoid arguments far past exp's float32 range:
    the fast path's exp(-a) overflows to inf (sigmoid 0) or underflows to 0 (sigmoid 1)
    by design, which must stay silent (even under errstate raise) and exact."""
    cfg = CONFIGS[0]
    G = cfg["gru"]

    def pin_gates(w):
        rng = np.random.default_rng(5)
        w["gru.bias_ih"][:2 * G] = rng.choice([-1000.0, 1000.0], size=2 * G)

    m = make_model(tmp_path, cfg, seed=3, scale=0.5, edit=pin_gates)
    for B in (1, 3):
        ctx = random_context(B, 87, np.random.default_rng(4))
        with np.errstate(all="raise"):
            fast = m.run(ctx[:, :2], ctx[:, 2:])
        assert np.isfinite(fast).all()
        assert model_units(fast, m.run_reference(ctx[:, :2], ctx[:, 2:]), m) < FAST_TOL


def test_empty_batch(model):
    out = model.run(np.zeros((0, 2, 87)), np.zeros((0, 2, 87)))
    assert out.shape == (0, 30, 87)
    root, rot = model.generate_transition(np.zeros((0, 2, 3)), np.zeros((0, 2, 21, 4)), np.zeros((0, 2, 3)),
                                          np.zeros((0, 2, 21, 4)))
    assert root.shape == (0, 30, 3) and rot.shape == (0, 30, 21, 4)


def test_run_accepts_lists_and_float64(model, sample):
    c = context_of(sample[0])[:2]
    a = model.run(c[:, :2], c[:, 2:])
    b = model.run(c[:, :2].astype(np.float64).tolist(), c[:, 2:].astype(np.float64))
    np.testing.assert_array_equal(a, b)
    lead = model.run(c[None, :, :2], c[None, :, 2:])
    assert lead.shape == (1, 2, 30, 87)
    np.testing.assert_array_equal(lead[0], a)


# ----------------------------------------------------------------------------- world space

def world_context(root, rot, idx=slice(None)):
    """The 4 world-space context frames of world windows (N, 34, ...)."""
    r = np.concatenate([root[idx, :2], root[idx, -2:]], axis=1)
    q = np.concatenate([rot[idx, :2], rot[idx, -2:]], axis=1)
    return r[:, :2], q[:, :2], r[:, 2:], q[:, 2:]


def via_space(model, pr, qp, tr, qt):
    """generate_transition spelled with qtg_runtime.space and model.run."""
    root = np.concatenate([pr, tr], axis=-2)
    rot = quat.normalize(np.concatenate([qp, qt], axis=-3))
    origin, heading = space.reference(root[..., 0, :], rot[..., 0, 0, :])
    pos, rot = space.to_local(root, rot, origin, heading)
    ctx = space.pack(pos, space.canonical_signs(rot)).astype(np.float32)
    out = model.run(ctx[..., :2, :], ctx[..., 2:, :]).astype(np.float64)
    return space.to_world(*space.unpack(out), origin, heading)


def test_generate_matches_space_pipeline(model, sample):
    _, root, rot = sample
    args = world_context(root, rot)
    r, q = model.generate_transition(*args, plant_feet=False)  # the network's path (the clean-up: tests/test_feet.py)
    er, eq = via_space(model, *args)
    assert r.shape == er.shape and q.shape == eq.shape and r.dtype == np.float64
    np.testing.assert_allclose(r, er, atol=1e-9)
    np.testing.assert_allclose(q, eq, atol=1e-9)


def test_generate_continues_the_context(model, sample):
    """The trained model's first and last frames sit between the context frames:
    within a few cm of the last past / first target root."""
    _, root, rot = sample
    pr, qp, tr, qt = world_context(root, rot)
    r, _ = model.generate_transition(pr, qp, tr, qt)
    step = np.linalg.norm(pr[:, 1] - pr[:, 0], axis=-1)
    assert (np.linalg.norm(r[:, 0] - pr[:, 1], axis=-1) < 3 * step + 5.0).all()
    assert (np.linalg.norm(r[:, -1] - tr[:, 0], axis=-1) < 3 * step + 5.0).all()


def test_generate_single_and_leading_dims(model, sample):
    _, root, rot = sample
    args = world_context(root, rot, slice(0, 6))
    r, q = model.generate_transition(*args)
    r1, q1 = model.generate_transition(*(a[0] for a in args))
    assert r1.shape == (30, 3) and q1.shape == (30, 21, 4)
    np.testing.assert_allclose(r1, r[0], atol=1e-3)  # batch 1 and batch 6 take different float32 paths
    np.testing.assert_allclose(q1, q[0], atol=1e-5)
    r2, q2 = model.generate_transition(*(a.reshape((2, 3) + a.shape[1:]) for a in args))
    assert r2.shape == (2, 3, 30, 3) and q2.shape == (2, 3, 30, 21, 4)
    np.testing.assert_array_equal(r2.reshape(r.shape), r)


def test_generate_float32_in_float32_out(model, sample):
    _, root, rot = sample
    args = world_context(root, rot, slice(0, 3))
    r32, q32 = model.generate_transition(*(a.astype(np.float32) for a in args))
    r64, q64 = model.generate_transition(*args)
    assert r32.dtype == q32.dtype == np.float32 and r64.dtype == np.float64
    np.testing.assert_allclose(r32, r64, atol=2e-3)
    # Each call returns arrays of its own: a later call (other windows) leaves them as they were.
    assert len(root) >= 6
    kept = r32.copy(), q32.copy()
    model.generate_transition(*(a.astype(np.float32) for a in world_context(root, rot, slice(3, 6))))
    np.testing.assert_array_equal(r32, kept[0])
    np.testing.assert_array_equal(q32, kept[1])


def test_module_level_generate(model, sample):
    _, root, rot = sample
    args = world_context(root, rot, slice(0, 2))
    a = qtg_runtime.generate_transition(*args)
    b = qtg_runtime.generate_transition(*args, model=model)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_default_model_loaded_once_across_threads(monkeypatch):
    monkeypatch.setattr(qtg_runtime, "_default", None)
    got = []
    barrier = threading.Barrier(8)

    def work():
        barrier.wait()
        got.append(qtg_runtime.default_model())

    threads = [threading.Thread(target=work) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(got) == 8 and all(g is got[0] for g in got)


def rotation_difference(a, b):
    """Largest component difference of two quaternion arrays, each quaternion
    compared with the nearer of b and -b (they are one rotation)."""
    d = np.minimum(np.abs(a - b).max(axis=-1), np.abs(a + b).max(axis=-1))
    return float(d.max())


def yaw(angle):
    return np.array([np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0])


@settings(max_examples=20, deadline=None)
@given(angle=st.floats(-np.pi, np.pi), dx=st.floats(-1e3, 1e3), dz=st.floats(-1e3, 1e3), item=st.integers(0, 59))
def test_generate_is_equivariant_to_ground_moves(model, sample, angle, dx, dz, item):
    """Turning the whole input about +Y and sliding it on the ground turns and slides
    the output the same way (the model only sees the relativised context)."""
    _, root, rot = sample
    item = item % len(root)
    pr, qp, tr, qt = world_context(root, rot, slice(item, item + 1))
    h = yaw(angle)
    move = np.array([dx, 0.0, dz])

    def turn(r, q):
        q = q.copy()
        q[..., 0, :] = quat.mul(h, q[..., 0, :])
        return quat.rotate(h, r) + move, q

    r0, q0 = model.generate_transition(pr, qp, tr, qt)
    r1, q1 = model.generate_transition(*turn(pr, qp), *turn(tr, qt))
    er, eq = turn(r0, q0)
    np.testing.assert_allclose(r1, er, atol=2e-3)
    assert rotation_difference(q1, eq) < 2e-5


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_generate_ignores_quaternion_sign_and_scale(model, sample, seed):
    """q, -q and s q (s > 0) are one rotation: any mix of them gives the same transition."""
    _, root, rot = sample
    rng = np.random.default_rng(seed)
    item = int(rng.integers(len(root)))
    pr, qp, tr, qt = world_context(root, rot, slice(item, item + 1))
    r0, q0 = model.generate_transition(pr, qp, tr, qt)

    def scramble(q):
        sign = np.where(rng.random(q.shape[:-1] + (1,)) < 0.5, -1.0, 1.0)
        return q * sign * rng.uniform(0.2, 5.0, size=q.shape[:-1] + (1,))

    r1, q1 = model.generate_transition(pr, scramble(qp), tr, scramble(qt))
    np.testing.assert_allclose(r1, r0, atol=1e-4)
    np.testing.assert_allclose(q1, q0, atol=1e-5)


# ----------------------------------------------------------------------------- validation

def test_run_rejects_bad_input(model):
    good = np.zeros((1, 2, 87), np.float32)
    good[..., 3::4] = 1.0
    cases = [
        ((np.zeros((1, 2, 86)), good), "past: expected shape (B, 2, 87)"),
        ((good, np.zeros((1, 3, 87))), "target: expected shape (B, 2, 87)"),
        ((np.zeros((2, 87)), good), "past: expected shape"),
        ((good, np.zeros((2, 2, 87))), "leading (batch) dimensions differ"),
        ((good.astype(complex), good), "past: expected real numbers"),
        ((np.array([["a"]]), good), "past: expected"),
    ]
    for args, message in cases:
        with pytest.raises(ValueError) as e:
            model.run(*args)
        assert message in str(e.value), str(e.value)
    for bad in (np.nan, np.inf, -np.inf):
        x = good.copy()
        x[0, 1, 5] = bad
        with pytest.raises(ValueError, match=r"^past: NaN or inf at index \(0, 1, 5\)"):
            model.run(x, good)
        with pytest.raises(ValueError, match=r"^target: NaN or inf at index \(0, 1, 5\)"):
            model.run(good, x)


def test_generate_rejects_bad_input(model):
    J = 21
    pr, tr = np.zeros((2, 3)), np.ones((2, 3))
    q = np.zeros((2, J, 4))
    q[..., 0] = 1.0
    ok = (pr, q, tr, q)
    names = ["past_root", "past_rot", "target_root", "target_rot"]
    wrong = [np.zeros((2, 2)), np.zeros((2, J - 1, 4)), np.zeros((3, 3)), np.zeros((2, J, 3))]
    for i, (name, bad) in enumerate(zip(names, wrong)):
        args = list(ok)
        args[i] = bad
        with pytest.raises(ValueError, match=rf"^{name}: expected shape \(\.\.\., 2, "):
            model.generate_transition(*args)
    for i, name in enumerate(names):
        for value in (np.nan, np.inf):
            args = [a.copy() for a in ok]
            args[i].reshape(-1)[3] = value
            with pytest.raises(ValueError, match=rf"^{name}: NaN or inf at index"):
                model.generate_transition(*args)
    for i, name in ((1, "past_rot"), (3, "target_rot")):
        args = [a.copy() for a in ok]
        args[i][1, 5] = 0.0
        with pytest.raises(ValueError, match=rf"^{name}: zero-norm quaternion at frame 1, joint 5 \(Shoulder_L\)"):
            model.generate_transition(*args)
    with pytest.raises(ValueError, match="target_root: leading .batch. dimensions"):
        model.generate_transition(pr[None], q[None], np.stack([tr, tr]), np.stack([q, q]))
    with pytest.raises(ValueError, match="past_root: expected real numbers"):
        model.generate_transition(pr.astype(object), q, tr, q)


def test_generate_refuses_far_roots_with_no_warning_first(model):
    """Finding 24: past_root * 1e300 printed 'RuntimeWarning: overflow encountered in cast'
    before the ValueError."""
    q = np.zeros((2, 21, 4))
    q[..., 0] = 1.0
    pr, tr = np.array([[1.0, 90.0, 0.0], [2.0, 90.0, 1.0]]), np.array([[3.0, 90.0, 50.0], [4.0, 90.0, 52.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=r"^past_root: frame 0 is 9e\+301 cm from the first past frame's ground point"):
            model.generate_transition(pr * 1e300, q, tr, q)
        with pytest.raises(ValueError, match=r"^target_root: frame 1 is 1\.7e\+308 cm"):
            model.generate_transition(pr, q, tr * [1.0, 1.0, 1.0] + [[0, 0, 0], [0, 0, 1.7e308]], q)
        opposite = np.array([[1.7e308, 90.0, 0.0], [-1.7e308, 90.0, 0.0]])  # 3.4e308 apart: beyond float64
        with pytest.raises(ValueError, match=r"^past_root: frame 1, batch item \(1,\) is .* cm"):
            model.generate_transition(np.stack([pr, opposite]), np.stack([q, q]), np.stack([tr, tr]), np.stack([q, q]))


def test_generate_names_a_ragged_list_and_refuses_a_path_for_a_model(model):
    """Finding 15: a ragged list gave NumPy's 'setting an array element with a sequence'
    naming no argument; model='x.npz' an AttributeError."""
    q = np.zeros((2, 21, 4))
    q[..., 0] = 1.0
    ragged = [q[0].tolist(), q[1, :20].tolist()]
    for k, name in ((1, "past_rot"), (3, "target_rot")):
        args = [np.zeros((2, 3)), q, np.ones((2, 3)), q]
        args[k] = ragged
        with pytest.raises(ValueError, match=rf"^{name}: not an array of numbers"):
            model.generate_transition(*args)
        with pytest.raises(ValueError, match=rf"^{name}: not an array of numbers"):
            qtg_runtime.generate_transition(*args, model=model)
    for bad in ("x.npz", model.path, pathlib.Path(model.path), 5):
        with pytest.raises(ValueError, match=r"^model: expected a qtg_runtime\.Model .*load_model"):
            qtg_runtime.generate_transition(np.zeros((2, 3)), q, np.ones((2, 3)), q, model=bad)


def test_generate_normalises_non_unit_quaternions(model, sample):
    _, root, rot = sample
    pr, qp, tr, qt = world_context(root, rot, slice(0, 2))
    a = model.generate_transition(pr, qp, tr, qt)
    b = model.generate_transition(pr, qp * 3.0, tr, qt * 0.01)
    np.testing.assert_allclose(b[0], a[0], atol=1e-6)
    np.testing.assert_allclose(b[1], a[1], atol=1e-7)


# ----------------------------------------------------------------------------- weight file

def write_raw(path, arrays, meta):
    np.savez(path, **arrays, meta=np.array(json.dumps(meta)))
    return path


def test_weight_file_round_trip(tmp_path, model):
    path = tmp_path / "copy.npz"
    written = rm.save(path, model.weights, {k: v for k, v in model.meta.items() if k != "weights_sha256"})
    weights, meta = rm.read(path)
    assert meta == written and meta["weights_sha256"] == model.sha256
    assert set(weights) == set(model.weights)
    for k in weights:
        np.testing.assert_array_equal(weights[k], model.weights[k])
        assert weights[k].dtype == np.float32 and not weights[k].flags.writeable


@pytest.mark.parametrize("case, message", [
    ("version", "weight file format version 3; this runtime reads versions (1, 2)"),
    ("format", "not a QTG weight file (format 'something-else'"),
    ("missing", "missing weight arrays ['gru.weight_hh']"),
    ("extra", "unexpected arrays ['extra']"),
    ("shape", "array 'out.weight' has shape (48, {G1}), expected (48, {G})"),
    ("dtype", "array 'out.bias' has dtype float64, expected float32"),
    ("nan", "array 'out.bias' holds NaN or inf"),
    ("hash", "weights hash mismatch"),
    ("kind", "model kind 'rtn'; this runtime runs 'qtg'"),
    ("feedback", "feedback 'decoded'"),
    ("parents", "skeleton parents"),
    ("names", "skeleton names: expected 21 strings"),
    ("std", "normalisation['root_std'] must be positive"),
    ("norm", "disagree with meta['normalisation']"),
    ("fps_inf", "bad metadata: fps inf, expected a number from 1 to 1000"),
    ("fps_tiny", "bad metadata: fps 1e-300"),
    ("fps_bool", "bad metadata: fps True"),
    ("fps_string", "bad metadata: fps '30'"),
    ("duplicate_names", "bad metadata: skeleton names: ['Hips'] more than once"),
    ("empty_name", "bad metadata: skeleton names: expected 21 strings, not empty"),
    ("time_scale", "bad metadata: model_config['time_scale'] = 1000000000000000000000000000000"),
    ("time_scale_bool", "bad metadata: model_config['time_scale'] = True"),
    ("gate_int", "bad metadata: model_config['gate'] = 1"),
    ("size_bool", "bad metadata: model_config['latent'] = True"),
    ("version_float", "weight file format version 2.0;"),
    ("version_bool", "weight file format version True;"),
    ("nometa", "no 'meta' entry"),
    ("garbage", "not a QTG weight file (.npz)"),
    ("pickle", "not a QTG weight file (.npz)"),
])
def test_weight_file_errors(tmp_path, model, case, message):
    message = message.format(G=model.config["gru"], G1=model.config["gru"] - 1)
    arrays = {k: np.array(v) for k, v in model.weights.items()}
    meta = json.loads(json.dumps(model.meta))
    path = tmp_path / f"{case}.npz"
    if case == "version":
        meta["format_version"] = 3
    elif case == "format":
        meta["format"] = "something-else"
    elif case == "missing":
        del arrays["gru.weight_hh"]
    elif case == "extra":
        arrays["extra"] = np.zeros(3, np.float32)
    elif case == "shape":
        arrays["out.weight"] = arrays["out.weight"][:, :-1]  # (latent, gru - 1)
    elif case == "dtype":
        arrays["out.bias"] = arrays["out.bias"].astype(np.float64)
    elif case == "nan":
        arrays["out.bias"][0] = np.nan
    elif case == "hash":
        arrays["out.bias"][0] += 1e-3
    elif case == "kind":
        meta["kind"] = "rtn"
    elif case == "feedback":
        meta["feedback"] = "decoded"
    elif case == "parents":
        meta["skeleton"]["parents"][3] = 7
    elif case == "names":
        meta["skeleton"]["names"] = meta["skeleton"]["names"][:-1]
    elif case == "std":
        meta["normalisation"]["root_std"][1] = 0.0
    elif case == "norm":
        meta["normalisation"]["root_mean"][0] += 1.0
    elif case.startswith("fps_"):
        meta["fps"] = {"fps_inf": math.inf, "fps_tiny": 1e-300, "fps_bool": True, "fps_string": "30"}[case]
    elif case == "duplicate_names":
        meta["skeleton"]["names"] = ["Hips"] * len(meta["skeleton"]["names"])
    elif case == "empty_name":
        meta["skeleton"]["names"][4] = ""
    elif case.startswith("time_scale"):
        meta["model_config"]["time_scale"] = 10 ** 30 if case == "time_scale" else True
    elif case == "gate_int":
        meta["model_config"]["gate"] = 1
    elif case == "size_bool":
        meta["model_config"]["latent"] = True
    elif case.startswith("version_"):
        meta["format_version"] = 2.0 if case == "version_float" else True
    if case == "nometa":
        np.savez(path, **arrays)
    elif case == "garbage":
        path.write_bytes(b"this is not a zip file")
    elif case == "pickle":
        np.savez(path, meta=np.array([{"a": 1}], dtype=object))
    else:
        write_raw(path, arrays, meta)
    with pytest.raises(ValueError) as e:
        rm.load_model(path)
    assert str(path) in str(e.value) and message in str(e.value), str(e.value)


def test_weight_file_paths_of_every_kind(tmp_path, model):
    """Finding 15: load_model(b'/path') raised AttributeError ('bytes' object has no attribute
    'seek'); anything else that is no path, a ValueError naming it."""
    for path in (model.path, os.fsencode(model.path), pathlib.Path(model.path)):
        loaded = rm.load_model(path)
        assert loaded.sha256 == model.sha256 and loaded.path == model.path
    for bad in (5, 3.5, ["a.npz"]):
        with pytest.raises(ValueError, match=r"^model path: expected a file path \(str, bytes or os\.PathLike\)"):
            rm.load_model(bad)


def test_missing_weight_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such model file"):
        rm.load_model(tmp_path / "nothing.npz")


def test_fast_path_arrays_are_aligned(model, sample):
    """Every matrix and buffer of the fast path starts on a 64-byte boundary, at batch 1
    (which uses a private step matrix) and above."""
    windows, _, _ = sample
    ctx = context_of(windows)
    for B in (1, 5):
        model.run(ctx[:B, :2], ctx[:B, 2:])
        fold = model._fold_of(30)
        ws = model._workspace(fold, B)
        names = ["M", "buf", "centred", "a", "a_tmp", "e", "x0", "z", "h1", "h1_tmp", "y", "yy", "norm", "norm_j", "ext", "blend"] + (["one"] if B == 1 else [])
        arrays = {k: getattr(ws, k) for k in names}
        arrays.update({f"fold {k}": v for k, v in fold._asdict().items() if isinstance(v, np.ndarray) and k != "N0_base"})
        misaligned = {k: a.ctypes.data % rm._ALIGN for k, a in arrays.items() if a.ctypes.data % rm._ALIGN}
        assert not misaligned, (B, misaligned)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_heading_of_one_rotation_matches_the_batched_formula(seed):
    """The Python-float path for a single root rotation and the vectorised one agree,
    and both give the heading of qtg_runtime.space.reference."""
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((5, 4)) * rng.uniform(0.1, 10.0, size=(5, 1))
    batched = rm._heading_trig(q)
    single = np.concatenate([rm._heading_trig(q[i:i + 1]) for i in range(5)])
    np.testing.assert_allclose(single, batched, rtol=0, atol=1e-14)
    _, heading = space.reference(np.zeros((5, 3)), quat.normalize(q))  # (w, 0, y, 0): cos, sin of a/2
    np.testing.assert_allclose(np.abs(batched[:, [1, 3]]), np.abs(heading[:, [0, 2]]), atol=1e-12)


def test_einsum_vecdot_matches_numpy_vecdot():
    """The numpy < 2.0 fallback for np.vecdot gives the same numbers, broadcasting included."""
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal((5, 4, 21, 4)), rng.standard_normal((4, 1, 4))
    np.testing.assert_allclose(rm._einsum_vecdot(a, b), np.vecdot(a, b), rtol=1e-12)
    assert rm._einsum_vecdot(a, b).shape == (5, 4, 21)


# ----------------------------------------------------------------------------- threads

def test_threads_match_serial(model, sample):
    """8 threads at once on one model (batch 1, 3 and 70: cached and chunked
    buffers; run and generate_transition) give what a serial run gives."""
    windows, root, rot = sample
    ctx = context_of(windows)
    rng = np.random.default_rng(0)
    jobs = []
    for k in range(32):
        B = (1, 3, 70)[k % 3]
        idx = rng.integers(0, len(ctx), size=B)
        jobs.append(("run", ctx[idx]) if k % 2 == 0 else ("gen", world_context(root, rot, idx)))

    def do(job):
        kind, data = job
        if kind == "run":
            return model.run(data[:, :2], data[:, 2:])
        return np.concatenate([x.reshape(x.shape[0], 30, -1) for x in model.generate_transition(*data)], axis=-1)

    serial = [do(j) for j in jobs]
    results = [[None] * len(jobs) for _ in range(8)]
    barrier = threading.Barrier(8)

    def worker(t):
        barrier.wait()
        order = list(range(len(jobs)))
        np.random.default_rng(t).shuffle(order)
        for i in order:
            results[t][i] = do(jobs[i])

    threads = [threading.Thread(target=worker, args=(t,)) for t in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for t in range(8):
        for i in range(len(jobs)):
            np.testing.assert_allclose(results[t][i], serial[i], rtol=0, atol=1e-6)


# ----------------------------------------------------------------------------- numpy only

def test_runs_with_numpy_alone(sample_clips):
    """The documented call works where torch, onnx and onnxruntime cannot be imported."""
    code = f"""
import sys
for name in ("torch", "onnx", "onnxruntime", "qtg_export"):
    sys.modules[name] = None  # any import of them now fails
import numpy as np
import qtg_runtime as q
from qtg_runtime import bvh, skeleton
m = bvh.load({str(sample_clips[0])!r})
model = q.default_model()
idx = [m.names.index(n) for n in model.joint_names]
grot, gpos = skeleton.forward_kinematics(m.rotations, m.positions, m.parents)
rot = m.rotations[:, idx].copy()
rot[:, 0] = grot[:, idx[0]]
root = gpos[:, idx[0]]
a, b = 10, 44
out = q.generate_transition(root[a:a + 2], rot[a:a + 2], root[b:b + 2], rot[b:b + 2])
assert out[0].shape == (30, 3) and out[1].shape == (30, len(idx), 4)
assert np.isfinite(out[0]).all()
print("ok")
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_extreme_but_finite_inputs_are_refused_or_computed_never_nan(model):
    """Issue 14 item 8: a target 1e20 cm away overflowed float32 model space, quaternions
    scaled by 1e160 overflowed their norms; both gave NaN with only RuntimeWarnings."""
    rng = np.random.default_rng(0)
    pr = rng.normal(size=(2, 3)) * 10
    tr = pr + [0.0, 0.0, 150.0]
    q = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (2, 21, 1)) + rng.normal(size=(2, 21, 4)) * 0.05
    with pytest.raises(ValueError, match=r"target_root: frame 0 is 1e\+20 cm from the first past frame"):
        model.generate_transition(pr, q, tr + [0.0, 0.0, 1e20], q)
    with pytest.raises(ValueError, match="past: NaN or inf|within"):
        model.run(np.full((1, 2, 87), 1e40), np.zeros((1, 2, 87)))
    with np.errstate(all="raise"):
        root, rot = model.generate_transition(pr, q * 1e160, tr, q * 1e-3)
    ref_root, ref_rot = model.generate_transition(pr, q, tr, q)
    assert np.isfinite(root).all() and np.isfinite(rot).all()
    np.testing.assert_allclose(root, ref_root, atol=1e-3)
    np.testing.assert_allclose(np.abs(np.sum(rot * ref_rot, axis=-1)), 1.0, atol=1e-5)
    # far from the world origin is fine: only distances between the context frames matter
    shift = np.array([1e7, 0.0, -1e7])  # on the ground, 100 km away (the height is kept in model space)
    far_root, _ = model.generate_transition(pr + shift, q, tr + shift, q)
    np.testing.assert_allclose(far_root - shift, ref_root, atol=1e-6)  # float64 in, float64 out


def test_root_facing_straight_down_is_stable(model):
    """Issue 14 item 12: a first past frame whose root faces straight down moved the
    output root by 29 cm on a 1e-12 change."""
    rng = np.random.default_rng(1)
    down = quat.from_angle_axis(np.pi / 2, np.array([1.0, 0.0, 0.0]))
    q = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (2, 21, 1)) + rng.normal(size=(2, 21, 4)) * 0.05
    q[:, 0] = down
    pr = np.array([[0.0, 20.0, 0.0], [0.0, 20.0, 1.0]])
    tr = pr + [0.0, 0.0, 40.0]
    a, _ = model.generate_transition(pr, q, tr, q)
    for axis in np.eye(3):
        q2 = q.copy()
        q2[0, 0] = quat.mul(quat.from_angle_axis(1e-12, axis), down)
        b, _ = model.generate_transition(pr, q2, tr, q)
        assert np.abs(a - b).max() < 1e-3


# ----------------------------------------------------------------------------- the fold's algebra (docs/fold.md)

def _gru_step_preactivations(w, x, h):
    """torch.nn.GRUCell's pre-activations in float64: ``(a_r, a_u, i_n, g_n)``."""
    G = w["gru.weight_hh"].shape[1]
    gi = x @ w["gru.weight_ih"].T + w["gru.bias_ih"]
    gh = h @ w["gru.weight_hh"].T + w["gru.bias_hh"]
    return gi[:G] + gh[:G], gi[G:2 * G] + gh[G:2 * G], gi[2 * G:], gh[2 * G:]


def test_step_matrix_is_one_gru_step(model):
    """``s @ M`` with ``s = [h_t, o_{t-1}, tau_t, 1]``, plus ``target_vel @ V``, is
    ``[-a_r, -a_u, i_n, g_n, o_t, tau_{t+1}, 1]`` of the GRU step whose input is
    ``[z_t - z_{t-1}, z_target - z_t, target_vel, tau_t]`` with ``z_t = z_{t-1} + W_o h_t + b_o``;
    ``[target_vel, 1] @ V1`` is the constant row's gate part with that term in it."""
    w = {k: np.asarray(v, np.float64) for k, v in model.weights.items()}
    f = model._fold_of(30)
    D, L, H, G, _ = f.sizes
    S = model.config["time_scale"]
    rng = np.random.default_rng(4)
    h, z_prev, z_target, target_vel = rng.standard_normal(G) * 0.5, rng.standard_normal(L), rng.standard_normal(L), rng.standard_normal(L) * 0.1
    tau = 17 / S
    z = z_prev + h @ w["out.weight"].T + w["out.bias"]
    a_r, a_u, i_n, g_n = _gru_step_preactivations(w, np.concatenate([z - z_prev, z_target - z, target_vel, [tau]]), h)
    s = np.concatenate([h, z_target - z_prev, [tau, 1.0]])
    q = s @ f.M.astype(np.float64)
    q[:3 * G] += target_vel @ f.V.astype(np.float64)
    want = np.concatenate([-a_r, -a_u, i_n, g_n, z_target - z, [tau - 1 / S, 1.0]])
    np.testing.assert_allclose(q[:4 * G + L + 2], want, rtol=0, atol=2e-5 * np.abs(want).max())
    assert not q[4 * G + L + 2:].any()  # the padding stays 0
    np.testing.assert_allclose(np.concatenate([target_vel, [1.0]]) @ f.V1.astype(np.float64),
                               f.M[-1, :3 * G] + target_vel @ f.V, rtol=0, atol=1e-5)
    np.testing.assert_allclose(s @ f.M_o.astype(np.float64), z_target - z, rtol=0, atol=1e-5 * np.abs(z).max())


@pytest.mark.parametrize("n", [1, 30, 61])
def test_step_zero_matrix_starts_the_time_count_at_n(model, n):
    """``[z1 - z0, z_target - z1, target_vel, 1] @ N0`` is step 0's q (``h_0 = 0``, time
    input ``n / S``, the next one ``(n - 1) / S``); only N0 differs between lengths."""
    w = {k: np.asarray(v, np.float64) for k, v in model.weights.items()}
    f = model._fold_of(n)
    D, L, H, G, _ = f.sizes
    S = model.config["time_scale"]
    rng = np.random.default_rng(n)
    z0, z1, zt, vt = (rng.standard_normal(L) for _ in range(4))
    a_r, a_u, i_n, g_n = _gru_step_preactivations(w, np.concatenate([z1 - z0, zt - z1, vt, [n / S]]), np.zeros(G))
    q = np.concatenate([z1 - z0, zt - z1, vt, [1.0]]) @ f.N0.astype(np.float64)
    want = np.concatenate([-a_r, -a_u, i_n, g_n, zt - z1, [(n - 1) / S, 1.0]])
    np.testing.assert_allclose(q[:4 * G + L + 2], want, rtol=0, atol=2e-5 * np.abs(want).max())
    other = model._fold_of(n + 5)
    assert other.M is f.M and other.dec2 is f.dec2 and not np.array_equal(other.N0, f.N0)
    np.testing.assert_array_equal(np.delete(other.N0, 3 * L, axis=0), np.delete(f.N0, 3 * L, axis=0))


def test_frame_matrix_turns_positions_and_divides_by_the_heading():
    """``[p, q] @ _frame_matrix(trig)`` is ``[rotate(inv(heading), p), inv(heading) * q]``,
    ``heading`` the rotation by ``a`` about +Y; ``trig @ _FRAME`` is the same matrix."""
    rng = np.random.default_rng(7)
    for a in (0.0, 0.3, -2.0, np.pi, 3.0):
        trig = np.array([np.cos(a), np.cos(a / 2), np.sin(a), np.sin(a / 2), 1.0])
        T = rm._frame_matrix(*trig)
        np.testing.assert_array_equal((trig @ rm._FRAME).reshape(7, 7), T)
        heading = quat.from_angle_axis(np.array(a), np.array([0.0, 1.0, 0.0]))
        p, q = rng.standard_normal(3), quat.normalize(rng.standard_normal(4))
        local = np.concatenate([p, q]) @ T
        np.testing.assert_allclose(local[:3], quat.rotate(quat.inv(heading), p), atol=1e-12)
        np.testing.assert_allclose(local[3:], quat.mul(quat.inv(heading), q), atol=1e-12)


def test_fold_fields_of_a_length():
    """The base fold leaves the per-length fields empty; _fold_length fills every one."""
    cfg = dict(pose_size=3 + 4 * 3, latent=8, hidden=16, gru=8, transition=10, time_scale=10, base="hermite",
               window="sine", gate=True)
    w = random_weights(cfg, np.random.default_rng(0))
    base = rm._fold(w, cfg)
    per_length = ("N0", "N0t", "P", "window", "line_times")
    assert base.sizes == (15, 8, 16, 8, None) and all(getattr(base, k) is None for k in per_length)
    f = rm._fold_length(base, 12)
    assert f.sizes == (15, 8, 16, 8, 12) and all(getattr(f, k) is not None for k in per_length)
    assert f.P.shape == (12, 7) and f.window.shape == (12, 1) and f.N0.shape == base.N0_base.shape
    assert all(not a.flags.writeable for a in f if isinstance(a, np.ndarray) and a is not f.N0_base)


def test_feet_are_planted_by_default_and_only_the_legs_move(model, sample):
    """generate_transition applies the foot clean-up unless plant_feet=False: it changes
    only the leg joints' rotations (hips, knees, ankles), never the root or the rest."""
    _, root, rot = sample
    args = world_context(root, rot)
    r0, q0 = model.generate_transition(*args, plant_feet=False)
    r1, q1 = model.generate_transition(*args)
    assert model.feet is not None
    np.testing.assert_array_equal(r0, r1)
    legs = sorted({j for leg in feet.find_feet(model.joint_names, model.parents) for j in (leg.hip, leg.knee, leg.ankle)})
    others = [j for j in range(model.num_joints) if j not in legs]
    np.testing.assert_array_equal(q0[..., others, :], q1[..., others, :])
    assert np.abs(q0[..., legs, :] - q1[..., legs, :]).max() > 1e-4  # some foot was planted in these windows
