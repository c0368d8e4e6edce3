"""The own-data path end to end on rigs that are not ours, written here (issue 13).

- a CMU-like rig (31 joints, Y-up, bones along Y) in metres at 120 fps, two actors whose
  bone lengths differ by 7%, a few clips of 60 frames at 30 fps;
- our skeleton under prefixed names ("Beta:Hips", ...), in metres at 120 fps, one clip's
  bones 5% longer.

For each: ``qtg prepare --units m`` with a licence -> ``qtg train`` (3 steps of a tiny
model) -> ``qtg export`` (both files, checked) -> ``qtg check`` -> ``load_model`` ->
``generate_transition`` -> ``qtg evaluate`` -> ``qtg generate --units m``, all through
``qtg_export.cli.main``; the licence is asserted in the cache, the checkpoint, the weight
file and the ONNX metadata. Then the units and feet options of prepare and evaluate.

Expected values come from the source clips (their offsets and root positions times
100), not from the code under test.
"""

import contextlib
import io
import json
import warnings

import numpy as np
import pytest

import qtg_runtime
from qtg_export import cli, dataset
from qtg_runtime import bvh, rig
from test_rig import at_120_in_metres, cmu_clip, fk

pytest.importorskip("torch")
pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

LICENSE, ATTRIBUTION = "CC0", "Test rig"
WALKS = ("dataset-2_walk_normal_006.bvh.gz", "dataset-2_walk_normal_013.bvh.gz")
FRAMES = 60  # per clip, at 30 fps (240 at the files' 120 fps)


def clip_names(prefix, counts, kind="walk"):
    """``[(split, name)]``: names ``PREFIX_KIND_NNN.bvh`` whose hashed split
    (:func:`qtg_export.dataset.clip_split`) is the one wanted, ``counts`` per split."""
    config, out, i = dataset.Config(), [], 0
    for split, n in counts.items():
        got = 0
        while got < n:
            name = f"{prefix}_{kind}_{i:03d}.bvh"
            i += 1
            if dataset.clip_split(name, config) == split:
                out.append((split, name))
                got += 1
    return out


def cmu_rig(folder):
    """Two actors of the CMU-like rig (bones x1 and x1.07), 3 clips each; ``{name: bone scale}``."""
    scales = {}
    k = 0
    for actor, s in (("actorA", 1.0), ("actorB", 1.07)):
        for _, name in clip_names(actor, {"train": 1, "val": 1, "test": 1}):
            bvh.save(folder / name, cmu_clip(s, frames=4 * FRAMES, phase=0.6 * k))
            scales[name] = s
            k += 1
    return scales


