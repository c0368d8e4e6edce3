"""``qtg export``: a checkpoint to the NumPy weight file and to ONNX.

The checkpoints here are built like train.py writes them, around a randomly
initialised QTG on the sample skeleton (its decoder's last layer made non-zero, so
the correction is exercised). Needs torch and onnx; skipped with a reason without.
"""

import gzip
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="exporting needs torch (pip install '.[train]')")
onnx = pytest.importorskip("onnx", reason="the ONNX export needs onnx (pip install '.[onnx]')")

import qtg_runtime  # noqa: E402
from qtg_export import cli, dataset, exporter  # noqa: E402
from qtg_export.model import QTG  # noqa: E402
from qtg_export.train import CHECKPOINT_VERSION  # noqa: E402
from qtg_runtime import model as rm  # noqa: E402

SHIPPED = os.path.join(os.path.dirname(qtg_runtime.__file__), "models")


def make_checkpoint(ds, seed=0, window="sine", base="hermite", old=False, **sizes):
    """A checkpoint dict as train.train writes it (``old``: from before the seam window, the
    variable length and the gate: it stored the 30-frame blend matrix as a buffer)."""
    torch.manual_seed(seed)
    D = 3 + 4 * len(ds.joint_names)
    model = QTG(D, base=base, window=window, transition=ds.transition, root_mean=ds.root_mean,
                root_std=ds.root_std, **sizes)
    with torch.no_grad():
        torch.nn.init.normal_(model.decoder[-1].weight, std=0.02)
        torch.nn.init.normal_(model.decoder[-1].bias, std=0.02)
    state = {k: v.clone() for k, v in model.state_dict().items()}
    config = dict(model.config)
    if old:
        for k in ("gate_weight", "gate_bias", "code_mean", "code_std"):
            del state[k]
        state["blend"] = model.blend(ds.transition).clone()
        for k in ("window", "time_scale", "gate"):
            del config[k]
    optimizer = {"state": {}, "param_groups": [{"lr": np.float64(1e-3), "betas": (0.5, 0.9)}]}
    return dict(version=CHECKPOINT_VERSION, kind="qtg", model_config=config, model=state, optimizer=optimizer,
                args=dict(model="qtg", epochs=5, lr=1e-3, base=base), epoch=3, step_in_epoch=0, global_step=99,
                best=4.5, stats=dict(root_mean=[float(x) for x in ds.root_mean], root_std=[float(x) for x in ds.root_std]),
                skeleton=dict(names=list(ds.joint_names), parents=[int(p) for p in ds.parents],
                              offsets=np.asarray(ds.offsets).tolist()),
                fps=ds.fps, data="sample.npz", license=dataset.LICENSE, attribution=dataset.ATTRIBUTION), model


@pytest.fixture(scope="module")
def ds(sample_cache):
    return dataset.load(sample_cache)


@pytest.fixture(scope="module")
def exported(ds, tmp_path_factory):
    """``(checkpoint dict, torch model, ckpt path, npz path, onnx path)`` via ``qtg export``."""
    tmp = tmp_path_factory.mktemp("export")
    ckpt, model = make_checkpoint(ds)
    path = tmp / "best.pt"
    torch.save(ckpt, path)
    npz, onnx_path = tmp / "qtg.npz", tmp / "qtg.onnx"
    assert cli.main(["export", str(path), "--npz", str(npz), "--onnx", str(onnx_path)]) == 0
    return ckpt, model, path, npz, onnx_path


def test_export_writes_both_files(exported, capsys):
    _, _, _, npz, onnx_path = exported
    for p in (npz, onnx_path):
        assert p.is_file() and 10_000 < p.stat().st_size < 2_000_000
        assert oct(p.stat().st_mode & 0o777) == "0o644"


def test_npz_holds_the_checkpoint(exported, ds):
    ckpt, model, _, npz, _ = exported
    weights, meta = rm.read(npz)
    state = model.state_dict()
    assert set(weights) == set(state)
    for k, v in state.items():
        np.testing.assert_array_equal(weights[k], v.numpy())
    assert meta["format"] == "qtg-weights" and meta["format_version"] == rm.FORMAT_VERSION
    assert meta["kind"] == "qtg" and meta["feedback"] == "latent" and meta["base_blend"] == "hermite"
    assert meta["model_config"] == dict(model.config)
    assert meta["skeleton"]["names"] == list(ds.joint_names)
    assert meta["skeleton"]["parents"] == [int(p) for p in ds.parents]
    np.testing.assert_allclose(meta["skeleton"]["offsets"], ds.offsets)
    np.testing.assert_array_equal(np.float32(meta["normalisation"]["root_mean"]), ds.root_mean)
    np.testing.assert_array_equal(np.float32(meta["normalisation"]["root_std"]), ds.root_std)
    assert meta["fps"] == ds.fps and meta["transition_length"] == ds.transition
    assert meta["license"] == dataset.LICENSE and meta["attribution"] == dataset.ATTRIBUTION
    assert meta["training"]["epoch"] == 3 and meta["training"]["global_step"] == 99
    assert meta["weights_sha256"] == rm.weights_hash({k: v.numpy() for k, v in state.items()})


