"""BVH reading and writing: round trips, any channel layout, and clear errors for malformed files."""

import gzip
import os
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qtg_runtime import bvh, quat

X, Y, Z = np.eye(3)


def rotation_distance(p, q):
    """Sign-agnostic distance of unit quaternions, per element."""
    return np.minimum(np.abs(p - q).max(axis=-1), np.abs(p + q).max(axis=-1))


def hand_matrix(axis, degrees):
    """Rotation matrices ``(F, 3, 3)`` about a coordinate axis, written out by hand."""
    a = np.radians(degrees)
    c, s, o, l = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    m = {"X": [[l, o, o], [o, c, -s], [o, s, c]],
         "Y": [[c, o, s], [o, l, o], [-s, o, c]],
         "Z": [[c, -s, o], [s, c, o], [o, o, l]]}[axis]
    return np.moveaxis(np.array(m), -1, 0)


def assert_same_motion(a, b, rot_tol=1e-6, pos_tol=1e-4):
    assert a.names == b.names
    np.testing.assert_array_equal(a.parents, b.parents)
    np.testing.assert_allclose(a.offsets, b.offsets, atol=pos_tol)
    assert a.rotations.shape == b.rotations.shape and a.positions.shape == b.positions.shape
    assert rotation_distance(a.rotations, b.rotations).max() < rot_tol
    np.testing.assert_allclose(a.positions, b.positions, atol=pos_tol)
    np.testing.assert_allclose(a.frame_time, b.frame_time, rtol=1e-6)
    assert [p for p, _ in a.end_sites] == [p for p, _ in b.end_sites]
    for (_, oa), (_, ob) in zip(a.end_sites, b.end_sites):
        np.testing.assert_allclose(oa, ob, atol=pos_tol)


# -- a synthetic file with unusual layouts ------------------------------------------------