def beta_rig(folder, sample_dir):
    """Our skeleton as "Beta:..." joints in metres at 120 fps: 60-frame pieces of two
    sample walks, the second walk's bones 5% longer; ``{name: bone scale}``."""
    walks = [bvh.load(sample_dir / w) for w in WALKS]
    scales = {}
    for k, (_, name) in enumerate(clip_names("beta", {"train": 2, "val": 1, "test": 1})):
        m, s = walks[k % 2], (1.0, 1.05)[k % 2]
        start = 30 * (k // 2)
        piece = bvh.Motion(names=m.names, parents=m.parents, offsets=m.offsets, positions=m.positions[start:start + FRAMES],
                           rotations=m.rotations[start:start + FRAMES], frame_time=m.frame_time, channels=m.channels,
                           end_sites=m.end_sites)
        bvh.save(folder / name, at_120_in_metres(rig.scale_motion(piece, s), "Beta:"))
        scales[name] = s
    return scales


def qtg(*argv):
    """``(exit code, stdout, stderr)`` of ``qtg ARGV`` (through ``cli.main``; an option
    argparse refuses exits 2)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main([str(a) for a in argv])
        except SystemExit as e:
            code = e.code
    return code, out.getvalue(), err.getvalue()


def ok(*argv):
    """``(stdout, stderr)`` of ``qtg ARGV``, asserted to exit 0 with no traceback and no
    NumPy RuntimeWarning (an empty mean, a division by zero)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code, out, err = qtg(*argv)
    assert code == 0, f"qtg {argv[0]} exited {code}: {err}"
    assert "Traceback" not in out + err
    runtime = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert not runtime, f"qtg {argv[0]}: {runtime}"
    return out, err


@pytest.fixture(scope="module", params=["cmu", "beta"])
def path(request, tmp_path_factory, sample_dir):
    """The whole path on one rig: ``dict(folder, scales, work, outputs)``, every step asserted to exit 0."""
    work = tmp_path_factory.mktemp(request.param)
    folder = work / "clips"
    folder.mkdir()
    scales = cmu_rig(folder) if request.param == "cmu" else beta_rig(folder, sample_dir)
    c, run, m_npz, m_onnx = work / "c.npz", work / "run", work / "m.npz", work / "m.onnx"
    outputs = {}
    outputs["prepare"] = ok("prepare", "--data", folder, "--out", c, "--units", "m", "--license", LICENSE,
                            "--attribution", ATTRIBUTION, "--quiet", "--holdout-kinds", "")
    outputs["train"] = ok("train", "--data", c, "--out", run, "--max-steps", 3, "--batch", 8, "--latent", 8,
                          "--hidden", 16, "--gru", 8, "--val-max-windows", 8, "--quiet")
    outputs["export"] = ok("export", run / "best.pt", "--npz", m_npz, "--onnx", m_onnx, "--data", c)
    outputs["check"] = ok("check", m_npz, m_onnx, "--data", c)
    outputs["evaluate"] = ok("evaluate", "--data", c, "--model", m_npz, "--out", work / "ev", "--quiet", "--no-plot")
    outputs["evaluate_bvh"] = ok("evaluate", "--data", folder, "--units", "m", "--model", m_npz, "--out", work / "ev-bvh",
                                 "--quiet", "--no-plot", "--methods", "qtg,interpolation")
    clip = sorted(scales)[0]
    outputs["generate"] = ok("generate", "--model", m_npz, "--clip", folder / clip, "--at", 100, "--out", work / "o.bvh",
                             "--units", "m")
    return dict(name=request.param, folder=folder, scales=scales, work=work, clip=clip, outputs=outputs)


def test_prepare_makes_cm_and_keeps_each_clips_bones(path):
    ds = dataset.load(path["work"] / "c.npz")
    assert ds.scale == 100.0 and json.loads(str(ds.data["config"]))["scale"] == 100.0
    assert ds.license == LICENSE and ds.attribution == ATTRIBUTION
    assert "lengths x 100 (m) to cm" in path["outputs"]["prepare"][0]
    assert "warning: the median bone" not in path["outputs"]["prepare"][1]
    # Each clip's offsets are its file's, times 100 (the model joints' rows).
    for i, name in enumerate(ds.names):
        motion = bvh.load(path["folder"] / name)
        idx = [motion.names.index(j) for j in ds.joint_names]
        assert np.allclose(ds.clip_offsets[i, 1:], motion.offsets[idx][1:] * 100.0, atol=1e-3)
        root = fk(motion)[1][0, idx[0]]  # the model root's world position in frame 0 (kept by resampling)
        assert np.allclose(ds.clip(i)[0][0], root * 100.0, atol=1e-3)
    # Two skeletons of bone lengths in one cache (x1 and x1.07 or x1.05).
    s = np.array([path["scales"][n] for n in ds.names])
    longer, shorter = ds.clip_offsets[s > 1][0], ds.clip_offsets[s == 1][0]
    assert not np.allclose(longer, shorter, atol=0.1)
    assert np.allclose(longer[1:], shorter[1:] * s.max(), atol=1e-3)


def test_the_licence_reaches_the_checkpoint_the_weight_file_and_the_onnx_graph(path):
    from qtg_export import checkpoint, exporter

    ckpt = checkpoint.load(path["work"] / "run" / "best.pt")
    assert (ckpt["license"], ckpt["attribution"]) == (LICENSE, ATTRIBUTION)
    model = qtg_runtime.load_model(path["work"] / "m.npz")
    assert (model.license, model.attribution) == (LICENSE, ATTRIBUTION)
    meta = exporter.onnx_meta(path["work"] / "m.onnx")
    assert (meta["license"], meta["attribution"]) == (LICENSE, ATTRIBUTION)
    assert "unspecified" not in path["outputs"]["prepare"][1] + path["outputs"]["export"][1]


def test_the_export_is_checked_on_the_rigs_own_windows(path):
    out, _ = path["outputs"]["export"]
    assert "real B=1" in out and "FAILED" not in out  # windows of --data, not only random ones
    assert (path["work"] / "m.npz").stat().st_size > 0 and (path["work"] / "m.onnx").stat().st_size > 0
    assert "real B=1" in path["outputs"]["check"][0]


def test_the_model_generates_on_a_window_of_the_rig(path):
    ds = dataset.load(path["work"] / "c.npz")
    model = qtg_runtime.load_model(path["work"] / "m.npz")
    assert list(model.joint_names) == ds.joint_names and model.fps == 30.0
    pos, rot = ds.world_windows(ds.window_index("test")[:2])
    root, q = model.generate_transition(pos[:, :2], rot[:, :2], pos[:, -2:], rot[:, -2:])
    T = model.transition_length
    assert root.shape == (2, T, 3) and q.shape == (2, T, len(ds.joint_names), 4)
    assert np.isfinite(root).all() and np.allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-4)
    # In cm: a walk's root moves tens of cm over the gap, and the path stays near the context's.
    gap = np.linalg.norm(pos[:, -2, [0, 2]] - pos[:, 1, [0, 2]], axis=-1)
    assert (gap > 20).all()
    assert (np.linalg.norm(root[:, :, [0, 2]] - pos[:, 1:2, [0, 2]], axis=-1) < 3 * gap[:, None] + 50).all()


