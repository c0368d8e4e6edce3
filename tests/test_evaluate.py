"""``qtg evaluate``: window counts per length, values on motions with known answers (per
kind, per source, against interpolation, the confidence), the results files and their
schema (validated with jsonschema), determinism, and the QTG rows through the runtime API."""

import csv
import gzip
import json
import math
import os

import jsonschema
import numpy as np
import pytest

import qtg_runtime
from qtg_export import cli, dataset, evaluate, report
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
    run(["--data", steady_folder, "--out", out, "--lengths", "10,30",
         "--methods", "interpolation,inertialization,inertialization_spring,zero_velocity"])
    r = load(out)
    jsonschema.validate(r, evaluate.RESULTS_SCHEMA)
    assert r["clips"] == 4 and r["split"] == "all" and r["joints"] == ["Hips"] and r["lengths"] == [10, 30]
    assert r["model"] is None  # no qtg row ran
    assert r["holdout_kinds"] == list(dataset.DEFAULT_HOLDOUT_KINDS)  # BVH sources are split with the default config
    thirty, ten = r["by_length"]["30"], r["by_length"]["10"]
    assert thirty["windows"] == 0 + 1 + 2 + 3
    assert thirty["by_kind"] == {"walk": {"windows": 1, "clips": 2}, "walk-turn-left": {"windows": 3, "clips": 1},
                                 "run": {"windows": 2, "clips": 1}}
    # Windows of 2 + 10 + 2 = 14 frames every 10 in clips of 33, 34, 44, 60 frames: 2 + 3 + 4 + 5.
    assert ten["windows"] == 14
    assert ten["by_kind"]["walk"] == {"windows": 5, "clips": 2}
    speed = float(np.linalg.norm(V))
    for n, part in ((30, thirty), (10, ten)):
        m = part["methods"]
        # Constant velocity and yaw rate: interpolation and both inertializations are exact.
        for name in ("interpolation", "inertialization", "inertialization_spring"):
            assert m[name]["mpjpe_cm"] == pytest.approx(0.0, abs=1e-3)
            assert m[name]["l2q"] == pytest.approx(0.0, abs=1e-4)
            assert m[name]["seam_velocity_jump_cm"] == pytest.approx(0.0, abs=1e-3)
        # Holding the last past frame: the error at frame t is the distance travelled, |V| t.
        zv = m["zero_velocity"]
        np.testing.assert_allclose(zv["mpjpe_cm_per_frame"], speed * np.arange(1, n + 1), rtol=1e-4)
        assert zv["mpjpe_cm"] == pytest.approx(speed * (n + 1) / 2, rel=1e-4)
        assert zv["mpjpe_cm_first3"] == pytest.approx(speed * 2, rel=1e-4)
        assert zv["per_kind"]["run"]["mpjpe_cm"] == pytest.approx(speed * (n + 1) / 2, rel=1e-4)
        # Its seams: a velocity jump of |V| when it stops, and at the target a step of
        # (n + 1) V from the held frame followed by V: a jump of n |V|.
        assert zv["seam_velocity_jump_start_cm"] == pytest.approx(speed, rel=1e-4)
        assert zv["seam_velocity_jump_end_cm"] == pytest.approx(n * speed, rel=1e-4)
        gt = m["ground_truth"]
        assert gt["seam_velocity_jump_cm"] == pytest.approx(0.0, abs=1e-3)
        assert gt["foot_skate_cm"] is None and zv["foot_contact_accuracy"] is None  # no foot joints here
        # Interpolation is exact: every ratio to it is undefined, and no window is better.
        assert part["vs_interpolation"]["zero_velocity"]["ratio"] is None
        assert part["vs_interpolation"]["zero_velocity"]["windows_worse"] == 1.0


# ----------------------------------------------------------------------------- a cache built here, two kinds

N = 10  # transition length of the hand computations (not the cache's 30)
OFFSET = 1.0  # cm: the fake model's constant error on top of interpolation's
ACCEL = {"walk": 0.1, "wave": 0.02}  # cm per frame^2, per kind
SOURCE = {"walk": "bandai-namco-2-locomotion", "wave": "bandai-namco-2-gestures"}
FRAMES = {"dataset-2_walk_normal_001.bvh": 40, "dataset-2_walk_normal_002.bvh": 24,
          "dataset-2_wave_normal_001.bvh": 34}  # windows of 14 every 10: 3, 2, 3


