"""`qtg generate`: files on the source skeleton, placement, ground truth and errors, file safety.

Expected values are computed here from the clips with forward kinematics and the
placement rule written out by hand, not by the code under test.
"""

import gzip
import os
import re
import subprocess
import sys

import numpy as np
import pytest

import qtg_runtime
from qtg_export import cli
from qtg_runtime import baselines, bvh, quat, rig, skeleton, space

WALK = "dataset-2_walk_normal_013.bvh.gz"
RUN = "dataset-2_run_normal_001.bvh.gz"
TURN = "dataset-2_walk-turn-right_normal_001.bvh.gz"
T = 30


@pytest.fixture(scope="module")
def model():
    """The shipped model (qtg_runtime/models/qtg.npz), the one `qtg generate` uses by default."""
    return qtg_runtime.load_model()


def qtg(*argv):
    return cli.main(["generate", *map(str, argv)])


def fk(motion):
    return skeleton.forward_kinematics(motion.rotations, motion.positions, motion.parents)


def yaw(q):
    f = quat.rotate(q, np.array([0.0, 0.0, 1.0]))
    return np.arctan2(f[..., 0], f[..., 2])


def about_y(angle):
    return np.array([np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0])


def ground(v):
    return np.asarray(v) * np.array([1.0, 0.0, 1.0])


def model_view(motion, names):
    """Root position, rotations (root global, others local), parents and offsets of the model joints."""
    idx = [motion.names.index(n) for n in names]
    g_rot, g_pos = fk(motion)
    rot = motion.rotations[:, idx].copy()
    rot[:, 0] = g_rot[:, idx[0]]
    parents = np.array([-1] + [idx.index(motion.parents[j]) for j in idx[1:]])
    return g_pos[:, idx[0]], rot, parents, motion.offsets[idx], idx


def test_align_puts_the_target_where_a_motion_predicts(model, sample_dir, tmp_path):
    out = tmp_path / "w2r.bvh"
    assert qtg("--from", f"{sample_dir / WALK}:60", "--to", f"{sample_dir / RUN}:20", "--out", out) == 0
    A, B, O = bvh.load(sample_dir / WALK), bvh.load(sample_dir / RUN), bvh.load(out)
    assert O.frames == 2 + T + 2
    assert O.names == A.names and np.array_equal(O.parents, A.parents) and np.allclose(O.offsets, A.offsets, atol=1e-5)
    assert abs(O.frame_time - 1 / 30) < 1e-9
    (a_rot, a_pos), (b_rot, b_pos), (o_rot, o_pos) = fk(A), fk(B), fk(O)
    hips = A.names.index("Hips")
    # Past frames: A's frames 59 and 60, unchanged.
    assert np.allclose(o_pos[:2], a_pos[59:61], atol=1e-3)
    # Target frame 0 has the heading of A's frame 60 ...
    assert abs(np.angle(np.exp(1j * (yaw(o_rot[32, hips]) - yaw(a_rot[60, hips]))))) < 1e-5
    # ... and stands at A60 + 31 (v_A + R v_B) / 2 on the ground, at B's height.
    turn = about_y(yaw(a_rot[60, hips]) - yaw(b_rot[20, hips]))
    v_a = ground(a_pos[60, hips] - a_pos[59, hips])
    v_b = quat.rotate(turn, ground(b_pos[21, hips] - b_pos[20, hips]))
    dest = ground(a_pos[60, hips]) + (T + 1) * (v_a + v_b) / 2
    assert np.allclose(ground(o_pos[32, hips]), dest, atol=1e-3)
    assert abs(o_pos[32, hips, 1] - b_pos[20, hips, 1]) < 1e-3
    # The target pose is B's, turned by the same rotation about the vertical.
    rel_b = quat.rotate(turn, b_pos[20:22, 1:] - b_pos[20:22, hips:hips + 1])
    assert np.allclose(o_pos[32:, 1:] - o_pos[32:, hips:hips + 1], rel_b, atol=1e-3)
    # The character continues from where it was: the first generated frame is a step on.
    step = np.linalg.norm(ground(o_pos[2, hips] - o_pos[1, hips]))
    assert step < 3 * np.linalg.norm(v_a) + 2.0
    # joint_Root is not a model joint: it keeps its (static) source values.
    assert np.allclose(O.positions[:, 0], A.positions[60, 0], atol=1e-6)


def test_keep_leaves_both_clips_in_place(model, sample_dir, tmp_path):
    out = tmp_path / "keep.bvh"
    assert qtg("--from", f"{sample_dir / WALK}:60", "--to", f"{sample_dir / RUN}:20", "--place", "keep", "--out", out) == 0
    A, B, O = bvh.load(sample_dir / WALK), bvh.load(sample_dir / RUN), bvh.load(out)
    assert np.allclose(fk(O)[1][:2], fk(A)[1][59:61], atol=1e-3)
    assert np.allclose(fk(O)[1][32:], fk(B)[1][20:22], atol=1e-3)


