"""The multiply-accumulate counter of ``qtg ops`` (export/ops.py)."""

import json

import pytest

torch = pytest.importorskip("torch")
from hypothesis import given, settings, strategies as st  # noqa: E402
from torch import nn  # noqa: E402

from qtg_export import ops  # noqa: E402
from qtg_export.model import QTG, RTN  # noqa: E402


class Tiny(nn.Module):
    """A loop small enough to count by hand."""

    def __init__(self):
        super().__init__()
        self.enc = nn.Linear(3, 2)
        self.act = nn.ReLU()
        self.gru = nn.GRUCell(2, 4)
        self.lstm = nn.LSTMCell(4, 3)
        self.unused = nn.Linear(100, 100)

    def forward(self, x):                       # x (B, 2, 3)
        z = self.act(self.enc(x)).sum(1)        # enc on 2 rows per item
        h = torch.zeros(x.shape[0], 4)
        for _ in range(5):
            h = self.gru(z, h)
        state = None
        for _ in range(2):
            state = self.lstm(h, state)
        return state[0]


class _Wrap(nn.Module):
    """``model(past, target)`` calling convention around a one-input module."""

    def __init__(self, m):
        super().__init__()
        self.m = m

    def forward(self, past, target):
        return self.m(past)


def tiny_macs_by_hand():
    enc = 2 * (3 * 2)                   # 2 rows of a 3x2 matrix
    gru = 5 * 3 * 4 * (2 + 4)           # 5 calls, 3 gates of 4, input 2 + hidden 4
    lstm = 2 * 4 * 3 * (4 + 3)          # 2 calls, 4 gates of 3, input 4 + hidden 3
    return enc, gru, lstm


def test_tiny_model_by_hand():
    m = Tiny()
    handles_before = len(m.enc._forward_hooks)
    total, parts = ops.count_macs(_Wrap(m), torch.zeros(1, 2, 3), None)
    enc, gru, lstm = tiny_macs_by_hand()
    assert parts["m.enc"] == [1, enc]
    assert parts["m.gru"] == [5, gru]
    assert parts["m.lstm"] == [2, lstm]
    assert "m.unused" not in parts and "m.act" not in parts
    assert total == enc + gru + lstm == 12 + 360 + 168
    assert len(m.enc._forward_hooks) == handles_before  # hooks removed


def test_tiny_model_scales_with_batch():
    total, _ = ops.count_macs(_Wrap(Tiny()), torch.zeros(3, 2, 3), None)
    assert total == 3 * sum(tiny_macs_by_hand())


def qtg_by_hand(D, L, H, G, T=30):
    """The QTG's products: encoder on 4 frames, GRU + out per step, decoder on T frames."""
    enc = 4 * (D * H + H * L)
    step = 3 * G * ((3 * L + 1) + G) + G * L
    dec = T * (L * H + H * D)
    return enc + T * step + dec


def rtn_by_hand(D, frame=512, small=128, lstm=512, dec=(256, 128), T=30):
    per_step = D * frame + D * small + 4 * lstm * (frame + 2 * small + lstm)
    decoder = lstm * dec[0] + dec[0] * dec[1] + dec[1] * D
    return D * small + (T + 1) * per_step + T * decoder


@settings(max_examples=8, deadline=None)
@given(D=st.sampled_from([7, 11, 87]), L=st.integers(1, 16), H=st.integers(1, 24), G=st.integers(1, 24),
       base=st.sampled_from(["hermite", "none"]))
def test_qtg_count_matches_hand_and_torch_flop_counter(D, L, H, G, base):
    model = QTG(D, latent=L, hidden=H, gru=G, base=base).eval()
    macs, _ = ops.macs_per_transition(model)
    assert macs == qtg_by_hand(D, L, H, G)
    # torch's own count of every matmul also sees the fixed (T, 4) blend of the context
    blend = 30 * 4 * D if base != "none" else 0
    assert ops.torch_matmul_macs(model) == macs + blend