def test_onnx_graph(exported):
    _, model, _, npz, onnx_path = exported
    graph = onnx.load(str(onnx_path))
    onnx.checker.check_model(graph, full_check=True)
    assert max(o.version for o in graph.opset_import if o.domain in ("", "ai.onnx")) >= 17
    dims = {v.name: [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim]
            for v in list(graph.graph.input) + list(graph.graph.output)}
    assert dims == {"past": ["batch", 2, 87], "target": ["batch", 2, 87], "transition": ["batch", 30, 87],
                    "confidence": ["batch"]}
    assert all(v.type.tensor_type.elem_type == onnx.TensorProto.FLOAT for v in graph.graph.input)
    assert not any(n.op_type in ("Loop", "Scan") for n in graph.graph.node)  # unrolled: one flat graph
    meta = exporter.onnx_meta(onnx_path)
    assert meta["weights_sha256"] == rm.read(npz)[1]["weights_sha256"]
    assert meta["skeleton"]["names"][0] == "Hips"


def test_onnx_runs_any_batch_and_matches_torch(exported):
    ort = pytest.importorskip("onnxruntime")
    _, model, _, _, onnx_path = exported
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    past, target = exporter.random_windows(5, 87, seed=3)
    for B in (1, 5):
        out = sess.run(None, {"past": past[:B], "target": target[:B]})[0]
        with torch.no_grad():
            ref = model(torch.from_numpy(past[:B]), torch.from_numpy(target[:B])).numpy()
        assert out.shape == (B, 30, 87)
        np.testing.assert_allclose(out, ref, atol=2e-4)


def test_torch_from_npz_rebuilds_the_model(exported):
    _, model, _, npz, _ = exported
    rebuilt = exporter.torch_from_npz(npz)
    for k, v in model.state_dict().items():
        assert torch.equal(rebuilt.state_dict()[k], v), k


def test_export_one_format(ds, tmp_path):
    ckpt, _ = make_checkpoint(ds, seed=1, window="none", base="lerp")
    path = tmp_path / "c.pt"
    torch.save(ckpt, path)
    assert cli.main(["export", str(path), "--npz", str(tmp_path / "a.npz")]) == 0
    assert (tmp_path / "a.npz").exists() and not (tmp_path / "a.onnx").exists()
    assert cli.main(["export", str(path), "--onnx", str(tmp_path / "b.onnx")]) == 0
    assert (tmp_path / "b.onnx").exists()
    assert rm.load_model(tmp_path / "a.npz").config["base"] == "lerp"


def test_export_licence_override_and_warning(ds, tmp_path, capsys):
    """A model trained on data without a licence says so on export; --license and
    --attribution set what the weight file and the graph carry."""
    ckpt, _ = make_checkpoint(ds, seed=1)
    ckpt.update(license=dataset.UNSPECIFIED, attribution=dataset.UNSPECIFIED)
    path = tmp_path / "c.pt"
    torch.save(ckpt, path)
    assert cli.main(["export", str(path), "--npz", str(tmp_path / "a.npz")]) == 0
    err = capsys.readouterr().err
    assert "license is unspecified" in err and "attribution is unspecified" in err
    assert rm.read(tmp_path / "a.npz")[1]["license"] == dataset.UNSPECIFIED
    assert cli.main(["export", str(path), "--npz", str(tmp_path / "b.npz"), "--onnx", str(tmp_path / "b.onnx"),
                     "--license", dataset.LICENSE, "--attribution", " Someone's capture "]) == 0
    assert "unspecified" not in capsys.readouterr().err
    for meta in (rm.read(tmp_path / "b.npz")[1], exporter.onnx_meta(tmp_path / "b.onnx")):
        assert (meta["license"], meta["attribution"]) == (dataset.LICENSE, "Someone's capture")
    assert cli.main(["export", str(path), "--npz", str(tmp_path / "c.npz"), "--license", "  "]) == 2
    assert "--license: empty" in capsys.readouterr().err and not (tmp_path / "c.npz").exists()