def test_clip_mode_writes_the_truth_and_prints_the_errors(model, sample_dir, tmp_path, capsys):
    clip = sample_dir / TURN
    out = tmp_path / "turn.bvh"
    assert qtg("--clip", clip, "--at", 40, "--out", out) == 0
    printed = capsys.readouterr().out
    C, O, truth = bvh.load(clip), bvh.load(out), bvh.load(tmp_path / "turn.truth.bvh")
    c_pos = fk(C)[1]
    # Truth: the clip's frames 39 .. 72; the output's context frames are those frames.
    assert truth.frames == O.frames == 34 and truth.names == C.names
    assert np.allclose(fk(truth)[1], c_pos[39:73], atol=1e-3)
    assert np.allclose(fk(O)[1][:2], c_pos[39:41], atol=1e-3)
    assert np.allclose(fk(O)[1][32:], c_pos[71:73], atol=1e-3)
    errors = {m: float(v) for m, v in re.findall(r"^\s+(\w+)\s+([0-9.]+) cm$", printed, re.M)}
    assert set(errors) == {"qtg", "interpolation", "inertialization"}
    # Interpolation's error, from the clip by hand.
    root, rot, parents, offsets, idx = model_view(C, model.joint_names)
    ir, iq = baselines.interpolation(root[39:41], rot[39:41], root[71:73], rot[71:73])
    pos = space.global_positions(ir, iq, offsets, parents)
    expect = np.linalg.norm(pos - c_pos[41:71][:, idx], axis=-1).mean()
    assert abs(errors["interpolation"] - expect) < 0.006
    ir, iq = baselines.inertialization(root[39:41], rot[39:41], root[71:73], rot[71:73])
    expect = np.linalg.norm(space.global_positions(ir, iq, offsets, parents) - c_pos[41:71][:, idx], axis=-1).mean()
    assert abs(errors["inertialization"] - expect) < 0.006
    # The model's error, from the two written files.
    expect = np.linalg.norm(fk(O)[1][2:32][:, idx] - c_pos[41:71][:, idx], axis=-1).mean()
    assert abs(errors["qtg"] - expect) < 0.006


def test_missing_joints_are_named(model, sample_dir, tmp_path, capsys):
    m = bvh.load(sample_dir / TURN)
    m.names[m.names.index("Head")] = "Kopf"
    m.names[m.names.index("Toes_R")] = "ToeR"
    bad = tmp_path / "renamed.bvh"
    bvh.save(bad, m)
    assert qtg("--clip", bad, "--at", 40, "--out", tmp_path / "o.bvh") == 2
    err = capsys.readouterr().err
    assert "lacks 2" in err and "Head" in err and "Toes_R" in err and "renamed.bvh" in err
    assert not (tmp_path / "o.bvh").exists()


def test_refuses_to_overwrite_unless_forced(model, sample_dir, tmp_path, capsys):
    out = tmp_path / "o.bvh"
    out.write_text("keep me")
    args = ["--clip", sample_dir / TURN, "--at", 40, "--out", out]
    assert qtg(*args) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert out.read_text() == "keep me" and not (tmp_path / "o.truth.bvh").exists()
    assert qtg(*args, "--force") == 0
    assert bvh.load(out).frames == 34


def test_never_overwrites_an_input(model, sample_dir, tmp_path, capsys):
    src = tmp_path / "walk.bvh"
    src.write_bytes(gzip.decompress((sample_dir / WALK).read_bytes()))
    before = src.read_bytes()
    for args in (["--clip", src, "--at", 40, "--out", src, "--force"],
                 ["--from", f"{src}:60", "--to", f"{sample_dir / RUN}:20", "--out", src, "--force"],
                 ["--from", f"{src}:60", "--to", f"{sample_dir / RUN}:20", "--out", tmp_path / "x.bvh",
                  "--png", src, "--force"]):
        assert qtg(*args) == 2
        err = capsys.readouterr().err
        assert "input file" in err or "expected a name ending" in err
        assert src.read_bytes() == before


def test_bvh_gz_in_and_out(model, sample_dir, tmp_path):
    out = tmp_path / "o.bvh.gz"
    assert qtg("--clip", sample_dir / TURN, "--at", 40, "--out", out) == 0
    assert out.read_bytes()[:2] == b"\x1f\x8b"
    assert bvh.load(out).frames == 34 and bvh.load(tmp_path / "o.truth.bvh.gz").frames == 34