def test_rtn_count_matches_hand_and_torch_flop_counter():
    model = RTN(87).eval()
    macs, parts = ops.macs_per_transition(model)
    assert macs == rtn_by_hand(87)
    assert parts["lstm"][0] == 31  # state from the first past frame, then 30 steps
    assert ops.torch_matmul_macs(model) == macs


def test_shipped_sizes_qtg_at_most_a_fifth_of_rtn():
    res = ops.count()
    assert res["pose_size"] == res["config"]["pose_size"]
    cfg = res["config"]
    assert res["qtg"] == qtg_by_hand(cfg["pose_size"], cfg["latent"], cfg["hidden"], cfg["gru"], cfg["transition"])
    assert res["qtg"] <= 0.2 * res["rtn"]


def test_cli_json(capsys):
    from qtg_export import cli

    assert cli.main(["ops", "--json", "--latent", "8", "--hidden", "16", "--gru", "8", "--pose-size", "11"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"qtg", "rtn", "pose_size"}
    assert out == {"qtg": qtg_by_hand(11, 8, 16, 8), "rtn": rtn_by_hand(11), "pose_size": 11}


def test_cli_rejects_bad_size(capsys):
    from qtg_export import cli

    assert cli.main(["ops", "--gru", "0"]) == 2
    assert "--gru" in capsys.readouterr().err


@pytest.mark.parametrize("option,value,words", [
    ("--pose-size", "10", "--pose-size must be 3 + 4 x joints"),
    ("--pose-size", "3", "--pose-size must be 3 + 4 x joints"),
    ("--pose-size", str(3 + 4 * 100000), "up to 1027 for 256 joints"),
    ("--hidden", "99999999999", "--hidden must be a whole number from 1 to 1024"),
    ("--latent", "1025", "--latent must be a whole number from 1 to 1024"),
])
def test_cli_refuses_sizes_it_cannot_build_in_one_line(capsys, option, value, words):
    """Audit finding 14: --pose-size 10 raised torch's reshape error, --hidden 99999999999
    the allocator's; both are refused before a model is built."""
    from qtg_export import cli

    assert cli.main(["ops", option, value]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qtg ops: error: ") and words in lines[0], lines
    assert value in lines[0]


def test_sizes_come_from_the_weight_file(tmp_path, capsys):
    """Default sizes are the exported model's (its metadata), the options override them."""
    from qtg_export import bench, cli

    path = bench.random_npz(str(tmp_path / "small.npz"), latent=8, hidden=16, gru=12)
    cfg, source = ops.qtg_config(path=path)
    assert (cfg["pose_size"], cfg["latent"], cfg["hidden"], cfg["gru"]) == (87, 8, 16, 12)
    assert source.endswith("small.npz")
    assert ops.qtg_config(gru=20, path=path)[0]["gru"] == 20
    assert cli.main(["ops", "--json", "--model", path]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["qtg"] == qtg_by_hand(87, 8, 16, 12) and out["pose_size"] == 87
    assert ops.qtg_config(path=None)[1] == "export.model defaults"


def test_shipped_config_is_the_runtime_models(tmp_path, capsys):
    """The configuration counted is the one the runtime reads, every key of it; a
    missing or broken weight file is an error naming it, not a silent default."""
    import qtg_runtime
    from qtg_export import cli

    assert ops.shipped_config(qtg_runtime.model.default_path()) == qtg_runtime.load_model().config
    cfg, source = ops.qtg_config()
    assert cfg == qtg_runtime.load_model().config and source.endswith("qtg.npz")
    missing = str(tmp_path / "missing.npz")
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        ops.qtg_config(path=missing)
    assert cli.main(["ops", "--model", missing]) == 2
    assert "missing.npz" in capsys.readouterr().err
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz"):
        ops.shipped_config(str(tmp_path / "junk.npz"))
