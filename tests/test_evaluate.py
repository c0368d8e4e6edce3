"""``qtg evaluate``: window counts, values on motions with known answers, the results
files and their schema, determinism, and the QTG rows through the runtime API."""

import csv
import json
import math

import numpy as np
import pytest

import qtg_runtime
from qtg_export import cli, evaluate
from qtg_runtime import baselines, bvh, quat

FPS = 30
V = np.array([1.0, 0.0, 2.0])  # cm per frame
YAW = math.radians(2.0)  # per frame
# Clip lengths and their windows of 34 frames every 10: 0, 1, 2 and 3.
CLIPS = {"dataset-2_walk_normal_001.bvh": 33, "dataset-2_walk_normal_002.bvh": 34,
         "dataset-2_run_normal_001.bvh": 44, "dataset-2_walk-turn-left_normal_001.bvh": 60}


def steady_clip(frames):
    """A root moving at constant velocity V and turning at constant yaw rate; the
    spine never moves, so the only model joint is the root."""
    t = np.arange(frames, dtype=float)
    positions = np.zeros((frames, 2, 3))
    positions[:, 0] = np.array([20.0, 90.0, -30.0]) + t[:, None] * V
    positions[:, 1] = [0.0, 10.0, 0.0]
    rotations = np.tile(quat.identity(), (frames, 2, 1))
    rotations[:, 0] = quat.from_angle_axis(0.3 + YAW * t, np.array([0.0, 1.0, 0.0]))
    return bvh.Motion(names=["Hips", "Spine"], parents=np.array([-1, 0]), offsets=np.array([[0.0, 0, 0], [0, 10, 0]]),
                      positions=positions, rotations=rotations, frame_time=1.0 / FPS, end_sites=[(1, np.array([0.0, 5, 0]))])


@pytest.fixture(scope="module")
def steady_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("steady")
    for name, frames in CLIPS.items():
        bvh.save(folder / name, steady_clip(frames))
    return folder


def run(argv):
    assert cli.main(["evaluate", "--quiet"] + [str(a) for a in argv]) == 0


def load(out):
    with open(out / "results.json") as f:
        return json.load(f)


def test_window_count_and_exact_values_on_steady_motion(steady_folder, tmp_path):
    out = tmp_path / "eval"
    run(["--data", steady_folder, "--out", out, "--methods", "interpolation,inertialization,inertialization_spring,zero_velocity"])
    r = load(out)
    assert r["windows"] == 0 + 1 + 2 + 3
    assert r["clips"] == 4 and r["split"] == "all" and r["joints"] == ["Hips"]
    assert r["by_kind"] == {"walk": {"windows": 1, "clips": 2}, "walk-turn-left": {"windows": 3, "clips": 1},
                            "run": {"windows": 2, "clips": 1}}
    m = r["methods"]
    # Constant velocity and yaw rate: interpolation and both inertializations are exact.
    for name in ("interpolation", "inertialization", "inertialization_spring"):
        assert m[name]["mpjpe_cm"] == pytest.approx(0.0, abs=1e-3)
        assert m[name]["l2q"] == pytest.approx(0.0, abs=1e-4)
        assert m[name]["seam_velocity_jump_cm"] == pytest.approx(0.0, abs=1e-3)
    # Holding the last past frame: the error at frame t is the distance travelled, |V| t.
    zv = m["zero_velocity"]
    speed = float(np.linalg.norm(V))
    np.testing.assert_allclose(zv["mpjpe_cm_per_frame"], speed * np.arange(1, 31), rtol=1e-4)
    assert zv["mpjpe_cm"] == pytest.approx(speed * 15.5, rel=1e-4)
    assert zv["per_kind"]["run"]["windows"] == 2
    assert zv["per_kind"]["run"]["mpjpe_cm"] == pytest.approx(speed * 15.5, rel=1e-4)
    # Its seams: a velocity jump of |V| when it stops, and at the target a step of 31 V
    # (from the held frame to the first target frame) followed by V: a jump of 30 |V|.
    assert zv["seam_velocity_jump_start_cm"] == pytest.approx(speed, rel=1e-4)
    assert zv["seam_velocity_jump_end_cm"] == pytest.approx(30 * speed, rel=1e-4)
    gt = m["ground_truth"]
    assert gt["seam_velocity_jump_cm"] == pytest.approx(0.0, abs=1e-3)
    assert gt["foot_skate_cm"] is None  # no foot joints in this skeleton
    evaluate.validate(r, evaluate.RESULTS_SCHEMA)