def test_root_under_a_moving_parent(model, sample_dir, tmp_path):
    # joint_Root turned and moved per frame, Hips compensating: same world motion.
    C = bvh.load(sample_dir / TURN)
    axis = np.array([0.2, 1.0, 0.1]) / np.linalg.norm([0.2, 1.0, 0.1])
    F = C.frames
    angle = 0.01 * np.arange(F)
    q = quat.from_angle_axis(angle, axis)
    t = np.array([30.0, 5.0, -20.0]) + np.arange(F)[:, None] * np.array([0.5, 0.0, 0.0])
    g_rot, g_pos = fk(C)
    moved = bvh.Motion(names=list(C.names), parents=C.parents, offsets=C.offsets, positions=C.positions.copy(),
                       rotations=C.rotations.copy(), frame_time=C.frame_time, channels=C.channels, end_sites=C.end_sites)
    moved.rotations[:, 0], moved.positions[:, 0] = q, t
    moved.rotations[:, 1] = quat.inv_mul(q, g_rot[:, 1])
    moved.positions[:, 1] = quat.rotate(quat.inv(q), g_pos[:, 1] - t)
    assert np.allclose(fk(moved)[1][:, 1:], g_pos[:, 1:], atol=1e-6)
    bvh.save(tmp_path / "moved.bvh", moved)
    assert qtg("--clip", sample_dir / TURN, "--at", 40, "--out", tmp_path / "plain.bvh") == 0
    assert qtg("--clip", tmp_path / "moved.bvh", "--at", 40, "--out", tmp_path / "moved-out.bvh") == 0
    plain, out = bvh.load(tmp_path / "plain.bvh"), bvh.load(tmp_path / "moved-out.bvh")
    assert np.allclose(fk(out)[1][:, 1:], fk(plain)[1][:, 1:], atol=1e-3)
    # joint_Root (not a model joint): source values in the context frames and, in between,
    # slerp/lerp from frame 40 to frame 71, which for this linear motion is the source itself.
    assert np.allclose(quat.abs(out.rotations[:, 0]), quat.abs(q[39:73]), atol=1e-6)
    assert np.allclose(out.positions[:, 0], t[39:73], atol=1e-5)


def test_a_60_fps_clip_is_resampled(model, sample_dir, tmp_path, capsys):
    C = bvh.load(sample_dir / TURN)
    F, J = C.positions.shape[:2]
    pos, rot = rig.resample(C.positions.reshape(F, -1), quat.unroll(C.rotations, axis=0), 30.0, 60.0)
    fast = bvh.Motion(names=list(C.names), parents=C.parents, offsets=C.offsets, positions=pos.reshape(-1, J, 3),
                      rotations=rot, frame_time=1 / 60, channels=C.channels, end_sites=C.end_sites)
    bvh.save(tmp_path / "fast.bvh", fast)
    # File frame 80 at 60 fps is frame 40 at 30 fps.
    assert qtg("--clip", tmp_path / "fast.bvh", "--at", 80, "--out", tmp_path / "o.bvh") == 0
    # Messages give the file's frame numbers: past 78, 80; target 80 + 2 * 31 = 142, 144.
    printed = capsys.readouterr().out
    assert "frames 78, 80 (a 60 fps file, resampled to 30 fps)" in printed
    assert "frames 142, 144 (a 60 fps file" in printed and "ground truth, " in printed and "frames 78-144" in printed
    assert "39-40" not in printed
    truth = bvh.load(tmp_path / "o.truth.bvh")
    assert abs(truth.frame_time - 1 / 30) < 1e-9
    assert np.allclose(fk(truth)[1], fk(C)[1][39:73], atol=1e-3)


def test_png_and_gif(model, sample_dir, tmp_path):
    from PIL import Image

    png, gif = tmp_path / "t.png", tmp_path / "t.gif"
    assert qtg("--clip", sample_dir / TURN, "--at", 40, "--out", tmp_path / "t.bvh", "--png", png, "--gif", gif) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(png) as im:
        assert im.format == "PNG" and im.size[0] >= 600 and im.size[1] >= 400
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == 34 and im.is_animated


@pytest.mark.parametrize("args, message", [
    (["--clip", "{TURN}", "--out", "{tmp}/o.bvh"], "--clip needs --at"),
    (["--from", "{TURN}", "--out", "{tmp}/o.bvh"], "give --from"),
    (["--clip", "{TURN}", "--at", "5000", "--out", "{tmp}/o.bvh"], "out of range"),
    (["--clip", "{TURN}", "--at", "0", "--out", "{tmp}/o.bvh"], "needs a frame in 1..67"),
    (["--from", "{TURN}:0", "--to", "{RUN}", "--out", "{tmp}/o.bvh"], "out of range"),
    (["--from", "{TURN}", "--to", "{RUN}:67", "--out", "{tmp}/o.bvh"], "needs a frame in 0..66"),
    (["--from", "{TURN}", "--to", "{RUN}", "--out", "{tmp}/o.txt"], "expected a name ending in"),
    (["--from", "{TURN}:x", "--to", "{RUN}", "--out", "{tmp}/o.bvh"], "FRAME must be an integer"),
    (["--from", "{tmp}/none.bvh", "--to", "{RUN}", "--out", "{tmp}/o.bvh"], "no such file"),
])
def test_argument_errors(model, sample_dir, tmp_path, capsys, args, message):
    fill = dict(TURN=str(sample_dir / TURN), RUN=str(sample_dir / RUN), tmp=str(tmp_path))
    assert qtg(*[a.format(**fill) for a in args]) == 2
    assert message in capsys.readouterr().err