def test_evaluate_runs_the_model_on_the_cache(path):
    r = json.loads((path["work"] / "ev" / "results.json").read_text())
    methods = r["by_length"]["30"]["methods"]
    assert r["split"] == "test" and r["clips"] >= 1 and "qtg" in methods and r["unavailable"] == {}
    assert 0 < methods["qtg"]["mpjpe_cm"] < 1e3 and 0 < methods["interpolation"]["mpjpe_cm"] < 1e3
    assert len(r["settings"]["foot_joints"]) == 4 and r["settings"]["foot_metrics_unavailable"] is None


def test_evaluate_runs_the_model_on_the_rigs_bvh_files_in_metres(path):
    r = json.loads((path["work"] / "ev-bvh" / "results.json").read_text())
    ds = dataset.load(path["work"] / "c.npz")
    assert r["split"] == "all" and r["clips"] == len(ds.names) and r["joints"] == ds.joint_names
    # The same clips as the cache (its test split a part of them): errors of the same size, in cm.
    cache = json.loads((path["work"] / "ev" / "results.json").read_text())["by_length"]["30"]["methods"]
    mine = r["by_length"]["30"]["methods"]
    assert set(mine) == {"qtg", "interpolation", "ground_truth"}
    assert 0.2 < mine["interpolation"]["mpjpe_cm"] / cache["interpolation"]["mpjpe_cm"] < 5


def test_generate_writes_the_clip_back_in_metres(path):
    clip = bvh.load(path["folder"] / path["clip"])
    out = bvh.load(path["work"] / "o.bvh")
    assert out.names == clip.names and np.allclose(out.offsets, clip.offsets, atol=1e-5)  # the file's units
    assert out.frames == 34 and abs(out.frame_time - 1 / 30) < 1e-9
    assert np.allclose(out.positions[:2, 0], clip.positions[[96, 100], 0], atol=1e-5)  # past: file frames 96, 100
    assert "lengths x 0.01 of the model's cm" in path["outputs"]["generate"][0]


# ----------------------------------------------------------------------------- units and feet (no model)


@pytest.fixture(scope="module")
def cmu_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cmu-clips")
    cmu_rig(folder)
    return folder


def interpolation_mpjpe(tmp_path, *argv):
    ok("evaluate", *argv, "--out", tmp_path, "--methods", "interpolation", "--quiet", "--no-plot", "--split", "all")
    return json.loads((tmp_path / "results.json").read_text())["by_length"]["30"]["methods"]["interpolation"]["mpjpe_cm"]


