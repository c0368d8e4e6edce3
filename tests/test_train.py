"""The torch models and the training loop: blends, shapes, resume, smoke training."""

import json

import re

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from qtg_export import dataset, train  # noqa: E402
from qtg_export.model import QTG, RTN, global_positions  # noqa: E402
from qtg_runtime.form import blend_matrix  # noqa: E402
from qtg_runtime import feet as feet_mod, space  # noqa: E402
from qtg_runtime import model as rm  # noqa: E402


@pytest.mark.parametrize("kind", ["lerp", "hermite"])
def test_blend_reproduces_linear_motion(kind):
    # Context frames on a straight line at constant speed: both blends give that line.
    T = 30
    W = blend_matrix(kind, T)
    context = np.array([-1.0, 0.0, T + 1.0, T + 2.0])  # positions of frames -1, 0, T+1, T+2
    assert np.allclose(W @ context, np.arange(1, T + 1))


def test_hermite_blend_matches_the_context_velocity_at_the_seams():
    # Past moving at speed 2, target at speed 0.5: the blend leaves and arrives at those speeds.
    T = 30
    W = blend_matrix("hermite", T)
    context = np.array([-2.0, 0.0, 40.0, 40.5])
    y = np.concatenate([[context[1]], W @ context, [context[2]]])
    assert abs((y[1] - y[0]) - 2.0) < 0.05
    assert abs((y[-1] - y[-2]) - 0.5) < 0.05


def test_weights_of_blends_sum_to_one():
    for kind in ("lerp", "hermite"):
        assert np.allclose(blend_matrix(kind, 30).sum(axis=1), 1.0)