def test_negative_frames_count_from_the_end(model, sample_dir, tmp_path, capsys):
    # Default --from frame: A's last (frame 99 of 100); --to default: frame 0.
    assert qtg("--from", sample_dir / TURN, "--to", sample_dir / RUN, "--out", tmp_path / "o.bvh") == 0
    printed = capsys.readouterr().out
    assert "frames 98-99" in printed and "frames 0-1" in printed


def test_generate_and_demo_do_not_import_torch_or_matplotlib():
    code = ("import sys; from qtg_export import cli, generate, demo, plot; cli.build_parser(); "
            "bad = [m for m in ('torch', 'matplotlib', 'onnx', 'onnxruntime') if m in sys.modules]; "
            "sys.exit(f'imported {bad}' if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr + r.stdout


def _archive_clips(source, exclude, kinds, folder):
    """Paths of one clip of each kind (``'_walk_'``, ...) of the dataset outside ``exclude``:
    from the extracted folder, or read from the archive (streamed, no full listing) into ``folder``."""
    if os.path.isdir(source):
        return [os.path.join(source, sorted(p for p in os.listdir(source) if k in p and p not in exclude)[0]) for k in kinds]
    import tarfile

    found = {}
    with tarfile.open(source) as tar:
        for m in tar:
            base = os.path.basename(m.name)
            kind = next((k for k in kinds if k in base and k not in found), None)
            if m.isfile() and base.endswith(".bvh") and kind and base not in exclude:
                path = os.path.join(folder, base)
                with open(path, "wb") as f:
                    f.write(tar.extractfile(m).read())
                found[kind] = path
                if len(found) == len(kinds):
                    break
    return [found[k] for k in kinds]


def test_a_clip_of_the_archive_outside_the_sample(model, archive_source, sample_clips, tmp_path):
    sample = {p.name.replace(".gz", "") for p in sample_clips}
    walk, run = _archive_clips(archive_source, sample, ("_walk_", "_run_"), tmp_path)
    assert qtg("--from", f"{walk}:50", "--to", f"{run}:10", "--out", tmp_path / "a.bvh") == 0
    assert qtg("--clip", walk, "--at", 50, "--out", tmp_path / "b.bvh") == 0
    assert bvh.load(tmp_path / "a.bvh").frames == bvh.load(tmp_path / "b.truth.bvh").frames == 34
    assert np.allclose(fk(bvh.load(tmp_path / "b.truth.bvh"))[1], fk(bvh.load(walk))[1][49:83], atol=1e-3)


def test_target_clip_with_another_skeleton(model, sample_dir, tmp_path):
    # B has an extra joint (a finger) the model does not use: the output is on A's skeleton,
    # its target frames have B's model joints.
    B = bvh.load(sample_dir / RUN)
    hand = B.names.index("Hand_L")
    F = B.frames
    extra = bvh.Motion(names=B.names + ["Finger_L"], parents=np.append(B.parents, hand),
                       offsets=np.vstack([B.offsets, [5.0, 0.0, 0.0]]),
                       positions=np.concatenate([B.positions, np.tile([5.0, 0.0, 0.0], (F, 1, 1))], 1),
                       rotations=np.concatenate([B.rotations, np.tile([1.0, 0.0, 0.0, 0.0], (F, 1, 1))], 1),
                       frame_time=B.frame_time, channels=B.channels + [["Zrotation", "Xrotation", "Yrotation"]])
    bvh.save(tmp_path / "b.bvh", extra)
    assert bvh.load(tmp_path / "b.bvh").names != B.names  # written depth first: another joint order
    out = tmp_path / "o.bvh"
    assert qtg("--from", f"{sample_dir / WALK}:60", "--to", f"{tmp_path / 'b.bvh'}:20", "--place", "keep", "--out", out) == 0
    A, O = bvh.load(sample_dir / WALK), bvh.load(out)
    assert O.names == A.names
    assert np.allclose(fk(O)[1][32:, 1:], fk(B)[1][20:22, 1:], atol=1e-3)