def test_export_checkpoint_from_before_the_window(ds, tmp_path):
    """A checkpoint written before QTG had its seam window (no 'window' buffer or option)."""
    ckpt, model = make_checkpoint(ds, seed=2, window="none", old=True)
    path = tmp_path / "old.pt"
    torch.save(ckpt, path)
    assert cli.main(["export", str(path), "--npz", str(tmp_path / "old.npz")]) == 0
    m = rm.load_model(tmp_path / "old.npz")
    assert m.config["window"] == "none" and m.config["time_scale"] == 30 and m.config["gate"] is False
    past, target = exporter.random_windows(3, 87)
    with torch.no_grad():
        ref = model(torch.from_numpy(past), torch.from_numpy(target)).numpy()
    np.testing.assert_allclose(m.run(past, target), ref, atol=2e-4)


def test_export_errors(ds, tmp_path, capsys):
    assert cli.main(["export", str(tmp_path / "missing.pt"), "--npz", str(tmp_path / "x.npz")]) == 2
    assert "no such checkpoint" in capsys.readouterr().err
    ckpt, _ = make_checkpoint(ds)
    torch.save(ckpt, tmp_path / "ok.pt")
    assert cli.main(["export", str(tmp_path / "ok.pt")]) == 2
    assert "give --npz OUT.npz and/or --onnx OUT.onnx" in capsys.readouterr().err
    torch.save(dict(ckpt, kind="rtn"), tmp_path / "rtn.pt")
    assert cli.main(["export", str(tmp_path / "rtn.pt"), "--npz", str(tmp_path / "x.npz")]) == 2
    assert "only QTG models are exported" in capsys.readouterr().err
    torch.save(dict(ckpt, version=99), tmp_path / "v.pt")
    assert cli.main(["export", str(tmp_path / "v.pt"), "--npz", str(tmp_path / "x.npz")]) == 2
    assert "checkpoint version 99" in capsys.readouterr().err
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert cli.main(["export", str(tmp_path / "junk.pt"), "--npz", str(tmp_path / "x.npz")]) == 2
    assert "junk.pt: not a readable QTG checkpoint (not a zip-format torch file)" in capsys.readouterr().err
    torch.save(dict(ckpt, extra=_Unsafe()), tmp_path / "unsafe.pt")  # a class a safe load must not build
    assert cli.main(["export", str(tmp_path / "unsafe.pt"), "--npz", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert "unsafe.pt: not a readable QTG checkpoint (it holds objects a safe (weights-only) load refuses: " \
           "Unsupported global: GLOBAL test_export._Unsafe was not an allowed global by default)" in err, err
    assert "weights_only` set to `False`" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.npz").exists()


class _Unsafe:
    """An object a weights-only load refuses to build."""


def test_shipped_files_are_small_and_paired():
    npz, onnx_path = os.path.join(SHIPPED, "qtg.npz"), os.path.join(SHIPPED, "qtg.onnx")
    assert os.path.getsize(npz) < 2_000_000 and os.path.getsize(onnx_path) < 2_000_000
    model = rm.load_model(npz)
    assert exporter.onnx_meta(onnx_path)["weights_sha256"] == model.sha256


def test_export_refuses_an_output_that_is_an_input_or_another_output(ds, tmp_path, capsys):
    """Issue 14 item 2: `--npz runE/best.pt` destroyed the checkpoint; `--npz X --onnx X`
    wrote both to one file."""
    ckpt, _ = make_checkpoint(ds)
    path = tmp_path / "best.pt"
    torch.save(ckpt, path)
    before = path.read_bytes()
    assert cli.main(["export", str(path), "--npz", str(path)]) == 2
    assert f"--npz {path} is an input file (the checkpoint)" in capsys.readouterr().err
    assert cli.main(["export", str(path), "--npz", str(tmp_path / "x"), "--onnx", str(tmp_path / "x")]) == 2
    assert "is named twice among the outputs" in capsys.readouterr().err
    assert path.read_bytes() == before and not (tmp_path / "x").exists()


def test_export_never_writes_over_its_data(ds, sample_cache, tmp_path, capsys):
    """Audit finding 2: ``qtg export CKPT --npz X --data X`` replaced the cache X (exit 0)."""
    ckpt, _ = make_checkpoint(ds)
    torch.save(ckpt, tmp_path / "best.pt")
    data = tmp_path / "data.npz"
    data.write_bytes(sample_cache.read_bytes())
    assert cli.main(["export", str(tmp_path / "best.pt"), "--npz", str(data), "--data", str(data)]) == 2
    assert f"--npz {data} is an input file (--data)" in one_line(capsys, "export")
    assert data.read_bytes() == sample_cache.read_bytes()


def one_line(capsys, command):
    """The one line of ``qtg COMMAND``'s error on stderr."""
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"qtg {command}: error: "), lines
    return lines[0]


def test_a_plain_pickle_checkpoint_is_one_line_and_no_warning(tmp_path, capsys):
    """Audit finding 24: torch's UserWarning on a pickle of another protocol came before
    the one-line error."""
    import pickle
    import warnings

    with open(tmp_path / "plain.pt", "wb") as f:
        pickle.dump({"version": 1}, f, protocol=4)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cli.main(["export", str(tmp_path / "plain.pt"), "--npz", str(tmp_path / "x.npz")]) == 2
    assert "plain.pt: not a readable QTG checkpoint" in one_line(capsys, "export")
    assert not [w for w in caught if "pickle protocol" in str(w.message)]


def test_check_refuses_what_is_no_graph_of_the_model_in_one_line(exported, tmp_path, capsys):
    """Audit findings 13 and 19: a cut or junk .onnx, or a .npz given as the graph, raised
    onnxruntime's InvalidProtobuf; a graph of another length, a broadcasting error."""
    _, _, _, npz, onnx_path = exported
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(onnx_path.read_bytes()[:1000])
    (tmp_path / "junk.onnx").write_bytes(b"junk " * 50)
    for graph in (cut, tmp_path / "junk.onnx", npz):
        assert cli.main(["check", str(npz), str(graph)]) == 2
        assert f"{graph}: not a readable ONNX graph" in one_line(capsys, "check")
    model = exporter.torch_from_npz(npz)
    short = exporter.export_onnx(model, str(tmp_path / "qtg-10.onnx"), length=10)
    assert cli.main(["check", str(npz), short]) == 2
    assert f"{short}: a graph of 10 frames, the model {npz} makes 30" in one_line(capsys, "check")


def test_check_data_errors_name_the_file_and_no_missing_option(exported, sample_clips, tmp_path, capsys):
    """Audit findings 12 and 20: a cut .bvh.gz as --data raised EOFError; clips of another
    skeleton were told to use --joints, which check does not have."""
    from test_bvh import SMALL

    _, _, _, npz, onnx_path = exported
    short = tmp_path / "short.bvh.gz"
    short.write_bytes(gzip.compress(gzip.decompress(sample_clips[0].read_bytes())[:400])[:200])
    assert cli.main(["check", str(npz), str(onnx_path), "--data", str(short)]) == 2
    assert f"{short}:" in one_line(capsys, "check")
    (tmp_path / "other.bvh").write_text(SMALL)
    assert cli.main(["check", str(npz), str(onnx_path), "--data", str(tmp_path / "other.bvh")]) == 2
    line = one_line(capsys, "check")
    assert "other.bvh: no joint" in line and "--data must hold clips of the model's skeleton" in line
    assert "--joints" not in line


@pytest.mark.parametrize("unit", [1.0, 0.01], ids=["cm", "metres"])
def test_export_creates_folders_and_checks_another_skeleton(tmp_path, capsys, unit):
    """Issue 13.2: exporting a model of another rig checked it on windows of the bundled
    sample (and failed); output folders had to exist. A rig left in metres (root_std
    ~0.05) failed the check on random windows drawn in cm."""
    mean, std = [0.0, 90.0 * unit, 0.0], [20.0 * unit, 5.0 * unit, 40.0 * unit]
    model = QTG(3 + 4 * 5, latent=8, hidden=16, gru=8, window="sine", root_mean=np.array(mean), root_std=np.array(std))
    with torch.no_grad():
        torch.nn.init.normal_(model.decoder[-1].weight, std=0.02)
    ckpt = dict(version=CHECKPOINT_VERSION, kind="qtg", model_config=dict(model.config), model=model.state_dict(),
                args={}, epoch=1, global_step=1, stats=dict(root_mean=mean, root_std=std),
                skeleton=dict(names=["a", "b", "c", "d", "e"], parents=[-1, 0, 1, 2, 3], offsets=[[0.0, 1.0, 0.0]] * 5),
                fps=30.0, license="CC0", attribution="test rig")
    torch.save(ckpt, tmp_path / "rig.pt")
    out = tmp_path / "new" / "folder"
    assert cli.main(["export", str(tmp_path / "rig.pt"), "--npz", str(out / "m.npz"), "--onnx", str(out / "m.onnx"),
                     "--onnx-lengths", "10"]) == 0
    text = capsys.readouterr().out
    assert "real windows" in text and "give --data" in text  # said, not silently skipped
    assert sorted(p.name for p in out.iterdir()) == ["m-10.onnx", "m.npz", "m.onnx"]
    assert rm.load_model(out / "m.npz").license == "CC0"