def _random_context(B, J=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(B, 4, J, 4, generator=g)
    q = q / q.norm(dim=-1, keepdim=True)
    root = torch.randn(B, 4, 3, generator=g) * 10
    x = torch.cat([root, q.flatten(-2)], dim=-1)
    return x[:, :2], x[:, 2:]


@pytest.mark.parametrize("model", [QTG(15, latent=8, hidden=16, gru=12), QTG(15, latent=8, hidden=16, gru=12, base="none"),
                                   RTN(15, frame=16, small=8, lstm=16, decoder=(16, 8))])
def test_models_output_unit_quaternions_of_the_right_shape(model):
    past, target = _random_context(5)
    with torch.no_grad():
        y = model(past, target)
    assert y.shape == (5, 30, 15)
    q = y[..., 3:].reshape(5, 30, 3, 4)
    assert torch.allclose(q.norm(dim=-1), torch.ones(5, 30, 3), atol=1e-5)


def test_untrained_correction_model_is_exactly_its_blend():
    # The decoder's last layer starts at zero: the output is the blend, normalised.
    model = QTG(15, latent=8, hidden=16, gru=12, base="lerp")
    past, target = _random_context(4)
    with torch.no_grad():
        y = model(past, target)
    s = torch.arange(1, 31, dtype=torch.float32)[:, None] / 31
    blend = past[:, 1:2] * (1 - s) + target[:, 0:1] * s
    q = blend[..., 3:].reshape(4, 30, 3, 4)
    blend[..., 3:] = (q / q.norm(dim=-1, keepdim=True)).flatten(-2)
    assert torch.allclose(y, blend, atol=1e-5)


def test_torch_fk_matches_numpy_fk():
    rng = np.random.default_rng(1)
    parents = [-1, 0, 1, 1]
    offsets = rng.normal(size=(4, 3))
    q = rng.normal(size=(6, 4, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    root = rng.normal(size=(6, 3))
    pose = space.pack(root, q)
    expected = space.global_positions(root, q, offsets, parents)
    got = global_positions(torch.as_tensor(pose), torch.as_tensor(offsets), parents).numpy()
    assert np.allclose(got, expected, atol=1e-10)


SMALL = dict(latent=16, hidden=32, gru=24, batch=16, lr=1e-3, stride=10, progress=False, val_max_windows=16)


def _weights(run_dir):
    ckpt = train.load_checkpoint(run_dir / "last.pt")
    return {k: v.clone() for k, v in ckpt["model"].items()}, ckpt


def test_resume_continues_exactly(sample_cache, tmp_path):
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    train.train(sample_cache, straight, max_steps=4, **SMALL)
    train.train(sample_cache, resumed, max_steps=2, **SMALL)
    w2, ckpt2 = _weights(resumed)
    assert ckpt2["global_step"] == 2 and ckpt2["world_size"] == 1
    assert ckpt2["rng_state"] != _weights(straight)[1]["rng_state"], "the random state is not saved"
    train.train(sample_cache, resumed, resume=True, max_steps=4, progress=False)
    a, _ = _weights(straight)
    b, ckpt = _weights(resumed)
    assert ckpt["global_step"] == 4
    assert any(not torch.equal(w2[k], b[k]) for k in b), "resume did not train"
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_smoke_training_lowers_the_loss(sample_cache, tmp_path):
    ds = dataset.load(sample_cache)
    windows = torch.as_tensor(ds.windows("train", stride=10)[:32])
    args = dict(train.default_args(), **SMALL)
    torch.manual_seed(0)
    model = QTG(**train.model_kwargs(args, ds))
    losses = train.Losses(model, ds.parents, args)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    with torch.no_grad():
        first, _ = losses(windows, ds.offsets)
    for _ in range(50):
        loss, _ = losses(windows, ds.offsets)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        last, _ = losses(windows, ds.offsets)
    assert float(last) < 0.85 * float(first)


@pytest.mark.parametrize("n", [10, 60])
def test_length_power_scales_a_steps_loss_by_the_length(sample_cache, n):
    """--length-power P: the loss of an N-frame step is the plain loss times (30 / N)^P."""
    ds = dataset.load(sample_cache)
    windows = torch.as_tensor(ds.windows("train", stride=10, length=n)[:8])
    args = dict(train.default_args(), **SMALL)
    torch.manual_seed(0)
    model = QTG(**train.model_kwargs(args, ds))
    with torch.no_grad():
        plain, terms = train.Losses(model, ds.parents, args)(windows, ds.offsets)
        weighted, same_terms = train.Losses(model, ds.parents, dict(args, length_power=0.66))(windows, ds.offsets)
    assert float(weighted) == pytest.approx(float(plain) * (30 / n) ** 0.66, rel=1e-6)
    assert terms == same_terms  # the logged terms stay unweighted


class _Fixed(torch.nn.Module):
    """A "model" whose transition is a given one (for the loss terms)."""

    def __init__(self, frames):
        super().__init__()
        self.frames, self.norm, self.base = frames, (lambda x: x), "hermite"

    def forward(self, past, target, length):
        return self.frames


def test_safety_hinge_is_zero_on_the_truth_and_the_margin_on_interpolation(sample_cache):
    """--w-safe: relu(error / interpolation's error - (1 - margin)) per window: 0 where the
    transition is the truth, the margin where it is interpolation itself."""
    ds = dataset.load(sample_cache)
    windows = torch.as_tensor(ds.windows("train", stride=10)[:8])
    past, truth, target = train.split_context(windows)
    interp = torch.as_tensor(train.interpolate_pose(past.numpy(), target.numpy(), truth.shape[1]))
    args = dict(train.default_args(), w_safe=1.0, safe_margin=0.25)
    safe = {}
    for name, frames in (("truth", truth), ("interpolation", interp)):
        _, terms = train.Losses(_Fixed(frames), ds.parents, args)(windows, ds.offsets)
        safe[name] = terms["safe"]
    assert safe["truth"] == 0.0
    assert safe["interpolation"] == pytest.approx(0.25, rel=1e-4)
    _, off = train.Losses(_Fixed(interp), ds.parents, dict(args, w_safe=0.0))(windows, ds.offsets)
    assert "safe" not in off  # off by default: no term, no cost


def test_init_fine_tunes_from_a_checkpoint(sample_cache, tmp_path):
    """--init: the new run starts from the checkpoint's weights and settings, at epoch 0,
    with the options given now; a learning rate of 1e-12 leaves the weights as they were."""
    train.train(sample_cache, tmp_path / "base", max_steps=2, **SMALL)
    base, _ = _weights(tmp_path / "base")
    train.train(sample_cache, tmp_path / "tuned", init=str(tmp_path / "base" / "last.pt"), max_steps=1,
                lr=1e-12, w_safe=0.5, progress=False)
    tuned, ckpt = _weights(tmp_path / "tuned")
    assert ckpt["global_step"] == 1 and ckpt["args"]["w_safe"] == 0.5 and ckpt["args"]["latent"] == 16
    assert ckpt["args"]["init"] == str(tmp_path / "base" / "last.pt")
    assert ckpt["init"] == {"checkpoint": str(tmp_path / "base" / "last.pt"), "epoch": 0, "global_step": 2}
    for k in base:
        assert torch.allclose(base[k], tuned[k], atol=1e-6), k
    gated = dict(ckpt, model_config=dict(ckpt["model_config"], gate=True))
    train.ckpt_mod.save(gated, tmp_path / "gated.pt")
    with pytest.raises(ValueError, match="--init .*gated.pt: a calibrated checkpoint"):
        train.train(sample_cache, tmp_path / "again", init=str(tmp_path / "gated.pt"), progress=False)
    with pytest.raises(FileNotFoundError, match="--init .*no such checkpoint"):
        train.train(sample_cache, tmp_path / "other", init=str(tmp_path / "missing.pt"), progress=False)


def test_init_fine_tunes_from_a_weight_file_without_its_gate(sample_cache, tmp_path):
    """--init qtg.npz: the network's weights and the settings the file records; the gate
    of a calibrated file is left out (off, buffers as an uncalibrated model's)."""
    from qtg_export import exporter

    train.train(sample_cache, tmp_path / "base", max_steps=2, **SMALL)
    base, ckpt = _weights(tmp_path / "base")
    calibrated = dict(ckpt, model_config=dict(ckpt["model_config"], gate=True),
                      model=dict(ckpt["model"], gate_bias=torch.tensor([2.5]), code_std=torch.full((16,), 3.0)))
    npz = tmp_path / "calibrated.npz"
    exporter.export_npz(calibrated, npz)
    train.train(sample_cache, tmp_path / "tuned", init=str(npz), max_steps=1, lr=1e-12, progress=False)
    tuned, got = _weights(tmp_path / "tuned")
    assert got["model_config"]["gate"] is False and got["args"]["latent"] == 16 and got["args"]["init"] == str(npz)
    sha = rm.read(npz)[1]["weights_sha256"]
    assert got["init"] == {"checkpoint": str(npz), "epoch": 0, "global_step": 2, "weights_sha256": sha}
    for k in base:
        assert torch.allclose(base[k], tuned[k], atol=1e-6), k  # base's gate buffers are the defaults
    with pytest.raises(ValueError, match="not a QTG weight file"):
        bad = tmp_path / "bad.npz"
        np.savez(bad, x=np.zeros(3))
        train.train(sample_cache, tmp_path / "bad", init=str(bad), progress=False)


def test_init_with_a_larger_hidden_widens_the_model_without_changing_it(sample_cache, tmp_path):
    """--init with --hidden H larger than the checkpoint's: the encoder and decoder get H
    hidden units, the new ones with zero outgoing weights, so before training moves them
    the model gives the same transitions; narrowing is refused."""
    from qtg_export.checkpoint import build_model

    train.train(sample_cache, tmp_path / "base", max_steps=2, **SMALL)
    base, ckpt = _weights(tmp_path / "base")
    train.train(sample_cache, tmp_path / "wide", init=str(tmp_path / "base" / "last.pt"), hidden=40, max_steps=1,
                lr=1e-12, progress=False)
    wide, got = _weights(tmp_path / "wide")
    assert got["model_config"]["hidden"] == 40 and got["args"]["hidden"] == 40
    assert wide["encoder.0.weight"].shape == (40, base["encoder.0.weight"].shape[1])
    assert wide["decoder.2.weight"].shape == (base["decoder.2.weight"].shape[0], 40)
    assert torch.allclose(wide["decoder.0.weight"][:32], base["decoder.0.weight"], atol=1e-6)
    assert wide["encoder.0.weight"][32:].abs().max() > 0  # the new units are live, only their outputs start at zero
    ds = dataset.load(sample_cache)
    windows = torch.as_tensor(ds.windows("test", stride=10)[:4])
    past, _, target = train.split_context(windows)
    with torch.no_grad():
        a = build_model(ckpt)(past, target, length=13)
        b = build_model(got)(past, target, length=13)
    assert a.shape == b.shape == (4, 13, past.shape[-1])
    assert torch.allclose(a, b, atol=1e-5)
    with pytest.raises(ValueError, match="--hidden 24 would narrow it"):
        train.train(sample_cache, tmp_path / "narrow", init=str(tmp_path / "base" / "last.pt"), hidden=24,
                    progress=False)


def test_init_refuses_weights_that_do_not_fit_the_model(sample_cache, tmp_path):
    """A fine-tune's weights are loaded strictly but for the buffers the model derives
    itself: a missing or extra weight is an error naming the file, not a half-loaded model."""
    train.train(sample_cache, tmp_path / "base", max_steps=1, **SMALL)
    _, ckpt = _weights(tmp_path / "base")
    for name, state in (("missing", {k: v for k, v in ckpt["model"].items() if k != "out.bias"}),
                        ("extra", dict(ckpt["model"], **{"spare.weight": torch.zeros(2)}))):
        train.ckpt_mod.save(dict(ckpt, model=state), tmp_path / f"{name}.pt")
        with pytest.raises(ValueError, match=f"{name}.pt: its weights do not fit a qtg model: .*"
                                             + ("out.bias" if name == "missing" else "spare.weight")):
            train.train(sample_cache, tmp_path / f"from-{name}", init=str(tmp_path / f"{name}.pt"), max_steps=1,
                        progress=False)


def test_training_writes_log_and_checkpoints(sample_cache, tmp_path):
    out = tmp_path / "run"
    opts = dict(SMALL, epochs=1)
    best = train.train(sample_cache, out, **opts)
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["epoch"] == 1
    assert rows[0]["world_size"] == 1 and rows[0]["step"] == 4  # 49 windows at stride 10, batch 16
    scores = {k: v for k, v in rows[0].items() if k.endswith("_mpjpe_cm")}
    assert {"val_30_mpjpe_cm", "holdout_30_mpjpe_cm"} <= set(scores), rows[0]
    assert all(np.isfinite(v) and v > 0 for v in scores.values()) and np.isfinite(rows[0]["score"])
    model = train.model_from_checkpoint(train.load_checkpoint(best))
    assert model.config["latent"] == 16


def test_unknown_training_option_is_refused(sample_cache, tmp_path):
    with pytest.raises(ValueError, match="unknown training options"):
        train.train(sample_cache, tmp_path, learning_rate=1)


def _old_sampler_windows(ds, args, rng, n, batch):
    """The windows the sampler drew before mirroring moved per batch: every clip mirrored
    up front, then cut (no tempo here, so the two orders are the same arithmetic)."""
    from qtg_export import augment

    sampler = train.Sampler(ds, "train", args)
    rate, clip, first, mirrored, backwards, splice = sampler.draw(rng, n, batch)
    assert rate == 1.0 and splice is None
    pos, rot = np.asarray(ds.data["root_pos"], np.float64), np.asarray(ds.data["rot"], np.float64)
    m_pos, m_rot = augment.mirror(pos, rot, ds.parents, sampler.twin, sampler.planes)
    frames = ds.starts[clip][:, None] + first[:, None] + np.arange(n + 4)
    p = np.where(mirrored[:, None, None], m_pos[frames], pos[frames])
    r = np.where(mirrored[:, None, None, None], m_rot[frames], rot[frames])
    p[backwards], r[backwards] = p[backwards, ::-1], r[backwards, ::-1]
    p, r, _, _ = space.relativise(p, r)
    return space.pack(p, r).astype(np.float32)


def test_sampler_mirrors_drawn_windows_as_mirroring_whole_clips_does(sample_cache):
    ds = dataset.load(sample_cache)
    args = dict(train.default_args(), augment="mirror,reverse")
    got, offsets = train.Sampler(ds, "train", args).sample(np.random.default_rng(3), 20, 64)
    want = _old_sampler_windows(ds, args, np.random.default_rng(3), 20, 64)
    assert got.shape == (64, 24, 3 + 4 * len(ds.joint_names)) and offsets.shape == (64, len(ds.joint_names), 3)
    gp = space.global_positions(*space.unpack(got.astype(np.float64)), offsets[:, None], ds.parents)
    wp = space.global_positions(*space.unpack(want.astype(np.float64)), offsets[:, None], ds.parents)
    assert np.abs(gp - wp).max() < 1e-3  # cm; float32 windows


def test_sampler_part_is_that_slice_of_the_whole_batch(sample_cache):
    ds = dataset.load(sample_cache)
    sampler = train.Sampler(ds, "train", dict(train.default_args(), augment="mirror,reverse,tempo,splice"))
    for seed in range(4):  # tempo, mirror, reverse and splices (donors outside the part) drawn in some of these
        whole, off = sampler.sample(np.random.default_rng(seed), 12, 8)
        rng = np.random.default_rng(seed)
        half, off_half = sampler.sample(rng, 12, 8, slice(4, 8))
        assert np.array_equal(half, whole[4:]) and np.array_equal(off_half, off[4:])
        rest = np.random.default_rng(seed)
        sampler.draw(rest, 12, 8)
        assert rng.random() == rest.random(), "a part must consume the stream as the whole batch does"


def test_limbs_are_the_arms_and_the_head_never_the_legs(sample_cache):
    from qtg_export import augment

    ds = dataset.load(sample_cache)
    names = list(ds.joint_names)
    legs = feet_mod.find_feet(names, ds.parents)
    got = {tuple(n for n, m in zip(names, mask) if m)
           for mask in augment.limbs(ds.parents, [leg.ankle for leg in legs])}
    assert got == {("Neck", "Head"), ("Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L"),
                   ("Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R")}
    # Without the legs left out they count too (each holds at most a third of the joints).
    assert len(augment.limbs(ds.parents)) == 5
    assert augment.limbs([-1, 0, 1, 2]).shape == (0, 4)  # a chain branches nowhere


def test_sampler_splices_a_limb_from_the_donor_window(sample_cache):
    ds = dataset.load(sample_cache)
    args = dict(train.default_args(), augment="splice", p_splice=1.0)
    sampler = train.Sampler(ds, "train", args)
    n, batch = 12, 16
    got, _ = sampler.sample(np.random.default_rng(5), n, batch)
    rate, clip, first, _, _, (donor, joints) = sampler.draw(np.random.default_rng(5), n, batch)
    assert rate == 1.0 and joints.any(axis=1).all()  # p 1: every window takes a limb
    assert {tuple(m) for m in joints} <= {tuple(m) for m in sampler.limbs}
    _, own = sampler.cut(clip, first, n + 4, rate)
    _, theirs = sampler.cut(clip[donor], first[donor], n + 4, rate)
    rot = space.unpack(got.astype(np.float64))[1]  # (B, F, J, 4); local rotations below the root unchanged
    want = np.where(joints[:, None, :, None], theirs, own)
    assert np.abs(np.abs(np.sum(rot[:, :, 1:] * want[:, :, 1:], axis=-1)) - 1).max() < 1e-5
    assert not np.allclose(own[:, :, 1:], want[:, :, 1:])  # the splice changed something
    none, _ = train.Sampler(ds, "train", dict(args, p_splice=0.0)).sample(np.random.default_rng(5), n, batch)
    plain = space.unpack(none.astype(np.float64))[1]
    assert np.abs(np.abs(np.sum(plain[:, :, 1:] * own[:, :, 1:], axis=-1)) - 1).max() < 1e-5


def test_splice_is_refused_on_a_rig_whose_feet_are_not_found(sample_cache):
    ds = dataset.load(sample_cache)
    ds.joint_names = [f"joint{j}" for j in range(len(ds.joint_names))]  # no name says foot or ankle
    with pytest.raises(ValueError, match="--augment splice: the joint names show no feet"):
        train.Sampler(ds, "train", dict(train.default_args(), augment="splice"))


def test_count_windows_is_the_window_index_length(sample_cache):
    ds = dataset.load(sample_cache)
    for stride in (1, 5, 30):
        for length in (None, 5, 60):
            assert train.count_windows(ds, "train", stride, length) == len(ds.window_index("train", stride, length))


def test_cache_frames_are_memory_mapped(sample_cache, tmp_path):
    ds = dataset.load(sample_cache)
    assert isinstance(ds.data["rot"], np.memmap) and isinstance(ds.data["root_pos"], np.memmap)
    with np.load(sample_cache) as z:
        assert np.array_equal(z["rot"], ds.data["rot"]) and np.array_equal(z["root_pos"], ds.data["root_pos"])
        compressed = tmp_path / "compressed.npz"
        np.savez_compressed(compressed, **{k: z[k] for k in z.files})
    old = dataset.load(compressed)  # a cache written compressed (before this format) is read into memory
    assert not isinstance(old.data["rot"], np.memmap)
    assert np.array_equal(old.data["rot"], ds.data["rot"])


def test_a_cache_whose_frames_disagree_with_its_clips_is_refused(sample_cache, tmp_path):
    with np.load(sample_cache) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["rot"] = arrays["rot"][:-1]
    bad = tmp_path / "bad.npz"
    dataset._atomic_savez(bad, arrays)
    with pytest.raises(ValueError, match=r"bad.npz: not a consistent QTG dataset cache \(root_pos"):
        dataset.load(bad)


@pytest.mark.parametrize("entry", ["names", "kinds", "sources", "splits", "clip_offsets"])
def test_a_cache_whose_clip_lists_disagree_with_its_starts_is_refused(sample_cache, tmp_path, entry):
    with np.load(sample_cache) as z:
        arrays = {k: z[k] for k in z.files}
    clips = len(arrays["starts"]) - 1
    arrays[entry] = arrays[entry][:-1]
    bad = tmp_path / "bad.npz"
    dataset._atomic_savez(bad, arrays)
    with pytest.raises(ValueError, match=rf"bad.npz: not a consistent QTG dataset cache \({entry} holds {clips - 1} "
                                         rf"entries for {clips} clips"):
        dataset.load(bad)


@pytest.mark.parametrize("entry, value, message", [
    ("config", np.array("{not json"), r"its config entry"),
    ("parents", np.array([-1, 0, 3, 2]), r"parents \(4,\); expected"),
    ("fps", np.array(-30.0), r"fps array\(-30\.\); expected a positive number"),
    ("offsets", np.zeros((2, 3)), r"offsets \(2, 3\); expected"),
])
def test_a_cache_with_a_broken_skeleton_or_config_is_refused_naming_it(sample_cache, tmp_path, entry, value, message):
    with np.load(sample_cache) as z:
        arrays = {k: z[k] for k in z.files}
    arrays[entry] = value
    bad = tmp_path / "bad.npz"
    dataset._atomic_savez(bad, arrays)
    with pytest.raises(ValueError, match=r"bad.npz: not a consistent QTG dataset cache.*" + message):
        dataset.load(bad)


def test_a_cache_whose_parents_loop_is_refused(sample_cache, tmp_path):
    with np.load(sample_cache) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["parents"] = arrays["parents"].copy()
    arrays["parents"][1] = 3  # joint 1's parent listed after it: a walk up the tree could loop
    bad = tmp_path / "bad.npz"
    dataset._atomic_savez(bad, arrays)
    with pytest.raises(ValueError, match=r"bad.npz: not a consistent QTG dataset cache: parents"):
        dataset.load(bad)


def test_a_cache_whose_starts_fall_is_refused(sample_cache, tmp_path):
    with np.load(sample_cache) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["starts"] = arrays["starts"].copy()
    arrays["starts"][1], arrays["starts"][2] = arrays["starts"][2], arrays["starts"][1]
    bad = tmp_path / "bad.npz"
    dataset._atomic_savez(bad, arrays)
    with pytest.raises(ValueError, match=r"bad.npz: not a consistent QTG dataset cache \(starts"):
        dataset.load(bad)


@pytest.mark.parametrize("entry, value", [("rot", np.nan), ("root_pos", np.inf)])
def test_a_cache_with_a_nan_or_inf_is_refused_naming_clip_frame_and_joint(sample_cache, tmp_path, monkeypatch, entry, value):
    with np.load(sample_cache) as z:
        arrays = {k: z[k] for k in z.files}
    clip, frame = 1, 3  # the second clip's fourth frame
    row = int(arrays["starts"][clip]) + frame
    if entry == "rot":
        arrays["rot"][row, 2, 1] = value
        where = f"joint {arrays['joint_names'][2]}"
    else:
        arrays["root_pos"][row, 0] = value
        where = "the root position"
    bad = tmp_path / "bad.npz"
    dataset._atomic_savez(bad, arrays)
    monkeypatch.setattr(dataset, "CHECK_FRAMES", 7)  # the bad frame in a later pass than the first
    name = str(arrays["names"][clip])
    with pytest.raises(ValueError, match=rf"bad.npz: clip {re.escape(name)} \(number 1\), frame 3: {where} is not a finite"):
        dataset.load(bad)


def test_a_truncated_mapped_cache_is_refused_naming_it(sample_cache, tmp_path):
    raw = sample_cache.read_bytes()
    bad = tmp_path / "cut.npz"
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="cut.npz: not a QTG dataset cache"):
        dataset.load(bad)