def test_sample_cache_outputs_schema_and_determinism(sample_cache, tmp_path):
    methods = "interpolation,inertialization,zero_velocity"
    a, b = tmp_path / "a", tmp_path / "b"
    run(["--data", sample_cache, "--out", a, "--split", "all", "--methods", methods])
    run(["--data", sample_cache, "--out", b, "--split", "all", "--methods", methods, "--no-plot"])
    for name in ("results.json", "results.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
    r = load(a)
    evaluate.validate(r, evaluate.RESULTS_SCHEMA)
    assert set(r["methods"]) == {"interpolation", "inertialization", "zero_velocity", "ground_truth"}
    assert r["windows"] > 0 and r["clips"] == 6
    assert sum(k["windows"] for k in r["by_kind"].values()) == r["windows"]
    interp = r["methods"]["interpolation"]
    assert len(interp["mpjpe_cm_per_frame"]) == 30
    assert set(interp["per_kind"]) == set(r["by_kind"])
    # Interpolation error grows from the seams to the middle of the transition.
    f = interp["mpjpe_cm_per_frame"]
    assert f[0] < f[14] and f[-1] < f[14]
    assert r["methods"]["zero_velocity"]["mpjpe_cm"] > interp["mpjpe_cm"]
    gt = r["methods"]["ground_truth"]
    assert gt["foot_skate_cm"] is not None and gt["foot_skate_cm"] >= 0
    assert r["settings"]["foot_joints"] == ["Foot_L", "Toes_L", "Foot_R", "Toes_R"]
    with open(a / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [row["method"] for row in rows] == ["interpolation", "inertialization", "zero_velocity", "ground_truth"]
    assert float(rows[0]["mpjpe_cm"]) == pytest.approx(interp["mpjpe_cm"])
    md = (a / "results.md").read_text()
    assert "| Interpolation |" in md and "by motion kind" in md and "qtg evaluate" in md
    assert (a / "error_per_frame.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (b / "error_per_frame.png").exists()


def test_schema_rejects_broken_results(steady_folder, tmp_path):
    run(["--data", steady_folder, "--out", tmp_path, "--methods", "interpolation", "--no-plot"])
    r = load(tmp_path)
    evaluate.validate(r, evaluate.RESULTS_SCHEMA)
    broken = json.loads(json.dumps(r))
    del broken["methods"]["interpolation"]["mpjpe_cm"]
    with pytest.raises(ValueError, match="mpjpe_cm"):
        evaluate.validate(broken, evaluate.RESULTS_SCHEMA)
    broken = json.loads(json.dumps(r))
    broken["windows"] = "6"
    with pytest.raises(ValueError, match="windows"):
        evaluate.validate(broken, evaluate.RESULTS_SCHEMA)
    broken = json.loads(json.dumps(r))
    # Extra methods (torch checkpoints) are allowed, but must have every metric.
    broken["methods"]["magic"] = {"windows": 3}
    with pytest.raises(ValueError, match="magic"):
        evaluate.validate(broken, evaluate.RESULTS_SCHEMA)


def test_schema_is_valid_json_schema(steady_folder, tmp_path):
    jsonschema = pytest.importorskip("jsonschema")
    run(["--data", steady_folder, "--out", tmp_path, "--methods", "interpolation,zero_velocity", "--no-plot"])
    jsonschema.validate(load(tmp_path), evaluate.RESULTS_SCHEMA)


class FakeModel:
    """Stands in for the NumPy runtime model: interpolation behind generate_transition."""

    joint_names = ["Hips"]

    def generate_transition(self, past_root, past_rot, target_root, target_rot):
        return baselines.interpolation(past_root, past_rot, target_root, target_rot)


def test_qtg_rows_go_through_the_runtime_api(steady_folder, tmp_path, monkeypatch):
    monkeypatch.setattr(qtg_runtime, "load_model", lambda path=None: FakeModel(), raising=False)
    run(["--data", steady_folder, "--out", tmp_path, "--no-plot"])
    r = load(tmp_path)
    assert set(r["methods"]) == {"qtg", "interpolation", "inertialization", "zero_velocity", "ground_truth"}
    q, i = dict(r["methods"]["qtg"]), dict(r["methods"]["interpolation"])
    assert q == i
    assert r["unavailable"] == {}


def test_qtg_unavailable_is_noted_or_an_error(steady_folder, tmp_path, monkeypatch, capsys):
    monkeypatch.delattr(qtg_runtime, "load_model", raising=False)
    run(["--data", steady_folder, "--out", tmp_path, "--no-plot"])
    r = load(tmp_path)
    assert "qtg" not in r["methods"] and "qtg" in r["unavailable"]
    assert "Not evaluated: qtg" in (tmp_path / "results.md").read_text()
    # Asked for by name, a missing model is an error.
    assert cli.main(["evaluate", "--quiet", "--data", str(steady_folder), "--out", str(tmp_path / "x"), "--methods", "qtg"]) == 2
    assert "qtg" in capsys.readouterr().err


def test_kind_pattern_and_user_errors(steady_folder, tmp_path, capsys):
    run(["--data", steady_folder, "--out", tmp_path, "--methods", "interpolation", "--no-plot",
         "--kind-pattern", r"_(normal)_"])
    assert load(tmp_path)["by_kind"] == {"normal": {"windows": 6, "clips": 4}}
    for argv, message in ((["--methods", "cubic"], "unknown"), (["--kind-pattern", "walk"], "group"),
                          (["--kind-pattern", "("], "regular expression"), (["--stride", "0"], "stride")):
        code = cli.main(["evaluate", "--quiet", "--data", str(steady_folder), "--out", str(tmp_path / "e")] + argv)
        assert code == 2
        assert message in capsys.readouterr().err
    code = cli.main(["evaluate", "--quiet", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "e")])
    assert code == 2 and "no such" in capsys.readouterr().err


def test_cache_uses_its_test_split(steady_folder, tmp_path):
    from qtg_export import dataset

    cache = tmp_path / "steady.npz"
    dataset.prepare(steady_folder, cache, dataset.Config(test_fraction=1.0), progress=False)  # every clip in test
    run(["--data", cache, "--out", tmp_path / "a", "--methods", "interpolation", "--no-plot"])
    r = load(tmp_path / "a")
    assert r["split"] == "test" and r["clips"] == 4 and r["windows"] == 6
    assert r["settings"]["stats"] == "evaluated windows"  # no train split to take L2P's statistics from
    code = cli.main(["evaluate", "--quiet", "--data", str(cache), "--out", str(tmp_path / "b"), "--split", "train"])
    assert code == 2


class OtherSkeleton(FakeModel):
    joint_names = ["Pelvis"]


def test_qtg_model_of_another_skeleton_is_refused(steady_folder, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(qtg_runtime, "load_model", lambda path=None: OtherSkeleton(), raising=False)
    run(["--data", steady_folder, "--out", tmp_path, "--no-plot"])
    assert "Pelvis" in load(tmp_path)["unavailable"]["qtg"]
    code = cli.main(["evaluate", "--quiet", "--data", str(steady_folder), "--out", str(tmp_path / "x"), "--methods", "qtg,interpolation"])
    assert code == 2 and "joints" in capsys.readouterr().err


def test_compare_with_interpolation_counts_worse_windows_and_frames():
    from qtg_export.evaluate import compare_with_interpolation

    interp = np.array([[1.0, 2.0], [1.0, 2.0], [4.0, 4.0]])
    other = np.array([[0.5, 1.0], [2.0, 2.0], [1.0, 1.0]])  # worse on window 1 only
    groups = {"a": np.array([0, 1]), "b": np.array([2])}
    out = compare_with_interpolation({"interpolation": interp, "other": other}, groups)
    assert set(out) == {"other"}
    assert out["other"]["windows_worse"] == pytest.approx(1 / 3)
    # frame means: other (3.5/3, 4/3) against interpolation (6/3, 8/3)
    assert out["other"]["worst_frame_ratio"] == pytest.approx(3.5 / 6)
    assert out["other"]["per_kind"]["a"] == {"windows_worse": 0.5, "worst_frame_ratio": pytest.approx(2.5 / 2)}
    assert out["other"]["per_kind"]["b"]["windows_worse"] == 0.0
    assert compare_with_interpolation({"other": other}, groups) == {}


def test_a_torch_checkpoint_evaluates_like_its_numpy_export(sample_cache, tmp_path):
    pytest.importorskip("torch")
    from qtg_export import exporter, train

    ckpt = train.train(sample_cache, tmp_path / "run", max_steps=3, latent=8, hidden=16, gru=12, batch=8,
                       lr=1e-2, progress=False, val_max_windows=4)
    npz = tmp_path / "m.npz"
    exporter.export_npz(exporter.load_checkpoint(ckpt), npz)
    out = tmp_path / "eval"
    assert cli.main(["evaluate", "--data", str(sample_cache), "--out", str(out), "--split", "all", "--quiet",
                     "--no-plot", "--model", str(npz), "--methods", "qtg,interpolation",
                     "--checkpoint", f"torch_qtg={ckpt}"]) == 0
    results = json.loads((out / "results.json").read_text())
    a, b = results["methods"]["qtg"], results["methods"]["torch_qtg"]
    assert a["mpjpe_cm"] > 0
    assert b["mpjpe_cm"] == pytest.approx(a["mpjpe_cm"], abs=1e-3)
    assert "torch_qtg" in results["vs_interpolation"]


def test_checkpoint_option_needs_name_and_path(sample_cache, tmp_path, capsys):
    assert cli.main(["evaluate", "--data", str(sample_cache), "--out", str(tmp_path), "--quiet", "--split", "all",
                     "--checkpoint", "no-equals-sign"]) == 2
    assert "expected NAME=PATH" in capsys.readouterr().err