def accelerating_cache(path):
    """A cache of a one-joint skeleton whose root accelerates along x at ``ACCEL[kind]``:
    x(s) = a s^2 / 2. Interpolating from the last past frame to the first target frame
    is then off by the chord's height, ``a t (N + 1 - t) / 2`` at generated frame t."""
    names = list(FRAMES)
    kinds = [dataset.clip_kind(n) for n in names]
    pos, starts = [], [0]
    for name, kind in zip(names, kinds):
        s = np.arange(FRAMES[name], dtype=float)
        p = np.zeros((len(s), 3))
        p[:, 0], p[:, 1] = ACCEL[kind] * s * s / 2, 90.0
        pos.append(p)
        starts.append(starts[-1] + len(s))
    F = starts[-1]
    data = dict(version=np.array(dataset.CACHE_VERSION), config=np.array(dataset.Config(joints=["Hips"]).to_json()),
                names=np.array(names), kinds=np.array(kinds), sources=np.array([SOURCE[k] for k in kinds]),
                splits=np.array(["test"] * len(names)), starts=np.array(starts),
                root_pos=np.concatenate(pos).astype(np.float32), rot=np.tile(quat.identity(), (F, 1, 1)).astype(np.float32),
                joint_names=np.array(["Hips"]), parents=np.array([-1]), offsets=np.zeros((1, 3), np.float32),
                clip_offsets=np.zeros((len(names), 1, 3), np.float32), fps=np.array(float(FPS)),
                license=np.array("test data"), attribution=np.array("made in test_evaluate.py"),
                root_mean=np.zeros(3, np.float32), root_std=np.ones(3, np.float32))
    np.savez(path, **data)
    return path


def chord(a, frames):
    """Interpolation's mean error over generated frames ``frames`` (1-based) of an N-frame gap."""
    t = np.asarray(frames, float)
    return float(np.mean(a * t * (N + 1 - t) / 2))


class ConfidentModel:
    """A runtime model stand-in: interpolation moved OFFSET cm along x, at any length, with
    a confidence of 1 on fast-accelerating context (walk) and 0.25 on slow (wave)."""

    joint_names = ("Hips",)
    transition_length = 30
    fps = 30.0

    def generate_transition(self, past_root, past_rot, target_root, target_rot, length=30, return_confidence=False):
        root, rot = baselines.interpolation(past_root, past_rot, target_root, target_rot, length=length)
        root = root + np.array([OFFSET, 0.0, 0.0])
        # The velocity gained between the past and the target: a (N + 2).
        gain = (target_root[:, 1, 0] - target_root[:, 0, 0]) - (past_root[:, 1, 0] - past_root[:, 0, 0])
        confidence = np.where(gain > 0.05 * (length + 2), 1.0, 0.25)
        return (root, rot, confidence) if return_confidence else (root, rot)


