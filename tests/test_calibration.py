"""The safety gate's calibration (qtg_export.calibration): its loss, gated errors and per-kind summary."""

import pytest

torch = pytest.importorskip("torch")

from qtg_export import calibration  # noqa: E402


def test_loss_is_the_mean_ratio_plus_the_weighted_excess_over_interpolation():
    errors, interp = torch.tensor([1.0, 3.0, 2.0]), torch.tensor([2.0, 2.0, 2.0])  # ratios 0.5, 1.5, 1.0
    assert float(calibration.loss_of(errors, interp)) == pytest.approx(1.0 + 0.5 / 3)
    assert float(calibration.loss_of(errors, interp, worse_weight=3.0)) == pytest.approx(1.0 + 1.5 / 3)
    assert float(calibration.loss_of(errors, interp, worse_weight=0.0)) == pytest.approx(1.0)


def test_count_weight_adds_a_smooth_count_of_the_windows_worse():
    errors, interp = torch.tensor([1.0, 3.0, 2.0]), torch.tensor([2.0, 2.0, 2.0])  # ratios 0.5, 1.5, 1.0
    w = calibration.COUNT_WIDTH
    step = torch.sigmoid(torch.tensor([-0.5 / w, 0.5 / w, 0.0])).mean()  # about (0 + 1 + 0.5) / 3
    assert float(step) == pytest.approx(0.5, abs=1e-3)
    assert float(calibration.loss_of(errors, interp, count_weight=2.0)) == pytest.approx(1.0 + 0.5 / 3 + 2.0 * float(step))


def test_a_window_where_interpolation_is_exact_does_not_divide_by_zero():
    loss = calibration.loss_of(torch.tensor([0.002]), torch.tensor([0.0]))
    assert float(loss) == pytest.approx(2.0 + 1.0)  # the ratio over the 1e-3 floor, and its excess


def test_a_gate_per_channel_equal_to_one_per_window_gives_the_same_errors():
    from types import SimpleNamespace

    from qtg_export.model import QTG, global_positions, normalize_quats

    J, B, n = 3, 4, 5
    D = 3 + 4 * J
    model = QTG(D, latent=4, hidden=8, gru=4)
    gen = torch.Generator().manual_seed(0)

    def poses():
        return torch.randn(B, n, D, generator=gen)

    cases = SimpleNamespace(line=poses(), blend=poses(), correction=poses(), window=torch.rand(n, 1, generator=gen),
                            truth=normalize_quats(poses()), offsets=torch.randn(B, 1, J, 3, generator=gen))
    parents = [-1, 0, 1]
    gate = torch.rand(B, generator=gen)
    per_window = calibration.gated_error(model, cases, parents, gate)
    assert torch.allclose(calibration.gated_error(model, cases, parents, gate[:, None].expand(B, D)), per_window)
    assert torch.allclose(calibration.gated_error(model, cases, parents, None),
                          calibration.gated_error(model, cases, parents, torch.ones(B, D)))
    # A gate of 0 on every channel is the interpolation line.
    line = global_positions(normalize_quats(model.norm.inverse(cases.line)), cases.offsets, parents)
    truth = global_positions(cases.truth, cases.offsets, parents)
    assert torch.allclose(calibration.gated_error(model, cases, parents, torch.zeros(B, D)),
                          (line - truth).norm(dim=-1).mean(dim=(1, 2)))
    # Mixed: only the channels gated open differ from the line's.
    half = torch.zeros(B, D)
    half[:, :3] = 1.0
    assert not torch.allclose(calibration.gated_error(model, cases, parents, half),
                              calibration.gated_error(model, cases, parents, torch.zeros(B, D)))


