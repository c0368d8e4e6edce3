"""`qtg demo`: the files it writes, its report's numbers, refusing to overwrite."""

import re

import numpy as np
import pytest

import qtg_runtime
from qtg_export import cli, demo
from qtg_runtime import baselines, bvh, skeleton, space

pytest.importorskip("matplotlib")
PIL = pytest.importorskip("PIL")


@pytest.fixture(scope="module")
def model():
    return qtg_runtime.load_model()


def interpolation_error(path, at, names, T=30):
    """Interpolation's mean joint error (cm) inside a clip, by hand."""
    C = bvh.load(path)
    g_rot, g_pos = skeleton.forward_kinematics(C.rotations, C.positions, C.parents)
    idx = [C.names.index(n) for n in names]
    rot = C.rotations[:, idx].copy()
    rot[:, 0] = g_rot[:, idx[0]]
    root = g_pos[:, idx[0]]
    parents = np.array([-1] + [idx.index(C.parents[j]) for j in idx[1:]])
    p, t = slice(at - 1, at + 1), slice(at + T + 1, at + T + 3)
    r, q = baselines.interpolation(root[p], rot[p], root[t], rot[t])
    pos = space.global_positions(r, q, C.offsets[idx], parents)
    return np.linalg.norm(pos - g_pos[at + 1:at + T + 1][:, idx], axis=-1).mean()


def test_demo_writes_everything_and_refuses_to_overwrite(model, sample_dir, tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "demo-out"
    assert cli.main(["demo", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    for _, path in demo.outputs(str(out)):
        assert (out / path.split("/")[-1]).is_file(), path
        assert path.split("/")[-1] in printed or path.endswith("report.md")
    for name, _, _, b in demo.TRANSITIONS:
        m = bvh.load(out / f"{name}.bvh")
        assert m.frames == 34 and len(m.names) == 22
        with Image.open(out / f"{name}.png") as im:
            assert im.format == "PNG"
    with Image.open(out / f"{demo.GIF}.gif") as im:
        assert im.format == "GIF" and im.n_frames == 34

    report = (out / "report.md").read_text()
    assert "## Error against the ground truth" in report and "## Speed" in report
    # The report's interpolation errors, by hand: over every window of each clip, and at the
    # window drawn (the one of median QTG error, whose frames the report gives).
    for name, what, (clip, at), b in demo.TRANSITIONS:
        if b is not None:
            continue
        path = sample_dir / f"{clip}.bvh.gz"
        frames = bvh.load(path).frames
        every = [interpolation_error(path, k, model.joint_names) for k in range(1, frames - 32)]
        row = next(line for line in report.splitlines() if line.startswith(f"| {clip} ("))
        assert row.startswith(f"| {clip} ({demo.SPLITS[clip]}) |")
        row = row.split("|")
        assert int(row[2]) == len(every)
        assert abs(float(row[5]) - np.mean(every)) < 0.006
        qtg_mean, (best, median, worst) = float(row[3]), map(float, row[4].split("/"))
        assert best <= median <= worst and best <= qtg_mean <= worst
        row = next(line for line in report.splitlines() if line.startswith(f"| {clip} | ")).split("|")
        first, last = map(int, row[2].split("-"))
        assert last - first == 33
        assert abs(float(row[3]) - median) < 0.006
        assert abs(float(row[4]) - interpolation_error(path, first + 1, model.joint_names)) < 0.006
        assert f"--at {first + 1} --out {name}.bvh" in report
    ms = re.findall(r"^\| (QTG|Interpolation|Inertialization \(quintic\)) \| ([0-9.]+) \|", report, re.M)
    assert [m for m, _ in ms] == ["QTG", "Interpolation", "Inertialization (quintic)"] and all(float(v) > 0 for _, v in ms)

    # Again: refused without --force (nothing changed), done with it.
    before = (out / "report.md").read_bytes()
    assert cli.main(["demo", "--out", str(out), "--no-gif"]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert (out / "report.md").read_bytes() == before
    assert cli.main(["demo", "--out", str(out), "--no-gif", "--force"]) == 0


def test_splits_are_the_datasets_and_gestures_come_from_the_test_split(sample_dir):
    """SPLITS names each demo clip's split as ``qtg prepare`` assigns it (a hash of the
    name, the same in cache/both.npz); the gesture clips are of the test split (never
    trained or tuned on), and a clip of a held-out kind says it was never trained on."""
    from qtg_export import dataset

    config = dataset.Config()
    used = {a for _, _, (a, _), _ in demo.TRANSITIONS} | {b[0] for _, _, _, b in demo.TRANSITIONS if b}
    shipped = {p.name[:-len(".bvh.gz")] for p in sample_dir.glob("*.bvh.gz")}
    assert used <= shipped and set(demo.SPLITS) == shipped
    kinds = set()
    for name, text in demo.SPLITS.items():
        split, kind = dataset.clip_split(name + ".bvh", config), dataset.clip_kind(name + ".bvh")
        assert text.split(":")[0].split(",")[0] == split, name
        if kind in config.holdout_kinds:
            assert "never trained on" in text and kind in text, name
        if kind.startswith(("raise", "wave")):
            assert split == "test", name
            kinds.add(kind)
    assert {"raise-up-both-hands", "wave-left-hand", "wave-right-hand"} <= kinds
    # One clip scored against its ground truth is of the held-out gesture kind.
    within = [a for _, _, (a, _), b in demo.TRANSITIONS if b is None]
    assert "wave-right-hand" in {dataset.clip_kind(a + ".bvh") for a in within}


def test_every_sample_clip_alone_gives_the_shipped_models_joints(model, sample_clips):
    """``qtg prepare`` takes the default model joints from the clips it is given (every
    joint that moves in any of them): each sample clip moves all 21, so a cache of any
    one of them, or of a few, fits the shipped model."""
    from qtg_runtime import rig

    for path in sample_clips:
        assert rig.default_joints(bvh.load(path)) == list(model.joint_names), path.name


def test_a_length_longer_than_a_clip_is_a_clear_error_and_writes_nothing(tmp_path, capsys):
    """--length 70: the 68-frame run clip holds no window of 2 + 70 + 2 frames; one line naming it.
    Audit finding 16: the transitions before it were written (8 files), and a bad --model
    left an empty folder: every transition is made before the first file is written."""
    out = tmp_path / "new" / "out"
    assert cli.main(["demo", "--out", str(out), "--length", "70", "--no-gif"]) == 2
    err = capsys.readouterr().err
    assert "dataset-2_run_normal_001.bvh.gz: too short for one window of 2 + 70 + 2 frames" in err
    assert not (tmp_path / "new").exists()
    (tmp_path / "bad.npz").write_bytes(b"not a model")
    assert cli.main(["demo", "--out", str(out), "--model", str(tmp_path / "bad.npz"), "--no-gif"]) == 2
    assert "bad.npz" in capsys.readouterr().err and not (tmp_path / "new").exists()


def test_an_out_that_is_a_file_is_said_to_be_one(tmp_path, capsys):
    """Audit finding 21: ``[Errno 17] File exists`` after the whole demo was computed."""
    afile = tmp_path / "afile"
    afile.write_text("mine")
    assert cli.main(["demo", "--out", str(afile), "--no-gif"]) == 2
    assert f"--out {afile} is a file; --out must be a folder" in capsys.readouterr().err
    assert afile.read_text() == "mine"

