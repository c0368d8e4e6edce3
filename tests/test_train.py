"""The torch models and the training loop: blends, shapes, resume, smoke training."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from qtg_export import dataset, train  # noqa: E402
from qtg_export.model import QTG, RTN, blend_matrix, global_positions  # noqa: E402
from qtg_runtime import space  # noqa: E402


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
    assert ckpt2["global_step"] == 2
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
    losses = train.Losses(model, ds.offsets, ds.parents, args)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    with torch.no_grad():
        first, _ = losses(windows)
    for _ in range(50):
        loss, _ = losses(windows)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        last, _ = losses(windows)
    assert float(last) < 0.85 * float(first)


def test_training_writes_log_and_checkpoints(sample_cache, tmp_path):
    out = tmp_path / "run"
    opts = dict(SMALL, epochs=1)
    best = train.train(sample_cache, out, **opts)
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["epoch"] == 1
    assert np.isfinite(rows[0]["holdout_mpjpe_cm"])
    model = train.model_from_checkpoint(train.load_checkpoint(best))
    assert model.config["latent"] == 16


def test_unknown_training_option_is_refused(sample_cache, tmp_path):
    with pytest.raises(ValueError, match="unknown training options"):
        train.train(sample_cache, tmp_path, learning_rate=1)