def test_body_parts_of_the_part_gate_experiment():
    """benchmarks/part_gate.py: a new part at each child of a joint with two or more children."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "part_gate.py"
    spec = importlib.util.spec_from_file_location("part_gate", path)
    part_gate = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(part_gate)
    parents = [-1, 0, 1, 2, 1, 4, 0, 6]
    part = part_gate.body_parts(parents)
    assert part.tolist() == [0, 1, 2, 2, 3, 3, 4, 4]
    channels = part_gate.channel_map(part)
    assert channels.shape == (3 + 4 * 8, 5)
    assert channels.sum(1).tolist() == [1.0] * (3 + 4 * 8)  # every channel in one part
    assert channels[:7, 0].tolist() == [1.0] * 7  # the root translation and the root's quaternion
    assert channels[3 + 4 * 7:, 4].tolist() == [1.0] * 4  # joint 7's quaternion


def test_summary_counts_the_windows_worse_than_interpolation_gated_and_ungated(monkeypatch):
    """summarise: per (split, kind), the share of windows worse than interpolation with the
    gate (``worse``) and without it (``ungated_worse``), each from its own errors."""
    from types import SimpleNamespace

    import numpy as np

    from qtg_export.model import QTG, normalize_quats

    J, B, n = 3, 4, 5
    D = 3 + 4 * J
    model = QTG(D, latent=4, hidden=8, gru=4)
    gen = torch.Generator().manual_seed(1)
    poses = [torch.randn(B, n, D, generator=gen) for _ in range(4)]
    cases = SimpleNamespace(line=poses[0], blend=poses[1], correction=poses[2], window=torch.rand(n, 1, generator=gen),
                            truth=normalize_quats(poses[3]), offsets=torch.randn(B, 1, J, 3, generator=gen),
                            split="val", kinds=np.array(["a", "a", "b", "b"]))
    parents = [-1, 0, 1]
    closed = torch.zeros(B)  # the gate shut: the transition is the line
    monkeypatch.setattr(calibration, "gate_of", lambda *a: (closed, None))
    with torch.no_grad():
        ungated = calibration.gated_error(model, cases, parents)
        gated = calibration.gated_error(model, cases, parents, closed)
    lo, hi = torch.minimum(ungated, gated), torch.maximum(ungated, gated)
    # window 0: both better; 1: both worse; 2: only the worse of the two is worse; 3: both better
    cases.interp = torch.stack([hi[0] + 1, lo[1] / 2, (lo[2] + hi[2]) / 2, hi[3] + 1])
    rows = calibration.summarise(model, [cases], parents, weight=torch.zeros(1), bias=torch.zeros(1))
    ungated_is_worse = bool(ungated[2] > gated[2])
    assert rows["val/a"]["worse"] == rows["val/a"]["ungated_worse"] == 0.5
    assert rows["val/b"]["ungated_worse"] == (0.5 if ungated_is_worse else 0.0)
    assert rows["val/b"]["worse"] == (0.0 if ungated_is_worse else 0.5)
    assert rows["val/b"]["windows"] == 2 and rows["val/a"]["gate"] == 0.0
    assert rows["val/a"]["ungated"] == pytest.approx(float(ungated[:2].mean()), rel=1e-4)


def test_fit_gate_closes_a_gate_whose_correction_only_hurts_and_takes_another_loss():
    from types import SimpleNamespace

    from qtg_export.model import QTG, normalize_quats

    J, B, n = 3, 6, 5
    D = 3 + 4 * J
    model = QTG(D, latent=4, hidden=8, gru=4)
    gen = torch.Generator().manual_seed(1)
    truth = normalize_quats(torch.randn(B, n, D, generator=gen))
    # The line is the truth (in model space), so any correction only adds error.
    line = model.norm(truth)
    cases = SimpleNamespace(line=line, blend=line.clone(), correction=torch.randn(B, n, D, generator=gen),
                            window=torch.ones(n, 1), truth=truth, offsets=torch.randn(B, 1, J, 3, generator=gen),
                            interp=torch.full((B,), 0.5))
    parents = [-1, 0, 1]
    features = [torch.zeros(B, 7)]  # the gate is sigmoid(bias)
    with torch.no_grad():
        assert float(calibration.gated_error(model, cases, parents, torch.zeros(B)).max()) < 1e-3
    weight, bias, history = calibration.fit_gate(model, [cases], features, parents, steps=100)
    assert weight.shape == (7,) and float(torch.sigmoid(bias)) < 0.2 < float(torch.sigmoid(torch.tensor(4.0)))
    assert history[0][0] == 0 and history[-1][0] == 99 and history[-1][1] < history[0][1]
    # A loss that rewards error opens the gate further than its start instead.
    _, bias, _ = calibration.fit_gate(model, [cases], features, parents, steps=50, loss=lambda e, c: -e.mean())
    assert float(bias) > 4.0


def calibrate_error(capsys, *argv):
    """The one line ``qtg calibrate`` prints on stderr, asserting exit code 2."""
    from qtg_export import cli

    assert cli.main(["calibrate", *map(str, argv), "--quiet"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qtg calibrate: error: "), lines
    return lines[0]


def test_calibrate_never_writes_over_an_input_and_needs_force(tmp_path, capsys):
    """Audit finding 3: ``--data both.npz --out both.npz`` replaced the cache (the guard
    compared --out with the checkpoint only); an existing --out was replaced without --force.
    Every input is refused before anything is read, --force or not."""
    ckpt, data, out = tmp_path / "best.pt", tmp_path / "both.npz", tmp_path / "gated.pt"
    for path in (ckpt, data, out):
        path.write_bytes(path.name.encode())
    line = calibrate_error(capsys, ckpt, "--data", data, "--out", data, "--force")
    assert f"--out {data} is an input file (--data)" in line
    line = calibrate_error(capsys, ckpt, "--data", data, "--out", ckpt, "--force")
    assert f"--out {ckpt} is an input file (the checkpoint)" in line
    line = calibrate_error(capsys, ckpt, "--data", data, "--out", out)
    assert f"--out {out} exists; pass --force to overwrite it" in line
    assert all(p.read_bytes() == p.name.encode() for p in (ckpt, data, out))
    # With --force the guard lets it through: what fails now is the (dummy) checkpoint.
    assert f"{ckpt}: not a readable QTG checkpoint" in calibrate_error(capsys, ckpt, "--data", data, "--out", out, "--force")
    assert out.read_bytes() == b"gated.pt"