# (name, depth, offset, channels); "End" rows are End Sites. Nested four deep, channels in
# XYZ, YXZ, ZYX and interleaved orders, position channels on a non-root joint, a joint
# without channels, two End Sites on one joint.
LAYOUT = [
    ("Pelvis", 0, (1.0, 90.0, -2.0), "Xposition Yposition Zposition Xrotation Yrotation Zrotation"),
    ("Spine", 1, (0.0, 10.0, 0.0), "Yrotation Xrotation Zrotation"),
    ("Neck", 2, (0.0, 20.5, 1.25), "Zrotation Yposition Xrotation Xposition Yrotation Zposition"),
    ("Head", 3, (0.0, 8.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("End", 4, (0.0, 12.0, 0.0), None),
    ("End", 3, (3.0, 1.0, 0.0), None),
    ("End", 3, (-3.0, 1.0, 0.0), None),
    ("Prop", 1, (5.0, 0.0, 0.0), ""),
    ("Leg", 1, (-8.0, -4.0, 0.0), "Xrotation Zrotation Yrotation"),
    ("End", 2, (0.0, -40.0, 0.0), None),
]


def synthetic_text(frames=5, frame_time=1 / 24, seed=0):
    """BVH text of LAYOUT with random channel values, and the values ``(F, C)``."""
    rng = np.random.default_rng(seed)
    lines = ["HIERARCHY"]
    depth_open = []
    n_channels = 0
    for name, depth, offset, chans in LAYOUT:
        while depth_open and depth_open[-1] >= depth:
            lines.append("\t" * depth_open.pop() + "}")
        tab = "\t" * depth
        lines.append(tab + ("End Site" if name == "End" else ("ROOT " if depth == 0 else "JOINT ") + name))
        lines.append(tab + "{")
        lines.append(tab + "\tOFFSET " + " ".join(f"{v:.6f}" for v in offset))
        if chans is not None:
            c = chans.split()
            lines.append(tab + f"\tCHANNELS {len(c)} " + " ".join(c))
            n_channels += len(c)
        depth_open.append(depth)
    while depth_open:
        lines.append("\t" * depth_open.pop() + "}")
    values = rng.uniform(-170.0, 170.0, size=(frames, n_channels)).round(4)
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {frame_time:.8f}"]
    lines += [" ".join(f"{v:.4f}" for v in row) for row in values]
    return "\n".join(lines) + "\n", values


def test_synthetic_layout_is_read_as_written():
    text, values = synthetic_text()
    m = bvh.loads(text)
    assert m.names == ["Pelvis", "Spine", "Neck", "Head", "Prop", "Leg"]
    np.testing.assert_array_equal(m.parents, [-1, 0, 1, 2, 0, 0])
    np.testing.assert_allclose(m.offsets[2], [0.0, 20.5, 1.25])
    assert [p for p, _ in m.end_sites] == [3, 2, 2, 5]
    np.testing.assert_allclose(m.end_sites[0][1], [0.0, 12.0, 0.0])
    np.testing.assert_allclose(m.frame_time, 1 / 24, rtol=1e-7)
    assert m.rotations.shape == (5, 6, 4) and m.positions.shape == (5, 6, 3)
    # Columns, counted by hand from LAYOUT: Pelvis 0-5, Spine 6-8, Neck 9-14, Head 15-17, Leg 18-20.
    v = values
    np.testing.assert_allclose(m.positions[:, 0], v[:, 0:3])
    np.testing.assert_allclose(m.positions[:, 2], np.stack([v[:, 12], v[:, 10], v[:, 14]], -1))  # X, Y, Z
    np.testing.assert_allclose(m.positions[:, 1], np.broadcast_to([0.0, 10.0, 0.0], (5, 3)))
    np.testing.assert_allclose(m.positions[:, 4], np.broadcast_to([5.0, 0.0, 0.0], (5, 3)))
    expected = {
        0: hand_matrix("X", v[:, 3]) @ hand_matrix("Y", v[:, 4]) @ hand_matrix("Z", v[:, 5]),
        1: hand_matrix("Y", v[:, 6]) @ hand_matrix("X", v[:, 7]) @ hand_matrix("Z", v[:, 8]),
        2: hand_matrix("Z", v[:, 9]) @ hand_matrix("X", v[:, 11]) @ hand_matrix("Y", v[:, 13]),
        3: hand_matrix("Z", v[:, 15]) @ hand_matrix("Y", v[:, 16]) @ hand_matrix("X", v[:, 17]),
        5: hand_matrix("X", v[:, 18]) @ hand_matrix("Z", v[:, 19]) @ hand_matrix("Y", v[:, 20]),
    }
    for j, mat in expected.items():
        np.testing.assert_allclose(quat.to_matrix(m.rotations[:, j]), mat, atol=1e-12, err_msg=m.names[j])
    np.testing.assert_allclose(m.rotations[:, 4], np.broadcast_to([1.0, 0.0, 0.0, 0.0], (5, 4)))
    np.testing.assert_allclose(np.linalg.norm(m.rotations, axis=-1), 1.0, atol=1e-12)


def test_brace_on_the_declaration_line_reads_the_same():
    """``ROOT Pelvis {`` / ``JOINT Spine {`` / ``End Site {``, as some exporters write."""
    text, _ = synthetic_text(seed=4)
    lines = text.splitlines()
    joined = []
    for line in lines:
        if line.strip() == "{" and joined and joined[-1].split()[0] in ("ROOT", "JOINT", "End"):
            joined[-1] += " {"
        else:
            joined.append(line)
    assert sum(line.rstrip().endswith(" {") for line in joined) == 10 and "{" not in [x.strip() for x in joined]
    a, b = bvh.loads(text), bvh.loads("\n".join(joined))
    assert (a.names, a.channels, a.end_sites[1][0]) == (b.names, b.channels, b.end_sites[1][0])
    for field in ("parents", "offsets", "positions", "rotations"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    # A missing OFFSET is still reported on the closing brace's own line.
    k = next(i for i, line in enumerate(joined) if line.strip().startswith("OFFSET"))
    broken = joined[:k] + joined[k + 1:]
    with pytest.raises(bvh.BVHError, match="has no OFFSET"):
        bvh.loads("\n".join(broken))
    with pytest.raises(bvh.BVHError, match=r"line 2: unexpected 'x' after '\{'"):
        bvh.loads("HIERARCHY\nROOT Pelvis { x\n")


@pytest.mark.parametrize("suffix", [".bvh", ".bvh.gz"])
def test_synthetic_round_trip(tmp_path, suffix):
    text, _ = synthetic_text(frames=40, seed=3)
    m = bvh.loads(text)
    path = tmp_path / f"synthetic{suffix}"
    bvh.save(path, m)
    if suffix == ".bvh.gz":
        assert gzip.decompress(path.read_bytes()).startswith(b"HIERARCHY")
    else:
        assert path.read_text().startswith("HIERARCHY")
    m2 = bvh.load(path)
    assert_same_motion(m, m2)
    assert m2.channels == m.channels
    # And a second generation is identical to the first.
    bvh.save(tmp_path / f"again{suffix}", m2)
    assert_same_motion(m2, bvh.load(tmp_path / f"again{suffix}"))


@pytest.mark.parametrize("order", ["xyz", "xzy", "yxz", "yzx", "zxy", "zyx"])
def test_round_trip_in_every_channel_order(tmp_path, order):
    """A motion re-saved with another rotation-channel order keeps its rotations, even near gimbal lock."""
    m = bvh.loads(synthetic_text(frames=30, seed=5)[0])
    rng = np.random.default_rng(7)
    q = rng.normal(size=m.rotations.shape)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    # Some frames at and next to gimbal lock of the order (middle angle +-90 degrees).
    lock = quat.from_euler(np.array([[0.3, np.pi / 2, -1.1], [2.0, -np.pi / 2 + 1e-6, 0.5]]), order)
    q[:2] = lock[:, None]
    m.rotations = q
    m.channels = [[c for c in chans if c.endswith("position")] + [a.upper() + "rotation" for a in order]
                  if chans else [] for chans in m.channels]
    m.channels[4] = []  # Prop keeps no channels
    m.rotations[:, 4] = [1.0, 0.0, 0.0, 0.0]
    path = tmp_path / f"{order}.bvh"
    bvh.save(path, m)
    assert f"CHANNELS 3 {' '.join(a.upper() + 'rotation' for a in order)}" in path.read_text()
    assert_same_motion(m, bvh.load(path))


def test_motion_in_non_depth_first_order_is_saved_readably(tmp_path):
    """Joints listed (0, 1, 2, 3) with 3 a child of 1: the file lists them depth first (0, 1, 3, 2)."""
    F = 6
    rng = np.random.default_rng(0)
    q = rng.normal(size=(F, 4, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    offsets = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    positions = np.repeat(offsets[None], F, axis=0)
    positions[:, 0] = rng.normal(size=(F, 3))
    m = bvh.Motion(names=["r", "a", "b", "c"], parents=np.array([-1, 0, 0, 1]), offsets=offsets,
                   positions=positions, rotations=q, frame_time=1 / 30)
    path = tmp_path / "dfs.bvh"
    bvh.save(path, m)
    m2 = bvh.load(path)
    assert m2.names == ["r", "a", "c", "b"]
    np.testing.assert_array_equal(m2.parents, [-1, 0, 1, 0])
    perm = [0, 1, 3, 2]
    assert rotation_distance(m2.rotations, q[:, perm]).max() < 1e-6
    np.testing.assert_allclose(m2.positions, positions[:, perm], atol=1e-4)


def test_every_sample_clip_round_trips(tmp_path, sample_clips):
    for path in sample_clips:
        m = bvh.load(path)
        assert len(m.names) == 22 and m.frames >= 60
        assert abs(m.fps - 30.0) < 1e-3
        assert m.parents[0] == -1 and np.all(m.parents[1:] < np.arange(1, len(m.parents)))
        out = tmp_path / path.name
        bvh.save(out, m)
        assert_same_motion(m, bvh.load(out))
        plain = tmp_path / path.name.replace(".bvh.gz", ".bvh")
        bvh.save(plain, m)
        assert_same_motion(m, bvh.load(plain))


def test_sample_clip_values_match_the_text(sample_clips):
    """Spot check against the raw file: the first frame's Hips position channels, and
    a joint rotation rebuilt by hand from its three ZXY channel values."""
    path = sample_clips[0]
    lines = gzip.decompress(path.read_bytes()).decode().splitlines()
    first = lines.index("MOTION") + 3
    values = np.array(lines[first].split(), float)
    m = bvh.load(path)
    # Columns: joint_Root 0-5, Hips 6-11 (X Y Z position, Z X Y rotation), Spine 12-14.
    assert m.names[:3] == ["joint_Root", "Hips", "Spine"]
    np.testing.assert_allclose(m.positions[0, 1], values[6:9])
    mat = hand_matrix("Z", values[12:13]) @ hand_matrix("X", values[13:14]) @ hand_matrix("Y", values[14:15])
    np.testing.assert_allclose(quat.to_matrix(m.rotations[0, 2]), mat[0], atol=1e-12)


def test_load_every_archive_clip(archive_source):
    """All 647 clips of the shared archive: 22 joints, >= 60 frames, 30 fps."""
    from qtg_export import dataset  # reads the folder or the .tar.xz alike

    count = 0
    for name, loader in dataset.iter_sources(archive_source):
        m = loader()
        assert len(m.names) == 22, name
        assert m.frames >= 60, name
        assert abs(m.fps - 30.0) < 1e-3, name
        assert np.all(np.isfinite(m.rotations)), name
        count += 1
    assert count == 647


def test_save_is_atomic_and_leaves_no_temporary_files(tmp_path, sample_clips):
    m = bvh.load(sample_clips[0])
    bvh.save(tmp_path / "a.bvh.gz", m)
    bvh.save(tmp_path / "a.bvh.gz", m)  # overwrite
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bvh.gz"]
    bvh.atomic_write_bytes(tmp_path / "b.bin", b"xyz")
    assert (tmp_path / "b.bin").read_bytes() == b"xyz"


# -- malformed files ----------------------------------------------------------------------

SMALL = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Leg
\t{
\t\tOFFSET 0 -10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -40 0
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 90 0 0 0 0 10 0 0
1 90 0 0 5 0 20 0 0
2 90 0 0 10 0 30 0 0
"""
# 1-based line numbers in SMALL
L_CHANNELS, L_JOINT, L_BRACE, L_END_CLOSE, L_MOTION, L_FRAMES, L_TIME, L_F0, L_F1, L_F2 = 5, 6, 7, 13, 16, 17, 18, 19, 20, 21


def test_small_file_is_valid():
    m = bvh.loads(SMALL)
    assert m.frames == 3 and m.names == ["Hips", "Leg"]
    np.testing.assert_allclose(m.positions[:, 0, 0], [0, 1, 2])
    assert SMALL.splitlines()[L_MOTION - 1] == "MOTION"
    assert SMALL.splitlines()[L_F2 - 1].startswith("2 90")


def edit(line, new):
    """SMALL with 1-based ``line`` replaced (``None`` deletes it; a list inserts lines)."""
    lines = SMALL.splitlines()
    lines[line - 1:line] = [] if new is None else ([new] if isinstance(new, str) else new)
    return "\n".join(lines) + "\n"


MALFORMED = [
    # (what, text, line, words the message must contain)
    ("truncated motion", edit(L_F2, None), L_F1, "truncated"),
    ("frame cut in the middle", SMALL[:SMALL.rindex("30 0 0")] + "3", L_F2, "values"),
    ("too few values in a frame", edit(L_F1, "1 90 0 0 5 0 20 0"), L_F1, "8 values"),
    ("too many values in a frame", edit(L_F0, "0 90 0 0 0 0 10 0 0 7"), L_F0, "10 values"),
    ("blank line inside the motion", edit(L_F1, ""), L_F1, "blank line where frame 1"),
    ("more frames than declared", SMALL + "3 90 0 0 0 0 0 0 0\n", L_F2 + 1, "more frame"),
    # finding 27: a blank line inserted between frames was reported as line 21, 'more frame lines'
    ("blank line between frames", edit(L_F1, ["", SMALL.splitlines()[L_F1 - 1]]), L_F1, "blank line where frame 1"),
    ("blank line after the frame time", edit(L_F0, ["   ", SMALL.splitlines()[L_F0 - 1]]), L_F0,
     "blank line where frame 0"),
    ("unknown channel", edit(L_CHANNELS, "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Wrotation Yrotation"),
     L_CHANNELS, "Wrotation"),
    ("channel count disagrees", edit(L_CHANNELS, "\tCHANNELS 5 Xposition Yposition Zposition Zrotation Xrotation Yrotation"),
     L_CHANNELS, "5"),
    ("two rotation channels", edit(L_CHANNELS, "\tCHANNELS 2 Zrotation Xrotation"), L_CHANNELS, "rotation"),
    ("not a number", edit(L_F1, "1 90 0 0 five 0 20 0 0"), L_F1, "five"),
    ("not finite", edit(L_F2, "2 90 0 0 nan 0 30 0 0"), L_F2, "finite"),
    ("offset not a number", edit(4, "\tOFFSET 0 zero 0"), 4, "zero"),
    ("offset with two values", edit(4, "\tOFFSET 0 0"), 4, "3 values"),
    # one '}' more after the End Site: lines 14 and 15 close Leg and Hips, line 16 is the extra one
    ("unbalanced: extra }", edit(L_END_CLOSE, ["\t\t}", "\t}"]), 16, "unbalanced"),
    ("unbalanced: missing }", edit(15, None), L_MOTION - 1, "unbalanced"),
    ("no MOTION section", SMALL[:SMALL.index("MOTION")], 15, "MOTION"),
    ("no frame count", edit(L_FRAMES, "Frame: 3"), L_FRAMES, "Frames:"),
    ("negative frame count", edit(L_FRAMES, "Frames: -3"), L_FRAMES, "-3"),
    ("frame time not a number", edit(L_TIME, "Frame Time: fast"), L_TIME, "fast"),
    ("zero frame time", edit(L_TIME, "Frame Time: 0"), L_TIME, "positive"),
    ("JOINT without a brace", edit(L_BRACE, None), L_BRACE, "'{'"),
    ("JOINT without a name", edit(L_JOINT, "\tJOINT"), L_JOINT, "name"),
    ("no HIERARCHY", SMALL.replace("HIERARCHY", "HIERARCH"), 1, "HIERARCHY"),
    ("unexpected keyword", edit(L_CHANNELS, "\tCHANELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"),
     L_CHANNELS, "CHANELS"),
    ("joint without OFFSET", edit(8, None), 13, "OFFSET"),
    ("End Site without OFFSET", edit(12, None), 12, "OFFSET"),
    ("a second ROOT", edit(L_MOTION, ["ROOT Other", "{", "OFFSET 0 0 0", "}", "MOTION"]), L_MOTION, "ROOT"),
]


@pytest.mark.parametrize("what,text,line,words", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_file_names_file_line_and_problem(tmp_path, what, text, line, words):
    path = tmp_path / "broken.bvh"
    path.write_text(text)
    with pytest.raises(bvh.BVHError) as info:
        bvh.load(path)
    err = info.value
    assert isinstance(err, ValueError)
    message = str(err)
    assert str(path) in message
    assert re.search(rf"\bline {line}\b", message), f"{what}: expected line {line} in {message!r}"
    assert err.line == line
    assert words.lower() in message.lower(), f"{what}: {message!r} does not say {words!r}"
    # The same from a string and from a gzipped file.
    with pytest.raises(bvh.BVHError, match=rf"clip\.txt, line {line}\b"):
        bvh.loads(text, "clip.txt")
    gz = tmp_path / "broken.bvh.gz"
    gz.write_bytes(gzip.compress(text.encode()))
    with pytest.raises(bvh.BVHError, match=rf"broken\.bvh\.gz, line {line}\b"):
        bvh.load(gz)


def test_damaged_gzip_and_binary_files_are_bvh_errors(tmp_path, sample_clips):
    data = sample_clips[0].read_bytes()
    cut = tmp_path / "cut.bvh.gz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(bvh.BVHError, match="cut.bvh.gz"):
        bvh.load(cut)
    corrupt = tmp_path / "corrupt.bvh.gz"
    corrupt.write_bytes(data[:20] + bytes(200) + data[220:])
    with pytest.raises(bvh.BVHError, match="corrupt.bvh.gz"):
        bvh.load(corrupt)
    binary = tmp_path / "binary.bvh"
    binary.write_bytes(b"\xff\xfe\x00" * 50)
    with pytest.raises(bvh.BVHError, match="binary.bvh"):
        bvh.load(binary)
    empty = tmp_path / "empty.bvh"
    empty.write_text("")
    with pytest.raises(bvh.BVHError, match="empty.bvh"):
        bvh.load(empty)
    with pytest.raises(FileNotFoundError):
        bvh.load(tmp_path / "missing.bvh")


def load_or_bvh_error(text):
    """The motion of BVH ``text``, or None where the reader refuses it with a BVHError
    that names the file (any other exception fails the test)."""
    try:
        return bvh.loads(text, "fuzz.bvh")
    except bvh.BVHError as e:
        assert str(e).startswith("fuzz.bvh")
        return None


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_mutated_files_load_or_raise_bvh_error(data):
    """Delete, duplicate or garble any line or token: the reader either returns a complete
    motion or raises BVHError, never IndexError, KeyError or a partial read."""
    lines = SMALL.splitlines()
    i = data.draw(st.integers(0, len(lines) - 1), label="line")
    kind = data.draw(st.sampled_from(["delete", "duplicate", "garble", "cut"]), label="kind")
    if kind == "delete":
        del lines[i]
    elif kind == "duplicate":
        lines.insert(i, lines[i])
    elif kind == "garble":
        tokens = lines[i].split() or [""]
        k = data.draw(st.integers(0, len(tokens) - 1), label="token")
        tokens[k] = data.draw(st.sampled_from(["", "{", "}", "x", "1e999", "-", "End", "JOINT", "3.5.1", "MOTION"]))
        lines[i] = " ".join(tokens)
    else:
        lines = lines[:i]
    text = "\n".join(lines) + "\n"
    m = load_or_bvh_error(text)
    if m is None:
        return
    n_channels = sum(len(c) for c in m.channels)
    frames = [l for l in text.splitlines()[text.splitlines().index("MOTION") + 3:] if l.strip()]
    assert len(frames) == m.frames and all(len(l.split()) == n_channels for l in frames)
    assert np.all(np.isfinite(m.rotations)) and np.all(np.isfinite(m.positions))


def test_dumps_rejects_inconsistent_motion():
    m = bvh.loads(SMALL)
    m.parents = np.array([-1, -1])
    with pytest.raises(ValueError, match="root"):
        bvh.dumps(m)


# -- hostile files (issue 14, items 3 and 9) ----------------------------------------------

HOSTILE = [
    # (what, text, line, words the message must contain)
    ("superscript frame count", edit(L_FRAMES, "Frames: \u00b2"), L_FRAMES, "non-negative integer"),
    ("frame count beyond int()'s digits", edit(L_FRAMES, "Frames: " + "9" * 5000), L_FRAMES, "more than the 10,000,000"),
    ("frame count too large", edit(L_FRAMES, "Frames: 10000001"), L_FRAMES, "more than"),
    ("superscript channel count",
     edit(L_CHANNELS, "\tCHANNELS \u00b3 Zrotation Xrotation Yrotation"), L_CHANNELS, "CHANNELS needs a count"),
    ("channel count beyond int()'s digits",
     edit(L_CHANNELS, "\tCHANNELS " + "9" * 5000 + " Zrotation"), L_CHANNELS, "CHANNELS needs a count"),
    ("underscore in a frame value", edit(L_F1, "1 90 0 0 5 0 2_0 0 0"), L_F1, "'2_0'"),
    ("Arabic-Indic digit in a frame value", edit(L_F1, "1 90 0 0 5 0 \u0661 0 0"), L_F1, "'\u0661'"),
    ("underscore in an offset", edit(4, "\tOFFSET 0 1_0 0"), 4, "'1_0'"),
    ("Arabic-Indic digit in the frame time", edit(L_TIME, "Frame Time: \u0661"), L_TIME, "number"),
    ("underscore in the frame time", edit(L_TIME, "Frame Time: 0.0_1"), L_TIME, "number"),
    ("frame time of a million seconds", edit(L_TIME, "Frame Time: 1000000"), L_TIME, "outside 0.0001 .. 10 s"),
    ("frame time 1e300", edit(L_TIME, "Frame Time: 1e300"), L_TIME, "outside"),
    ("frame time 1e-300", edit(L_TIME, "Frame Time: 1e-300"), L_TIME, "outside"),
    ("frame time inf", edit(L_TIME, "Frame Time: inf"), L_TIME, "positive"),
    ("duplicate joint name", edit(L_JOINT, "\tJOINT Hips"), L_JOINT, "'Hips' is used twice"),
    ("a brace as a joint name", edit(L_JOINT, "\tJOINT }"), L_JOINT, "a brace is not a name"),
]


@pytest.mark.parametrize("what,text,line,words", HOSTILE, ids=[m[0] for m in HOSTILE])
def test_hostile_file_is_a_bvh_error_naming_file_and_line(tmp_path, what, text, line, words):
    path = tmp_path / "hostile.bvh"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(bvh.BVHError) as info:
        bvh.load(path)
    message = str(info.value)
    assert message.startswith(f"{path}, line {line}: "), message
    assert words in message, f"{what}: {message!r} does not say {words!r}"


def test_frame_time_bounds_are_inclusive():
    assert bvh.loads(edit(L_TIME, "Frame Time: 10")).frame_time == 10.0
    assert bvh.loads(edit(L_TIME, "Frame Time: 0.0001")).frame_time == 1e-4
    assert bvh.loads(edit(L_TIME, "Frame Time: 1E-2")).frame_time == 0.01


def test_frame_time_bound_keeps_resampling_bounded(tmp_path):
    """Item 3: resampling a clip of 'Frame Time: 1000000' to 30 fps allocated without bound;
    now the dataset build stops at the file, with its name and line."""
    from qtg_export import dataset

    folder = tmp_path / "clips"
    folder.mkdir()
    (folder / "slow.bvh").write_text(edit(L_TIME, "Frame Time: 1000000"))
    with pytest.raises(bvh.BVHError, match=rf"slow\.bvh, line {L_TIME}: frame time 1000000 s is outside"):
        dataset.prepare(folder, tmp_path / "c.npz", progress=False)
    assert not (tmp_path / "c.npz").exists()


@pytest.mark.parametrize("suffix", [".bvh", ".bvh.gz"])
def test_byte_order_mark_is_accepted(tmp_path, suffix):
    data = b"\xef\xbb\xbf" + SMALL.encode()
    path = tmp_path / f"bom{suffix}"
    path.write_bytes(gzip.compress(data) if suffix.endswith(".gz") else data)
    assert_same_motion(bvh.load(path), bvh.loads(SMALL))
    assert_same_motion(bvh.loads("\ufeff" + SMALL), bvh.loads(SMALL))


def deep_chain(depth, frames=2):
    """A chain of ``depth`` joints, each 1 cm above its parent, turning a little."""
    names = [f"j{k}" for k in range(depth)]
    parents = np.arange(-1, depth - 1)
    offsets = np.tile([0.0, 1.0, 0.0], (depth, 1))
    rot = quat.from_angle_axis(np.linspace(0, 0.3, frames * depth).reshape(frames, depth), np.array([0.0, 0.0, 1.0]))
    return bvh.Motion(names=names, parents=parents, offsets=offsets, positions=np.broadcast_to(offsets, (frames, depth, 3)).copy(),
                      rotations=rot, frame_time=1 / 30)


@pytest.mark.parametrize("suffix", [".bvh", ".bvh.gz"])
def test_a_1200_deep_chain_saves_and_loads(tmp_path, suffix):
    """Item 9: save raised RecursionError at 1,200 joints deep, though the file loads."""
    m = deep_chain(1200)
    path = tmp_path / f"deep{suffix}"
    bvh.save(path, m)
    back = bvh.load(path)
    assert back.names == m.names and back.frames == 2
    np.testing.assert_array_equal(back.parents, m.parents)
    assert rotation_distance(back.rotations, m.rotations).max() < 1e-6


def test_upper_case_gz_suffix_is_compressed(tmp_path):
    """A sibling of item 10's '--out U.BVH.GZ is written uncompressed'."""
    path = tmp_path / "U.BVH.GZ"
    bvh.save(path, bvh.loads(SMALL))
    assert path.read_bytes()[:2] == b"\x1f\x8b"
    assert_same_motion(bvh.load(path), bvh.loads(SMALL))


def unwritable(change):
    m = bvh.loads(SMALL)
    change(m)
    return m


@pytest.mark.parametrize("change,words", [
    (lambda m: m.names.__setitem__(1, "Hips"), "used twice"),
    (lambda m: m.names.__setitem__(1, "Left Leg\nJOINT x"), "cannot be written"),
    (lambda m: m.names.__setitem__(1, ""), "cannot be written"),
    (lambda m: m.names.__setitem__(1, "a { b"), "cannot be written"),
    (lambda m: m.rotations.__setitem__((1, 1), np.nan), "frame 1"),
    (lambda m: m.positions.__setitem__((2, 0, 0), np.inf), "frame 2"),
    (lambda m: setattr(m, "frame_time", 1e6), "frame time"),
    (lambda m: setattr(m, "parents", np.array([-1, 5])), "root"),
    (lambda m: m.channels.__setitem__(1, ["Zrotation", "Wrotation", "Yrotation"]), "channels"),
], ids=["duplicate", "newline", "empty", "brace", "nan rotation", "inf position", "frame time", "parent", "channel"])
def test_save_refuses_what_would_not_read_back(tmp_path, change, words):
    path = tmp_path / "out.bvh"
    with pytest.raises(ValueError, match=words) as info:
        bvh.save(path, unwritable(change))
    assert str(info.value).startswith(f"{path}: motion: ")
    assert not path.exists()


def test_dumps_refuses_a_parent_cycle():
    m = deep_chain(4)
    m.parents = np.array([-1, 0, 3, 2])
    with pytest.raises(ValueError, match=r"joints \[2, 3\] are not below the root"):
        bvh.dumps(m)


# Replacement tokens for the fuzzer: the classes of hostile text found so far.
HOSTILE_TOKENS = ["", "{", "}", "x", "1e999", "-", "End", "JOINT", "ROOT", "3.5.1", "MOTION", "CHANNELS", "OFFSET",
                  "\u00b2", "\u00b3", "1_0", "\u0661", "\ufeff", "1e300", "1e-300", "-0", "9" * 5000, "nan", "Hips",
                  "Site", "Frames:", "Time:", "\x00", "\u2028", "0x10", "+5", ".5", "5."]


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_randomly_edited_files_load_or_raise_bvh_error_and_round_trip(data):
    """Several random edits (insert, replace or delete tokens, lines or characters, any
    Unicode included): the reader returns a motion or raises BVHError naming the file;
    a motion it returns saves and reads back the same."""
    text = SMALL
    for _ in range(data.draw(st.integers(1, 4), label="edits")):
        lines = text.splitlines()
        i = data.draw(st.integers(0, max(len(lines) - 1, 0)), label="line")
        tokens = lines[i].split() if lines else []
        kind = data.draw(st.sampled_from(["token", "insert token", "char", "delete line", "duplicate line", "cut"]))
        if kind in ("token", "insert token"):
            new = data.draw(st.one_of(st.sampled_from(HOSTILE_TOKENS), st.text(max_size=4)), label="new")
            k = data.draw(st.integers(0, len(tokens)), label="at")
            tokens[k:k + (kind == "token")] = [new]
            lines[i] = " ".join(tokens)
        elif kind == "char":
            k = data.draw(st.integers(0, len(text)), label="at")
            text = text[:k] + data.draw(st.characters(), label="char") + text[k + 1:]
            continue
        elif kind == "delete line" and lines:
            del lines[i]
        elif kind == "duplicate line" and lines:
            lines.insert(i, lines[i])
        else:
            lines = lines[:i]
        text = "\n".join(lines) + "\n"
    m = load_or_bvh_error(text)
    if m is None:
        return
    assert np.all(np.isfinite(m.rotations)) and np.all(np.isfinite(m.positions))
    assert bvh.MIN_FRAME_TIME <= m.frame_time <= bvh.MAX_FRAME_TIME
    assert len(set(m.names)) == len(m.names)
    back = bvh.loads(bvh.dumps(m, precision=9), "again.bvh")
    assert back.names == m.names and back.frames == m.frames
    np.testing.assert_allclose(back.positions, m.positions, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("frames, frame_time", [("Frames:\t3", "Frame\tTime:\t0.0333333"),
                                               ("Frames:  3", "Frame  Time: 0.0333333"),
                                               ("\tFrames: 3 ", "Frame Time:0.0333333")])
def test_header_words_may_be_separated_by_any_whitespace(frames, frame_time):
    """Finding 27: 'Frame\\tTime:' was refused with "expected 'Frame Time:'"."""
    text = edit(L_TIME, frame_time)
    lines = text.splitlines()
    lines[L_FRAMES - 1] = frames
    m = bvh.loads("\n".join(lines) + "\n")
    want = bvh.loads(SMALL)
    assert m.frames == 3 and m.frame_time == want.frame_time
    np.testing.assert_array_equal(m.rotations, want.rotations)
    with pytest.raises(bvh.BVHError, match=rf"line {L_TIME}: expected 'Frame Time:', got 'FrameTime: 0.03'"):
        bvh.loads(edit(L_TIME, "FrameTime: 0.03"))


def test_load_takes_str_bytes_and_path_like_paths(tmp_path):
    """Finding 15: bvh.load(b'/path') raised a TypeError."""
    path = tmp_path / "small.bvh"
    path.write_text(SMALL)
    for p in (path, str(path), os.fsencode(path)):
        m = bvh.load(p)
        assert m.frames == 3 and m.names == ["Hips", "Leg"]
    bad_file = tmp_path / "bad.bvh"
    bad_file.write_text("x\n")
    with pytest.raises(bvh.BVHError, match=rf"^{re.escape(str(bad_file))}, line 1: expected 'HIERARCHY'"):
        bvh.load(os.fsencode(bad_file))  # the error names the path as text
    for bad in (5, None, [str(path)]):
        with pytest.raises(ValueError, match=r"^bvh\.load path: expected a file path \(str, bytes or os\.PathLike\)"):
            bvh.load(bad)