def test_units_scale_and_their_errors(cmu_folder, tmp_path):
    m = interpolation_mpjpe(tmp_path / "m", "--data", cmu_folder, "--units", "m")
    assert interpolation_mpjpe(tmp_path / "s", "--data", cmu_folder, "--scale", 100) == pytest.approx(m, rel=1e-6)
    assert interpolation_mpjpe(tmp_path / "cm", "--data", cmu_folder) == pytest.approx(m / 100, rel=1e-3)
    # A cache prepared in metres evaluates like the folder; it takes no other scale.
    ok("prepare", "--data", cmu_folder, "--out", tmp_path / "c.npz", "--units", "m", "--quiet")
    assert interpolation_mpjpe(tmp_path / "c", "--data", tmp_path / "c.npz") == pytest.approx(m, rel=1e-5)
    code, _, err = qtg("evaluate", "--data", tmp_path / "c.npz", "--out", tmp_path / "x", "--units", "inch")
    assert code == 2 and "c.npz" in err and "scaled its clips by 100" in err and err.count("\n") == 1
    # Left in metres, prepare warns.
    _, err = ok("prepare", "--data", cmu_folder, "--out", tmp_path / "cm.npz", "--quiet")
    assert "median bone is 0.161 cm" in err and "metres (--units m)" in err
    assert "no license or attribution given" in err and "pass --license and --attribution" in err  # none given here
    for bad in (["--units", "m", "--scale", "2"], ["--units", "yard"], ["--scale", "0"], ["--scale", "nan"]):
        code, _, err = qtg("prepare", "--data", cmu_folder, "--out", tmp_path / "b.npz", *bad)
        assert code == 2 and err.count("\n") == 1 and ("--units" in err or "--scale" in err)
    assert not (tmp_path / "b.npz").exists()


def test_inch_and_scale_agree_in_the_cache(cmu_folder, tmp_path):
    ok("prepare", "--data", cmu_folder, "--out", tmp_path / "i.npz", "--units", "inch", "--quiet")
    ok("prepare", "--data", cmu_folder, "--out", tmp_path / "s.npz", "--scale", "2.54", "--quiet")
    a, b = dataset.load(tmp_path / "i.npz"), dataset.load(tmp_path / "s.npz")
    assert a.scale == b.scale == 2.54
    assert np.array_equal(a.clip_offsets, b.clip_offsets) and np.array_equal(a.data["root_pos"], b.data["root_pos"])


def renamed_feet(folder):
    """The CMU rig with feet named so that no name says foot, ankle or toe."""
    rename = {"LeftFoot": "LPaw", "RightFoot": "RPaw", "LeftToeBase": "LClaw", "RightToeBase": "RClaw"}
    for k, s in enumerate((1.0, 1.07)):
        motion = cmu_clip(s, frames=4 * FRAMES, phase=0.6 * k)
        motion.names = [rename.get(n, n) for n in motion.names]
        bvh.save(folder / f"paws_walk_{k:03d}.bvh", motion)


def test_evaluate_says_foot_metrics_are_unavailable_and_takes_feet(tmp_path):
    folder = tmp_path / "paws"
    folder.mkdir()
    renamed_feet(folder)
    common = ("--data", folder, "--units", "m", "--methods", "interpolation", "--quiet", "--no-plot")
    out, err = ok("evaluate", *common, "--out", tmp_path / "none")
    r = json.loads((tmp_path / "none" / "results.json").read_text())
    assert r["settings"]["foot_joints"] == [] and "--feet LEFT,RIGHT" in r["settings"]["foot_metrics_unavailable"]
    assert "warning: foot metrics unavailable" in err and "--feet" in err
    assert "Not evaluated: foot metrics" in (tmp_path / "none" / "results.md").read_text()
    assert "Not evaluated: foot metrics" in out
    assert r["by_length"]["30"]["methods"]["ground_truth"]["foot_skate_cm"] is None

    out, err = ok("evaluate", *common, "--out", tmp_path / "paws-out", "--feet", "LPaw,RPaw")
    r = json.loads((tmp_path / "paws-out" / "results.json").read_text())
    assert r["settings"]["foot_joints"] == ["LPaw", "LClaw", "RPaw", "RClaw"]
    assert r["settings"]["foot_metrics_unavailable"] is None and "foot metrics unavailable" not in err
    assert r["by_length"]["30"]["methods"]["ground_truth"]["foot_contact_share"] is not None
    assert "Not evaluated: foot metrics" not in (tmp_path / "paws-out" / "results.md").read_text()

    for bad, says in ((["--feet", "LPaw"], "expected LEFT,RIGHT"), (["--feet", "Nope,RPaw"], "Nope")):
        code, _, err = qtg("evaluate", *common, "--out", tmp_path / "bad", *bad)
        assert code == 2 and says in err and err.count("\n") == 1, err
