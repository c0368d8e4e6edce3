"""``qtg prepare`` / ``dataset.prepare`` on the sample clips: the printed summary, the
cache format, window counts, train-only statistics, resampling and splits, checked
against numbers computed here independently (frame counts read from the BVH
headers, headings and relativised roots worked out by hand)."""

import gzip
import re
import shutil
import tarfile

import numpy as np
import pytest

from qtg_export import cli, dataset
from qtg_runtime import bvh, quat

L = 34  # 2 past + 30 transition + 2 target


def header_frames(path):
    """Frame count and frame time from a BVH header, read as text."""
    text = gzip.open(path, "rt").read() if str(path).endswith(".gz") else open(path).read()
    frames = int(re.search(r"^Frames:\s*(\d+)", text, re.M).group(1))
    frame_time = float(re.search(r"^Frame Time:\s*([0-9.eE+-]+)", text, re.M).group(1))
    return frames, frame_time


def windows_expected(lengths, stride):
    return sum((F - L) // stride + 1 for F in lengths if F >= L)


def by_hand_relative_roots(root_pos, root_rot, stride):
    """Root translations of every window (stride) relativised to its first frame,
    computed by hand: heading from the root's forward axis, rotation about +Y."""
    out = []
    w, x, y, z = root_rot[:, 0], root_rot[:, 1], root_rot[:, 2], root_rot[:, 3]
    # Third column of the rotation matrix: where the root sends +Z.
    fx, fz = 2 * (x * z + w * y), 1 - 2 * (x * x + y * y)
    yaw = np.arctan2(fx, fz)
    for s in range(0, len(root_pos) - L + 1, stride):
        p = root_pos[s:s + L] - np.array([root_pos[s, 0], 0.0, root_pos[s, 2]])
        c, sn = np.cos(yaw[s]), np.sin(yaw[s])
        out.append(np.stack([c * p[:, 0] - sn * p[:, 2], p[:, 1], sn * p[:, 0] + c * p[:, 2]], -1))
    return out


# ------------------------------------------------------------------ the CLI

def test_cli_prepare_prints_summary(sample_dir, sample_clips, tmp_path, capsys):
    out = tmp_path / "cache.npz"
    assert cli.main(["prepare", "--data", str(sample_dir), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert out.is_file() and str(out) in text
    ds = dataset.load(out)
    lengths = {p.name: header_frames(p)[0] for p in sample_clips}
    for split in ("train", "val", "test", "holdout"):
        names = [n for n, s in zip(ds.names, ds.splits) if s == split]
        frames = sum(lengths[n] for n in names)
        row = re.search(rf"^{split}\s+(\d+)\s+(\d+)\s+(\d+)\s*$", text, re.M)
        assert row, f"no summary row for {split}:\n{text}"
        assert [int(v) for v in row.groups()] == [len(names), frames, windows_expected([lengths[n] for n in names], 10)]
    assert re.search(r"clips loaded in [0-9.]+ s, [0-9.]+ s in all", text)
    assert "21 model joints" in text


def test_cli_prepare_bad_source_is_a_clear_error(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli.main(["prepare", "--data", str(empty), "--out", str(tmp_path / "x.npz"), "--quiet"]) == 2
    assert "no .bvh clips" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


# ------------------------------------------------------------------ the cache

def test_cache_loads_without_pickle(sample_cache):
    with np.load(sample_cache, allow_pickle=False) as f:
        for k in f.files:
            assert f[k].dtype != object, k
        assert int(f["version"]) == dataset.CACHE_VERSION
        assert "CC BY-NC 4.0" in str(f["license"])
        assert "Bandai Namco" in str(f["attribution"])


def test_cache_contents(sample_cache, sample_clips):
    ds = dataset.load(sample_cache)
    assert ds.names == [p.name for p in sample_clips]
    assert [int(F) for F in np.diff(ds.starts)] == [header_frames(p)[0] for p in sample_clips]
    assert ds.fps == 30.0 and ds.transition == 30 and ds.window_length == L
    assert ds.joint_names[0] == "Hips" and ds.joint_names[-1] == "Toes_R" and len(ds.joint_names) == 21
    assert ds.parents[0] == -1 and all(0 <= p < j for j, p in enumerate(ds.parents) if j)
    assert ds.kinds == ["raise-up-both-hands", "run", "run", "walk-turn-left", "walk-turn-right", "walk", "walk",
                        "wave-left-hand", "wave-right-hand"]
    # Every clip of a held-out kind (walk-turn-right, wave-right-hand) not in test is in holdout.
    assert ds.holdout_kinds == ("walk-turn-right", "wave-right-hand")
    assert all(s in ("holdout", "test") for s, k in zip(ds.splits, ds.kinds) if k in ds.holdout_kinds)
    assert {"holdout", "test"} <= set(ds.splits)
    # World-space root of the cache = the BVH's Hips global position (joint_Root does not move).
    m = bvh.load(sample_clips[0])
    pos, rot = ds.clip(0)
    hips = m.index("Hips")
    root = m.positions[:, 0] + quat.rotate(m.rotations[:, 0], m.positions[:, hips])
    np.testing.assert_allclose(pos, root, atol=1e-3)
    # Unit quaternions, hemisphere-continuous in time.
    np.testing.assert_allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-5)
    assert np.all(np.sum(rot[1:] * rot[:-1], axis=-1) >= 0.0)


@pytest.mark.parametrize("stride", [1, 5, 10, 17])
def test_window_counts(sample_cache, sample_clips, stride):
    ds = dataset.load(sample_cache)
    lengths = [header_frames(p)[0] for p in sample_clips]
    assert len(ds.window_index(None, stride)) == windows_expected(lengths, stride)
    for split in ("train", "val", "test", "holdout"):
        own = [F for F, s in zip(lengths, ds.splits) if s == split]
        index = ds.window_index(split, stride)
        assert len(index) == windows_expected(own, stride)
        w = ds.windows(split, stride)
        assert w.shape == (len(index), L, 3 + 4 * 21) and w.dtype == np.float32
        assert np.all(index[:, 1] + L <= np.diff(ds.starts)[index[:, 0]])


def test_root_statistics_from_train_only(sample_cache):
    ds = dataset.load(sample_cache)
    train = [i for i, s in enumerate(ds.splits) if s == "train"]
    assert 0 < len(train) < len(ds.names)
    rel = [r for i in train for r in by_hand_relative_roots(*(lambda p, r: (p, r[:, 0]))(*ds.clip(i)), stride=5)]
    rel = np.concatenate(rel)
    np.testing.assert_allclose(ds.root_mean, rel.mean(0), rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(ds.root_std, np.maximum(rel.std(0), 1e-3), rtol=1e-4, atol=1e-3)
    # With every clip the statistics differ: the other splits were left out.
    every = np.concatenate([r for i in range(len(ds.names)) for r in by_hand_relative_roots(ds.clip(i)[0], ds.clip(i)[1][:, 0], 5)])
    assert np.abs(every.mean(0) - rel.mean(0)).max() > 1e-2


def test_cache_name_changes_with_config(sample_dir, tmp_path):
    a = dataset.cache_name(sample_dir, dataset.Config())
    assert a == dataset.cache_name(sample_dir, dataset.Config())
    assert a.endswith(".npz") and f"v{dataset.CACHE_VERSION}" in a
    others = {dataset.cache_name(sample_dir, c) for c in (
        dataset.Config(transition=20), dataset.Config(fps=60.0), dataset.Config(holdout_kinds=("run",)),
        dataset.Config(test_fraction=0.2), dataset.Config(joints=["Hips", "Spine"]))}
    assert a not in others and len(others) == 5
    # ... and with the source's content.
    copy = tmp_path / "copy"
    shutil.copytree(sample_dir, copy)
    before = dataset.cache_name(copy, dataset.Config())
    (copy / sorted(copy.glob("*.bvh.gz"))[0].name).unlink()
    assert dataset.cache_name(copy, dataset.Config()) != before


def test_wrong_cache_version_is_a_clear_error(sample_cache, tmp_path):
    with np.load(sample_cache, allow_pickle=False) as f:
        data = {k: f[k] for k in f.files}
    data["version"] = np.array(dataset.CACHE_VERSION + 41)
    bad = tmp_path / "old.npz"
    np.savez(bad, **data)
    with pytest.raises(ValueError, match=rf"version {dataset.CACHE_VERSION + 41}.*qtg prepare"):
        dataset.load(bad)
    del data["version"]
    np.savez(tmp_path / "nover.npz", **data)
    with pytest.raises(ValueError, match="not a QTG dataset cache"):
        dataset.load(tmp_path / "nover.npz")
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(ValueError, match="not a QTG dataset cache"):
        dataset.load(tmp_path / "junk.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ValueError, match="not a QTG dataset cache"):
        dataset.load(tmp_path / "text.npz")


# ------------------------------------------------------------------ sources, resampling, splits

def test_prepare_from_archive_matches_folder(sample_clips, tmp_path):
    folder = tmp_path / "clips"
    folder.mkdir()
    tar_path = tmp_path / "clips.tar.xz"
    with tarfile.open(tar_path, "w:xz") as tar:
        for p in sample_clips[:2]:
            plain = folder / p.name[:-3]  # .bvh
            plain.write_bytes(gzip.open(p).read())
            tar.add(plain, arcname=f"clips/{plain.name}")
    a = dataset.load(dataset.prepare(folder, tmp_path / "a.npz", progress=False)["out"])
    b = dataset.load(dataset.prepare(tar_path, tmp_path / "b.npz", progress=False)["out"])
    assert a.names == b.names == [p.name[:-3] for p in sample_clips[:2]]
    np.testing.assert_array_equal(a.data["root_pos"], b.data["root_pos"])
    np.testing.assert_array_equal(a.data["rot"], b.data["rot"])


def to_60fps(motion):
    """The clip with a frame inserted half way between each pair (2F - 1 frames), at 60 fps."""
    r, p = motion.rotations, motion.positions
    mid_r = quat.slerp(r[:-1], r[1:], np.full(r.shape[:-1], 0.5)[:-1])
    mid_p = 0.5 * (p[:-1] + p[1:])
    rot = np.empty((2 * len(r) - 1,) + r.shape[1:])
    pos = np.empty((2 * len(p) - 1,) + p.shape[1:])
    rot[0::2], rot[1::2] = r, mid_r
    pos[0::2], pos[1::2] = p, mid_p
    return bvh.Motion(names=motion.names, parents=motion.parents, offsets=motion.offsets, positions=pos,
                      rotations=rot, frame_time=1.0 / 60.0, channels=motion.channels, end_sites=motion.end_sites)


def test_60fps_clip_resampled_to_half_the_frames(sample_clips, tmp_path):
    src = sample_clips[-1]
    F, frame_time = header_frames(src)
    assert abs(frame_time - 1 / 30) < 1e-6
    (tmp_path / "30").mkdir()
    (tmp_path / "60").mkdir()
    shutil.copy(src, tmp_path / "30" / src.name)
    # Written as a 60 fps exporter would: Frame Time rounded to 0.0166667 (59.9999 fps).
    text = re.sub(r"^Frame Time:.*$", "Frame Time: 0.0166667", bvh.dumps(to_60fps(bvh.load(src))), flags=re.M)
    (tmp_path / "60" / src.name).write_bytes(gzip.compress(text.encode()))
    assert header_frames(tmp_path / "60" / src.name) == (2 * F - 1, 0.0166667)
    a = dataset.load(dataset.prepare(tmp_path / "30", tmp_path / "30.npz", progress=False)["out"])
    b = dataset.load(dataset.prepare(tmp_path / "60", tmp_path / "60.npz", progress=False)["out"])
    assert np.diff(b.starts).tolist() == [F]
    pa, ra = a.clip(0)
    pb, rb = b.clip(0)
    np.testing.assert_allclose(pb, pa, atol=1e-4)  # the even frames are the source frames
    assert np.max(np.minimum(np.abs(ra - rb), np.abs(ra + rb)).max(-1)) < 1e-6


def test_resample_by_hand():
    pos = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0], [4.0, 0, 0]])
    rot = quat.from_angle_axis(np.radians([0.0, 10, 20, 30, 40]), np.array([0.0, 1, 0]))[:, None]
    p, r = dataset.resample(pos, rot, 60.0, 30.0)
    np.testing.assert_allclose(p[:, 0], [0.0, 2.0, 4.0], atol=1e-12)
    np.testing.assert_allclose(np.degrees(quat.to_angle_axis(r[:, 0])[0]), [0.0, 20.0, 40.0], atol=1e-9)
    p, r = dataset.resample(pos, rot, 30.0, 60.0)  # upsampling: half-way frames
    np.testing.assert_allclose(p[:, 0], np.arange(9) / 2, atol=1e-12)
    np.testing.assert_allclose(np.degrees(quat.to_angle_axis(r[:, 0])[0]), np.arange(9) * 5.0, atol=1e-9)
    p, r = dataset.resample(pos, rot, 30.0, 30.0)
    assert p is pos and r is rot
    p, r = dataset.resample(pos[:1], rot[:1], 60.0, 30.0)  # a single frame stays a single frame
    assert p.shape == (1, 3) and r.shape == (1, 1, 4)


def test_split_is_deterministic_and_by_name():
    config = dataset.Config()
    names = [f"dataset-2_{k}_normal_{i:03d}.bvh" for k in ("walk", "run", "walk-turn-left", "walk-turn-right") for i in range(300)]
    first = [dataset.clip_split(n, config) for n in names]
    assert first == [dataset.clip_split(n, config) for n in names]
    assert first == [dataset.clip_split(f"/some/other/folder/{n}", config) for n in names]
    assert first == [dataset.clip_split(n + ".gz", config) for n in names]
    assert set(first) == {"train", "val", "test", "holdout"}
    kinds = [dataset.clip_kind(n) for n in names]
    assert all(s in ("holdout", "test") for s, k in zip(first, kinds) if k == "walk-turn-right")
    assert all(s != "holdout" for s, k in zip(first, kinds) if k != "walk-turn-right")
    # Fractions near the configured 10% test and 10% val (of the non-holdout kinds).
    test = np.mean([s == "test" for s in first])
    val = np.mean([s == "val" for s, k in zip(first, kinds) if k != "walk-turn-right"])
    assert 0.06 < test < 0.14 and 0.06 < val < 0.14


def test_clip_kind():
    assert dataset.clip_kind("dataset-2_walk-turn-left_active_001.bvh") == "walk-turn-left"
    assert dataset.clip_kind("/a/b/dataset-2_run_normal_005.bvh.gz") == "run"
    assert dataset.clip_kind("noname.bvh") == "noname"  # no pattern: the stem
    assert dataset.clip_kind("walk_03.bvh") == "walk"  # without its trailing number
    assert dataset.clip_kind("13_01.bvh") == "unknown"  # only numbers: no kind
    assert dataset.clip_kind("x_13_01.bvh") == "x"  # the pattern's group has no letter: the stem's words
    assert dataset.clip_kind("Take 012.BVH") == "Take"
    assert dataset.clip_kind("a-b.bvh", pattern=r"^(\w+)-") == "a"


def test_mirror_kind():
    assert dataset.mirror_kind("wave-left-hand") == "wave-right-hand"
    assert dataset.mirror_kind("walk-turn-right") == "walk-turn-left"
    assert dataset.mirror_kind("run") == "run"


def test_nominal_fps():
    assert dataset.nominal_fps(0.0166667) == 60.0
    assert dataset.nominal_fps(0.0333333) == 30.0
    assert dataset.nominal_fps(0.0416667) == 24.0
    assert dataset.nominal_fps(0.00833333) == 120.0
    assert dataset.nominal_fps(0.04) == 25.0
    assert dataset.nominal_fps(0.03) == pytest.approx(33.3333333)  # not near a whole rate: kept



def test_cli_prepare_on_the_archive(archive, tmp_path, capsys):
    """``qtg prepare`` straight from the shared .tar.xz: the printed rows agree with frame
    counts read from the archive's BVH headers as text (no timing asserted)."""
    frames = {}
    with tarfile.open(archive) as tar:
        for m in tar.getmembers():
            if m.isfile() and m.name.endswith(".bvh"):
                head = tar.extractfile(m).read()
                frames[m.name.rsplit("/", 1)[-1]] = int(re.search(rb"^Frames:\s*(\d+)", head, re.M).group(1))
    assert len(frames) == 647
    out = tmp_path / "bandai.npz"
    assert cli.main(["prepare", "--data", str(archive), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    ds = dataset.load(out)
    assert sorted(ds.names) == sorted(frames)
    total = 0
    for split in ("train", "val", "test", "holdout"):
        lengths = [frames[n] for n, s in zip(ds.names, ds.splits) if s == split]
        row = re.search(rf"^{split}\s+(\d+)\s+(\d+)\s+(\d+)\s*$", text, re.M)
        assert row, f"no summary row for {split}:\n{text}"
        assert [int(v) for v in row.groups()] == [len(lengths), sum(lengths), windows_expected(lengths, 10)]
        assert len(lengths) > 0
        total += len(lengths)
    assert total == 647
    assert "21 model joints" in text
    assert re.search(r"clips loaded in [0-9.]+ s, [0-9.]+ s in all", text)


def test_prepare_keeps_each_clips_bone_lengths(sample_clips, tmp_path):
    """Actors differ in bone length: one cache holds them all, each clip with its own offsets."""
    folder = tmp_path / "actors"
    folder.mkdir()
    shutil.copy(sample_clips[0], folder / sample_clips[0].name)
    m = bvh.load(sample_clips[1])
    m.offsets = m.offsets.copy()
    m.offsets[m.index("LowerLeg_L")] *= 1.5  # a longer thigh
    bvh.save(folder / sample_clips[1].name, m)
    dataset.prepare(folder, tmp_path / "x.npz", progress=False)
    ds = dataset.load(tmp_path / "x.npz")
    j = ds.joint_names.index("LowerLeg_L")
    i0, i1 = ds.names.index(sample_clips[0].name), ds.names.index(sample_clips[1].name)
    np.testing.assert_allclose(ds.clip_offsets[i1, j], 1.5 * ds.clip_offsets[i0, j], rtol=1e-6, atol=1e-5)  # written at 6 digits
    np.testing.assert_allclose(np.delete(ds.clip_offsets[i1], j, axis=0), np.delete(ds.clip_offsets[i0], j, axis=0), atol=1e-5)


def frozen(motion, joint):
    """``motion`` with ``joint``'s rotation held at its first frame's (a static joint)."""
    motion.rotations = motion.rotations.copy()
    motion.rotations[:, motion.index(joint)] = motion.rotations[:1, motion.index(joint)]
    return motion


@pytest.mark.parametrize("frozen_in", [(0,), (0, 1)])
def test_model_joints_are_those_that_move_in_any_clip(sample_clips, tmp_path, frozen_in):
    """A joint static in the first clip (a toe in a standing gesture) but moving in
    another is a model joint; one static in every clip is not."""
    folder = tmp_path / "clips"
    folder.mkdir()
    first, second = sorted(sample_clips[:2], key=lambda p: p.name)
    for k, path in enumerate((first, second)):
        m = bvh.load(path)
        bvh.save(folder / path.name.replace(".gz", ""), frozen(m, "Toes_L") if k in frozen_in else m)
    dataset.prepare(folder, tmp_path / "x.npz", progress=False)
    joints = dataset.load(tmp_path / "x.npz").joint_names
    assert ("Toes_L" in joints) == (frozen_in == (0,))
    assert len(joints) == (21 if frozen_in == (0,) else 20) and joints[0] == "Hips"


def test_prepare_rejects_another_topology_naming_both_files(sample_clips, tmp_path):
    folder = tmp_path / "mixed"
    folder.mkdir()
    shutil.copy(sample_clips[0], folder / sample_clips[0].name)
    m = bvh.load(sample_clips[1])
    m.names = [("Knee_L" if n == "LowerLeg_L" else n) for n in m.names]
    bvh.save(folder / sample_clips[1].name, m)
    first, second = sorted([sample_clips[0].name, sample_clips[1].name])
    with pytest.raises(ValueError, match=rf"{re.escape(sample_clips[1].name)}: has no joint 'LowerLeg_L', which "
                                         rf"{re.escape(sample_clips[0].name)} has"):
        dataset.prepare(folder, tmp_path / "x.npz", progress=False)


def test_prepare_several_sources_records_source_kind_and_licence(sample_clips, tmp_path):
    a, b = tmp_path / "loco-a", tmp_path / "loco-b"
    a.mkdir()
    b.mkdir()
    for i, clip in enumerate(sample_clips):
        shutil.copy(clip, (a if i % 2 else b) / clip.name)
    (a / "LICENSE").write_text("CC0\n")
    summary = dataset.prepare([a, b], tmp_path / "c.npz", progress=False, attribution="Studio X")
    ds = dataset.load(tmp_path / "c.npz")
    assert set(ds.sources) == {"loco-a", "loco-b"}
    assert {ds.sources[ds.names.index(c.name)] for c in sample_clips[1::2]} == {"loco-a"}
    assert ds.license == "CC0" and ds.attribution == "Studio X"
    assert summary["kinds"]["run"]["source"] == sorted({ds.sources[i] for i in ds.clips(None, "run")})
    assert sum(summary["kinds"][k][s]["clips"] for k in summary["kinds"] for s in dataset.SPLITS) == len(sample_clips)
    with pytest.raises(ValueError, match="is in both"):
        dataset.prepare([a, a], tmp_path / "d.npz", progress=False)
    dataset.prepare(b, tmp_path / "e.npz", progress=False)
    assert dataset.load(tmp_path / "e.npz").license == "unspecified"


def test_prepare_reports_short_clips_and_empty_splits(sample_clips, tmp_path):
    m = bvh.load(sample_clips[0])
    m.rotations, m.positions = m.rotations[:20], m.positions[:20]
    folder = tmp_path / "short"
    folder.mkdir()
    bvh.save(folder / "dataset-2_run_short_001.bvh", m)
    summary = dataset.prepare(folder, tmp_path / "s.npz", progress=False)
    assert summary["too_short"] == 1 and summary["kinds"]["run"]["too_short"] == 1
    assert set(summary["empty_splits"]) >= {"train", "val", "test"} - {dataset.clip_split("dataset-2_run_short_001.bvh", dataset.Config())}
    assert summary["holdout_kinds_missing"] == list(dataset.DEFAULT_HOLDOUT_KINDS)
    with pytest.raises(ValueError, match="no joint 'Tail'"):
        dataset.prepare(sample_clips[0], tmp_path / "y.npz", dataset.Config(joints=["Hips", "Tail"]), progress=False)
    assert not (tmp_path / "x.npz").exists() and not (tmp_path / "y.npz").exists()


def test_a_missing_cache_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nothere\.npz: no such dataset cache"):
        dataset.load(tmp_path / "nothere.npz")


# ------------------------------------------------------------------ what prepare reads is never written over

def prepare_error(capsys, *argv):
    """The one line ``qtg prepare`` prints on stderr, asserting exit code 2."""
    assert cli.main(["prepare", *map(str, argv), "--quiet"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qtg prepare: error: "), lines
    return lines[0]


def test_prepare_refuses_an_out_that_is_or_lies_in_its_data(sample_clips, tmp_path, capsys):
    """Audit finding 1: ``--data src.tar.xz --out src.tar.xz`` and ``--data src/ --out
    src/clip.bvh.gz`` replaced the archive / the clip by a cache (exit 0)."""
    archive = tmp_path / "src.tar.xz"
    with tarfile.open(archive, "w:xz") as tar:
        tar.add(sample_clips[0], arcname=sample_clips[0].name)
    before = archive.read_bytes()
    line = prepare_error(capsys, "--data", archive, "--out", archive, "--force")
    assert f"--out {archive} is an input file (--data)" in line
    assert archive.read_bytes() == before
    folder = tmp_path / "src"
    folder.mkdir()
    clip = folder / sample_clips[1].name
    shutil.copy(sample_clips[1], clip)
    line = prepare_error(capsys, "--data", folder, "--out", clip, "--force")
    assert f"--out {clip} lies in the input folder {folder} (--data)" in line
    line = prepare_error(capsys, "--data", folder, "--out", tmp_path / "cache.bvh.gz")
    assert f"--out {tmp_path / 'cache.bvh.gz'}: expected a name ending in .npz" in line
    line = prepare_error(capsys, "--data", archive, "--data", folder, "--out", folder / "cache.npz")
    assert f"--out {folder / 'cache.npz'} lies in the input folder {folder} (--data)" in line
    assert clip.read_bytes() == sample_clips[1].read_bytes() and sorted(folder.iterdir()) == [clip]


def test_prepare_needs_force_to_overwrite_its_out(sample_clips, tmp_path, capsys):
    out = tmp_path / "cache.npz"
    out.write_bytes(b"an earlier cache")
    line = prepare_error(capsys, "--data", sample_clips[0], "--out", out)
    assert f"--out {out} exists; pass --force to overwrite it" in line
    assert out.read_bytes() == b"an earlier cache"
    assert cli.main(["prepare", "--data", str(sample_clips[0]), "--out", str(out), "--force", "--quiet"]) == 0
    assert dataset.load(out).names == [sample_clips[0].name]


def test_a_truncated_gzip_clip_is_named_in_one_line(sample_clips, tmp_path, capsys):
    """Audit finding 12: a short cut ``.bvh.gz`` given to --data raised EOFError from
    ``tarfile.is_tarfile`` (exit 1, a traceback)."""
    short = tmp_path / "short.bvh.gz"
    short.write_bytes(gzip.compress(gzip.decompress(sample_clips[0].read_bytes())[:400])[:200])
    line = prepare_error(capsys, "--data", short, "--out", tmp_path / "c.npz")
    assert f"{short}:" in line and "Traceback" not in line
    assert not (tmp_path / "c.npz").exists()