def test_per_kind_and_per_source_summaries_match_a_hand_computation(tmp_path, monkeypatch):
    monkeypatch.setattr(qtg_runtime, "load_model", lambda path=None: ConfidentModel())
    cache = accelerating_cache(tmp_path / "two-kinds.npz")
    run(["--data", cache, "--out", tmp_path / "out", "--lengths", str(N), "--methods", "qtg,interpolation", "--no-plot"])
    r = load(tmp_path / "out")
    jsonschema.validate(r, evaluate.RESULTS_SCHEMA)
    part = r["by_length"][str(N)]
    assert part["windows"] == 8
    assert part["by_kind"] == {"walk": {"windows": 5, "clips": 2}, "wave": {"windows": 3, "clips": 1}}
    assert part["by_source"] == {"bandai-namco-2-gestures": {"windows": 3, "clips": 1},
                                 "bandai-namco-2-locomotion": {"windows": 5, "clips": 2}}
    frames = np.arange(1, N + 1)
    vs = part["vs_interpolation"]["qtg"]
    ratios = {}
    for kind, a in ACCEL.items():
        interp, first = chord(a, frames), chord(a, [1, 2, 3])  # the chord lies above the curve: +OFFSET adds
        c = vs["per_kind"][kind]
        assert part["methods"]["interpolation"]["per_kind"][kind]["mpjpe_cm"] == pytest.approx(interp, rel=1e-4)
        assert c["interpolation_mpjpe_cm"] == pytest.approx(interp, rel=1e-4)
        assert c["mpjpe_cm"] == pytest.approx(interp + OFFSET, rel=1e-4)
        assert c["ratio"] == pytest.approx((interp + OFFSET) / interp, rel=1e-4)
        assert c["first3_cm"] == pytest.approx(first + OFFSET, rel=1e-4)
        assert c["first3_ratio"] == pytest.approx((first + OFFSET) / first, rel=1e-4)
        assert c["windows_worse"] == 1.0
        assert vs["per_source"][SOURCE[kind]]["ratio"] == pytest.approx(c["ratio"], rel=1e-6)  # one kind per source
        ratios[kind] = (interp + OFFSET) / interp
    assert ratios["wave"] > 2 * ratios["walk"]  # the small-scale kind suffers most from the same offset
    assert vs["mean_kind_ratio"] == pytest.approx(np.mean(list(ratios.values())), rel=1e-4)
    overall = (5 * chord(ACCEL["walk"], frames) + 3 * chord(ACCEL["wave"], frames)) / 8
    assert vs["ratio"] == pytest.approx((overall + OFFSET) / overall, rel=1e-4)
    assert vs["mean_kind_ratio"] > vs["ratio"]  # the pooled mean hides the gesture windows
    conf = part["confidence"]["qtg"]
    assert conf["per_kind"]["walk"] == {"windows": 5, "mean": 1.0, "min": 1.0, "q25": 1.0, "median": 1.0, "q75": 1.0, "max": 1.0}
    assert conf["per_kind"]["wave"]["mean"] == pytest.approx(0.25)
    # Eight windows sorted, three at 0.25 then five at 1: the 25th percentile sits at index
    # 0.25 * 7 = 1.75 (between two 0.25), the median at 3.5 (between two 1s).
    assert conf["mean"] == pytest.approx((3 * 0.25 + 5) / 8)
    assert conf["q25"] == 0.25 and conf["median"] == 1.0 and conf["min"] == 0.25 and conf["max"] == 1.0
    assert "interpolation" not in part["confidence"]
    md = (tmp_path / "out" / "results.md").read_text()
    assert "mean of per-kind ratios" in md and "bandai-namco-2-gestures" in md and "Confidence of QTG" in md
    with open(tmp_path / "out" / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    wave = next(row for row in rows if row["method"] == "qtg" and row["group"] == "kind" and row["name"] == "wave")
    assert float(wave["ratio"]) == pytest.approx(ratios["wave"], rel=1e-4) and wave["length"] == str(N)
    assert float(wave["confidence_mean"]) == pytest.approx(0.25)


class FixedLengthModel(ConfidentModel):
    """A model without ``length=`` (nor confidence): it generates its 30 frames only."""

    def generate_transition(self, past_root, past_rot, target_root, target_rot):
        return baselines.interpolation(past_root, past_rot, target_root, target_rot)


def test_a_fixed_length_model_is_evaluated_at_its_length_only(tmp_path, monkeypatch):
    monkeypatch.setattr(qtg_runtime, "load_model", lambda path=None: FixedLengthModel())
    cache = accelerating_cache(tmp_path / "c.npz")
    run(["--data", cache, "--out", tmp_path, "--lengths", "10,30", "--no-plot"])
    r = load(tmp_path)
    assert "qtg" not in r["by_length"]["10"]["methods"]
    assert r["by_length"]["10"]["unavailable"] == {"qtg": "generates 30 frames only"}
    thirty = r["by_length"]["30"]
    assert thirty["windows"] == 2  # the 40- and the 34-frame clips hold one 34-frame window each
    assert thirty["methods"]["qtg"]["mpjpe_cm"] == thirty["methods"]["interpolation"]["mpjpe_cm"]
    assert thirty["confidence"] == {}
    assert "Not evaluated at 10 frames: QTG: generates 30 frames only" in (tmp_path / "results.md").read_text()


def test_compare_counts_near_ties_apart():
    # window means against interpolation's 1.0: 1.05 (worse, a near tie), 1.2 (worse by 20%), 0.5
    e, b = np.array([[1.0, 1.1], [1.2, 1.2], [0.5, 0.5]]), np.ones((3, 2))
    c = evaluate.compare(e, b)
    assert c["windows_worse"] == pytest.approx(2 / 3)
    assert c["windows_worse_10pct"] == pytest.approx(1 / 3)


def test_compare_with_interpolation_by_hand():
    interp = np.array([[1.0, 2.0], [1.0, 2.0], [4.0, 4.0]])
    other = np.array([[0.5, 1.0], [2.0, 2.0], [1.0, 1.0]])  # worse on window 1 only
    groups = {"kind": {"a": np.array([0, 1]), "b": np.array([2])}, "source": {"s": np.arange(3)}}
    out = evaluate.compare_with_interpolation({"interpolation": interp, "other": other}, groups)
    assert set(out) == {"other"}
    o = out["other"]
    assert o["windows_worse"] == pytest.approx(1 / 3)
    # frame means: other (3.5/3, 4/3) against interpolation (6/3, 8/3)
    assert o["worst_frame_ratio"] == pytest.approx(3.5 / 6)
    a = o["per_kind"]["a"]
    assert a["windows_worse"] == 0.5 and a["worst_frame_ratio"] == pytest.approx(2.5 / 2)
    assert a["mpjpe_cm"] == pytest.approx(5.5 / 4) and a["interpolation_mpjpe_cm"] == pytest.approx(1.5)
    assert o["per_kind"]["b"]["ratio"] == pytest.approx(0.25)
    assert o["mean_kind_ratio"] == pytest.approx((5.5 / 6 + 0.25) / 2)
    assert o["per_source"]["s"]["ratio"] == pytest.approx(o["ratio"])
    assert evaluate.compare_with_interpolation({"other": other}, groups) == {}


def test_sample_cache_outputs_schema_and_determinism(sample_cache, sample_clips, tmp_path):
    methods = "interpolation,inertialization,zero_velocity"
    a, b = tmp_path / "a", tmp_path / "b"
    run(["--data", sample_cache, "--out", a, "--split", "all", "--methods", methods])
    run(["--data", sample_cache, "--out", b, "--split", "all", "--methods", methods, "--no-plot"])
    for name in ("results.json", "results.csv", "results.md"):
        assert (a / name).read_text().replace(str(a), str(b)) == (b / name).read_text()
    r = load(a)
    jsonschema.validate(r, evaluate.RESULTS_SCHEMA)
    assert r["version"] == 3 and r["lengths"] == [30] and r["clips"] == len(sample_clips)
    part = r["by_length"]["30"]
    assert set(part["methods"]) == {"interpolation", "inertialization", "zero_velocity", "ground_truth"}
    assert part["windows"] > 0 and sum(k["windows"] for k in part["by_kind"].values()) == part["windows"]
    interp = part["methods"]["interpolation"]
    assert len(interp["mpjpe_cm_per_frame"]) == 30 and set(interp["per_kind"]) == set(part["by_kind"])
    # Interpolation error grows from the seams to the middle of the transition.
    f = interp["mpjpe_cm_per_frame"]
    assert f[0] < f[14] and f[-1] < f[14]
    assert part["methods"]["zero_velocity"]["mpjpe_cm"] > interp["mpjpe_cm"]
    gt = part["methods"]["ground_truth"]
    assert gt["foot_skate_cm"] is not None and gt["foot_skate_cm"] >= 0 and 0 < gt["foot_contact_share"] < 1
    assert 0 < interp["foot_contact_accuracy"] < 1
    assert r["settings"]["foot_joints"] == ["Foot_L", "Toes_L", "Foot_R", "Toes_R"]
    with open(a / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    overall = [row["method"] for row in rows if row["group"] == "all"]
    assert overall == ["interpolation", "inertialization", "zero_velocity", "ground_truth"]
    assert float(rows[0]["mpjpe_cm"]) == pytest.approx(interp["mpjpe_cm"])
    md = (a / "results.md").read_text()
    assert "| Inertialization (quintic) |" in md and "Error per motion kind" in md and "qtg evaluate" in md
    assert (a / "error_per_frame.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (b / "error_per_frame.png").exists()


def test_jsonschema_rejects_broken_results(steady_folder, tmp_path):
    run(["--data", steady_folder, "--out", tmp_path, "--methods", "interpolation", "--no-plot"])
    r = load(tmp_path)
    jsonschema.Draft202012Validator.check_schema(evaluate.RESULTS_SCHEMA)
    jsonschema.validate(r, evaluate.RESULTS_SCHEMA)

    def broken(edit):
        b = json.loads(json.dumps(r))
        edit(b)
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(b, evaluate.RESULTS_SCHEMA)

    broken(lambda b: b["by_length"]["30"]["methods"]["interpolation"].pop("mpjpe_cm"))
    broken(lambda b: b.update(version=1))
    broken(lambda b: b["by_length"]["30"].update(windows="6"))
    # Extra methods (torch checkpoints) are allowed, but must have every metric.
    broken(lambda b: b["by_length"]["30"]["methods"].update(magic={"windows": 3}))


class FakeModel:
    """Stands in for the NumPy runtime model: interpolation behind generate_transition."""

    joint_names = ("Hips",)
    transition_length = 30
    fps = 30.0

    def generate_transition(self, past_root, past_rot, target_root, target_rot, length=30):
        return baselines.interpolation(past_root, past_rot, target_root, target_rot, length=length)


def test_qtg_rows_go_through_the_runtime_api(steady_folder, tmp_path, monkeypatch):
    monkeypatch.setattr(qtg_runtime, "load_model", lambda path=None: FakeModel())
    run(["--data", steady_folder, "--out", tmp_path, "--no-plot", "--lengths", "12,30"])
    r = load(tmp_path)
    for n in ("12", "30"):
        part = r["by_length"][n]
        assert set(part["methods"]) == {"qtg", "interpolation", "inertialization", "zero_velocity", "ground_truth"}
        assert part["methods"]["qtg"] == part["methods"]["interpolation"]
        assert part["confidence"] == {} and part["unavailable"] == {}
    assert set(r["unavailable"]) == {"qtg_no_feet"}  # the fake model has no foot clean-up: said, not faked
    assert "no foot clean-up" in r["unavailable"]["qtg_no_feet"]


def no_model(path=None):
    raise OSError("no such model file")


def test_qtg_unavailable_is_noted_or_an_error(steady_folder, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(qtg_runtime, "load_model", no_model)
    run(["--data", steady_folder, "--out", tmp_path, "--no-plot"])
    r = load(tmp_path)
    assert "qtg" not in r["by_length"]["30"]["methods"] and "no such model file" in r["unavailable"]["qtg"]
    assert "Not evaluated: QTG" in (tmp_path / "results.md").read_text()
    # Asked for by name, a missing model is an error.
    assert cli.main(["evaluate", "--quiet", "--data", str(steady_folder), "--out", str(tmp_path / "x"), "--methods", "qtg"]) == 2
    assert "qtg" in capsys.readouterr().err


class OtherSkeleton(FakeModel):
    joint_names = ("Pelvis",)


def test_qtg_model_of_another_skeleton_is_refused(steady_folder, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(qtg_runtime, "load_model", lambda path=None: OtherSkeleton())
    run(["--data", steady_folder, "--out", tmp_path, "--no-plot"])
    assert "Pelvis" in load(tmp_path)["unavailable"]["qtg"]
    code = cli.main(["evaluate", "--quiet", "--data", str(steady_folder), "--out", str(tmp_path / "x"), "--methods", "qtg,interpolation"])
    assert code == 2 and "joints" in capsys.readouterr().err


def test_user_errors(steady_folder, tmp_path, capsys):
    cache = accelerating_cache(tmp_path / "c.npz")
    for data, argv, message in (
            ([steady_folder], ["--methods", "cubic"], "unknown"),
            ([steady_folder], ["--stride", "0"], "stride"),
            ([steady_folder], ["--lengths", "10,x"], "--lengths"),
            ([steady_folder], ["--lengths", "0,10"], "--lengths"),
            ([steady_folder], ["--lengths", "100"], "no clip is long enough for a window of 104 frames"),
            ([cache, steady_folder], [], "on its own"),
            ([tmp_path / "missing"], [], "no such")):
        code = cli.main(["evaluate", "--quiet", "--out", str(tmp_path / "e")]
                        + [x for d in data for x in ("--data", str(d))] + argv)
        assert code == 2
        assert message in capsys.readouterr().err


def test_an_out_file_and_a_cut_clip_are_one_line_errors(steady_folder, sample_clips, tmp_path, capsys):
    """Audit findings 21 and 12: an --out that is a file gave ``[Errno 17] File exists``
    after the whole evaluation; a cut ``.bvh.gz`` as --data raised EOFError (exit 1)."""
    afile = tmp_path / "afile"
    afile.write_text("mine")
    short = tmp_path / "short.bvh.gz"
    short.write_bytes(gzip.compress(gzip.decompress(sample_clips[0].read_bytes())[:400])[:200])
    for data, out, words in ((steady_folder, afile, f"--out {afile} is a file; --out must be a folder"),
                             (short, tmp_path / "e", f"{short}:")):
        assert cli.main(["evaluate", "--quiet", "--data", str(data), "--out", str(out)]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("qtg evaluate: error: ") and words in lines[0], lines
    assert afile.read_text() == "mine" and not (tmp_path / "e").exists()


def test_cache_uses_its_test_split(steady_folder, tmp_path):
    cache = tmp_path / "steady.npz"
    config = dataset.Config(test_fraction=1.0, holdout_kinds=("run",))  # every clip in test
    dataset.prepare(steady_folder, cache, config, progress=False)
    run(["--data", cache, "--out", tmp_path / "a", "--methods", "interpolation", "--no-plot"])
    r = load(tmp_path / "a")
    jsonschema.validate(r, evaluate.RESULTS_SCHEMA)
    assert r["split"] == "test" and r["clips"] == 4 and r["by_length"]["30"]["windows"] == 6
    assert r["holdout_kinds"] == ["run"]  # the cache's, as prepared
    assert r["settings"]["stats"] == "windows of the evaluated clips"  # no train split to take L2P's statistics from
    code = cli.main(["evaluate", "--quiet", "--data", str(cache), "--out", str(tmp_path / "b"), "--split", "train"])
    assert code == 2


def test_report_reads_only_the_results(tmp_path, monkeypatch):
    monkeypatch.setattr(qtg_runtime, "load_model", lambda path=None: ConfidentModel())
    cache = accelerating_cache(tmp_path / "c.npz")
    run(["--data", cache, "--out", tmp_path / "out", "--lengths", "10,20", "--no-plot"])
    r = load(tmp_path / "out")
    md = report.markdown(r, "qtg evaluate --the-command")
    assert "Command: `qtg evaluate --the-command`" in md
    assert "## Every length at a glance" in md and "## 10-frame transitions" in md and "## 20-frame transitions" in md
    report.plot_error_per_frame(r, tmp_path / "p.png")
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"


def test_a_torch_checkpoint_evaluates_like_its_numpy_export(sample_cache, tmp_path):
    pytest.importorskip("torch")
    from qtg_export import exporter, train

    ckpt = train.train(sample_cache, tmp_path / "run", max_steps=3, latent=8, hidden=16, gru=12, batch=8,
                       lr=1e-2, progress=False, val_max_windows=4)
    npz = tmp_path / "m.npz"
    exporter.export_npz(exporter.load_checkpoint(ckpt), npz)
    out = tmp_path / "eval"
    assert cli.main(["evaluate", "--data", str(sample_cache), "--out", str(out), "--split", "all", "--quiet",
                     "--no-plot", "--model", str(npz), "--methods", "qtg,qtg_no_feet,interpolation",
                     "--checkpoint", f"torch_qtg={ckpt}"]) == 0
    results = json.loads((out / "results.json").read_text())
    jsonschema.validate(results, evaluate.RESULTS_SCHEMA)
    assert results["model"] == {"path": os.path.relpath(npz), "sha256": qtg_runtime.load_model(npz).sha256, "gate": False}
    part = results["by_length"]["30"]
    a, b = part["methods"]["qtg_no_feet"], part["methods"]["torch_qtg"]  # torch has no foot clean-up
    assert a["mpjpe_cm"] > 0
    assert b["mpjpe_cm"] == pytest.approx(a["mpjpe_cm"], abs=1e-3)
    assert "torch_qtg" in part["vs_interpolation"]


def test_checkpoint_option_needs_name_and_path(sample_cache, tmp_path, capsys):
    assert cli.main(["evaluate", "--data", str(sample_cache), "--out", str(tmp_path), "--quiet", "--split", "all",
                     "--checkpoint", "no-equals-sign"]) == 2
    assert "expected NAME=PATH" in capsys.readouterr().err


def test_several_bvh_sources_are_reported_per_source(tmp_path):
    for folder, names in (("locomotion", ["dataset-2_walk_normal_001.bvh", "dataset-2_run_normal_001.bvh"]),
                          ("gestures", ["dataset-2_wave_normal_001.bvh"])):
        (tmp_path / folder).mkdir()
        for name in names:
            bvh.save(tmp_path / folder / name, steady_clip(44))  # 2 windows of 34 frames each
    run(["--data", tmp_path / "locomotion", "--data", tmp_path / "gestures", "--out", tmp_path / "out",
         "--methods", "zero_velocity", "--no-plot"])
    r = load(tmp_path / "out")
    assert r["data"] == [str(tmp_path / "locomotion"), str(tmp_path / "gestures")] and r["clips"] == 3
    part = r["by_length"]["30"]
    assert part["by_source"] == {"gestures": {"windows": 2, "clips": 1}, "locomotion": {"windows": 4, "clips": 2}}
    assert set(part["methods"]["zero_velocity"]["per_source"]) == {"gestures", "locomotion"}
    assert "--data " + str(tmp_path / "gestures") in (tmp_path / "out" / "results.md").read_text()
