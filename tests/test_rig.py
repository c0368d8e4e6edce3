"""qtg_runtime.rig and ``qtg generate`` on rigs that are not ours, built here.

- a CMU-like rig: 31 joints, Y-up, bones along Y, in metres, at 120 fps, two clips
  whose bone lengths differ, static joints inside chains (LowerBack, LHipJoint) and at
  the leaves (fingers);
- our skeleton under prefixed names ("Beta:Hips", ...), in metres, at 120 fps: the shipped
  model drives it through a joint map;
- our skeleton with a static joint in a chain (Neck -> Neck1 -> Head), and with its
  bones turned to point along Y: both refused by the shipped model.

Expected values come from the source clips by forward kinematics and from
:mod:`qtg_runtime.baselines` called by hand, not from the code under test.
"""

import dataclasses
import json
import os

import numpy as np
import pytest

import qtg_runtime
from qtg_export import cli
from qtg_runtime import baselines, bvh, quat, rig, skeleton

TURN = "dataset-2_walk-turn-right_normal_001.bvh.gz"
RUN = "dataset-2_run_normal_001.bvh.gz"
X, Y, Z = np.eye(3)

# name, parent, offset direction (unit), length (m); the CMU skeleton's 31 joints.
CMU = [
    ("Hips", None, Y, 0.0),
    ("LHipJoint", "Hips", np.array([0.6, -0.8, 0.0]), 0.12),
    ("LeftUpLeg", "LHipJoint", -Y, 0.42), ("LeftLeg", "LeftUpLeg", -Y, 0.41),
    ("LeftFoot", "LeftLeg", -Y, 0.05), ("LeftToeBase", "LeftFoot", Z, 0.12),
    ("RHipJoint", "Hips", np.array([-0.6, -0.8, 0.0]), 0.12),
    ("RightUpLeg", "RHipJoint", -Y, 0.42), ("RightLeg", "RightUpLeg", -Y, 0.41),
    ("RightFoot", "RightLeg", -Y, 0.05), ("RightToeBase", "RightFoot", Z, 0.12),
    ("LowerBack", "Hips", Y, 0.02), ("Spine", "LowerBack", Y, 0.2), ("Spine1", "Spine", Y, 0.2),
    ("Neck", "Spine1", Y, 0.2), ("Neck1", "Neck", Y, 0.08), ("Head", "Neck1", Y, 0.08),
    ("LeftShoulder", "Spine1", X, 0.15), ("LeftArm", "LeftShoulder", X, 0.15),
    ("LeftForeArm", "LeftArm", X, 0.28), ("LeftHand", "LeftForeArm", X, 0.22),
    ("LeftFingerBase", "LeftHand", X, 0.03), ("LeftHandIndex1", "LeftFingerBase", X, 0.03),
    ("LThumb", "LeftHand", Z, 0.03),
    ("RightShoulder", "Spine1", -X, 0.15), ("RightArm", "RightShoulder", -X, 0.15),
    ("RightForeArm", "RightArm", -X, 0.28), ("RightHand", "RightForeArm", -X, 0.22),
    ("RightFingerBase", "RightHand", -X, 0.03), ("RightHandIndex1", "RightFingerBase", -X, 0.03),
    ("RThumb", "RightHand", Z, 0.03),
]
CMU_STATIC = {"LHipJoint", "RHipJoint", "LowerBack", "LeftFingerBase", "LeftHandIndex1", "LThumb",
              "RightFingerBase", "RightHandIndex1", "RThumb"}


def cmu_clip(bone_scale=1.0, frames=480, fps=120.0, phase=0.0):
    """A walk-like clip of the CMU rig: metres, 120 fps, bones ``bone_scale`` times the table's."""
    names = [n for n, *_ in CMU]
    parents = np.array([-1] + [names.index(p) for _, p, _, _ in CMU[1:]])
    offsets = np.array([d * length * bone_scale for _, _, d, length in CMU])
    offsets[0] = [0.0, 0.95 * bone_scale, 0.0]
    t = np.arange(frames) / fps
    J = len(names)
    axes = np.array([[1.0, 0.2 * np.sin(j), 0.1] for j in range(J)])
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angle = 0.4 * np.sin(2 * np.pi * 1.1 * t[:, None] + 0.7 * np.arange(J) + phase)
    static = np.array([n in CMU_STATIC for n in names])
    angle = np.where(static, 0.15, angle)  # static joints: a constant, non-identity rotation
    rot = quat.from_angle_axis(angle, axes)
    rot[:, 0] = quat.mul(quat.from_angle_axis(0.3 * t, Y), rot[:, 0])  # the root turns slowly
    pos = np.repeat(offsets[None], frames, 0)
    pos[:, 0] = np.stack([0.3 * t, offsets[0, 1] + 0.02 * np.sin(4 * t), 1.2 * t], -1)
    channels = [["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]] + \
               [["Zrotation", "Xrotation", "Yrotation"]] * (J - 1)
    return bvh.Motion(names=names, parents=parents, offsets=offsets, positions=pos, rotations=rot,
                      frame_time=1.0 / fps, channels=channels, end_sites=[(names.index("Head"), 0.1 * Y)])


class StandIn:
    """A model of the CMU rig's default joints for :func:`rig.transition_between`: the
    attributes a Model has, and the interpolation blend as its generator."""

    def __init__(self, clip, T=10):
        self.joint_names = tuple(rig.default_joints(clip))
        idx, self.parents, offsets = rig.model_skeleton(clip, list(self.joint_names))
        self.offsets = offsets * 100.0  # cm, as the model's units
        self.fps, self.transition_length, self.num_joints = 30.0, T, len(idx)

    def generate_transition(self, pr, pq, tr, tq, length=None):
        return baselines.interpolation(pr, pq, tr, tq, length=length or self.transition_length)


def fk(motion):
    return skeleton.forward_kinematics(motion.rotations, motion.positions, motion.parents)


def qtg(*argv):
    return cli.main(["generate", *map(str, argv)])


@pytest.fixture(scope="module")
def model():
    return qtg_runtime.load_model()


@pytest.fixture(scope="module")
def ours(sample_dir):
    return bvh.load(sample_dir / TURN)


def at_120_in_metres(motion, prefix=""):
    """``motion`` (30 fps, cm) resampled to 120 fps, in metres, its joints named ``prefix + name``:
    every 4th frame is a frame of ``motion`` exactly."""
    pos, rot = rig.resample(motion.positions, quat.unroll(motion.rotations, axis=0), 30.0, 120.0)
    return bvh.Motion(names=[prefix + n for n in motion.names], parents=motion.parents, offsets=motion.offsets / 100,
                      positions=pos / 100, rotations=quat.normalize(rot), frame_time=1 / 120.0,
                      channels=motion.channels, end_sites=[(p, o / 100) for p, o in motion.end_sites])


def with_neck1(motion):
    """``motion`` with a static joint Neck1 between Neck and Head (Head's offset split in two)."""
    k = motion.names.index("Head")
    neck = motion.names.index("Neck")
    names = motion.names[:k] + ["Neck1"] + motion.names[k:]
    parents = np.array([p + (p >= k) if p >= 0 else -1 for p in motion.parents])
    parents = np.insert(parents, k, neck)
    parents[k + 1] = k
    half = motion.offsets[k] / 2
    offsets = np.insert(motion.offsets, k, half, axis=0)
    offsets[k + 1] = half
    F = motion.frames
    pos = np.insert(motion.positions, k, half, axis=1)
    pos[:, k + 1] = half
    rot = np.insert(motion.rotations, k, [1.0, 0.0, 0.0, 0.0], axis=1)
    channels = motion.channels[:k] + [["Zrotation", "Xrotation", "Yrotation"]] + motion.channels[k:]
    sites = [(p + (p >= k), o) for p, o in motion.end_sites]
    assert pos.shape == (F, len(names), 3)
    return bvh.Motion(names=names, parents=parents, offsets=offsets, positions=pos, rotations=rot,
                      frame_time=motion.frame_time, channels=channels, end_sites=sites)


# ----------------------------------------------------------------------------- default joints


def test_default_joints_of_the_cmu_rig_connect_through_static_joints():
    clip = cmu_clip()
    moving = rig.moving_joints(clip)
    assert set(moving) == {n for n, *_ in CMU} - CMU_STATIC
    joints = rig.default_joints(clip)
    # The static joints inside chains join the moving ones; the static fingers (leaves) do not.
    assert joints == [n for n, *_ in CMU if n not in CMU_STATIC or n in ("LHipJoint", "RHipJoint", "LowerBack")]
    idx, parents, _ = rig.model_skeleton(clip, joints)
    assert idx[0] == 0 and parents[joints.index("Spine")] == joints.index("LowerBack")


def test_default_joints_of_our_rig_are_the_shipped_models(ours, model):
    assert rig.default_joints(ours) == list(model.joint_names)  # joint_Root (static, above Hips) left out


def test_a_choice_without_a_joint_between_names_it_and_joints(ours):
    beta = with_neck1(ours)
    beta.names = ["Beta:" + n for n in beta.names]
    assert "Beta:Neck1" in rig.default_joints(beta)
    chosen = [n for n in rig.default_joints(beta) if n != "Beta:Neck1"]
    with pytest.raises(ValueError) as e:
        rig.model_skeleton(beta, chosen)
    assert "'Beta:Head': its parent 'Beta:Neck1' is not a model joint" in str(e.value)
    assert "add 'Beta:Neck1' to --joints" in str(e.value)


def test_a_clip_where_nothing_moves_asks_for_joints(ours):
    still = bvh.Motion(names=list(ours.names), parents=ours.parents, offsets=ours.offsets,
                       positions=ours.positions[:5], rotations=np.repeat(ours.rotations[:1], 5, 0),
                       frame_time=ours.frame_time)
    with pytest.raises(ValueError, match="no joint's rotation changes.*--joints"):
        rig.default_joints(still)


# ----------------------------------------------------------------------------- transition_between


def test_transition_between_on_the_cmu_rig_in_metres_at_120_fps(tmp_path):
    # Two clips of the rig whose bones differ by 8%; the stand-in model works in cm at 30 fps.
    a, b = cmu_clip(1.0), cmu_clip(1.08, phase=1.0)
    m = StandIn(a)
    out = rig.transition_between(a, 400, b, 40, model=m, place="keep", method="interpolation", scale=100.0)
    T = m.transition_length
    assert out.frames == 2 + T + 2 and abs(out.frame_time - 1 / 30) < 1e-12
    assert out.names == a.names and np.allclose(out.offsets, a.offsets)  # A's skeleton, metres
    bvh.save(tmp_path / "o.bvh", out)
    o = bvh.load(tmp_path / "o.bvh")
    (a_rot, a_pos), (b_rot, b_pos), (o_rot, o_pos) = fk(a), fk(b), fk(o)
    # Past: A's file frames 396 and 400 (120 fps -> every 4th), exactly.
    assert np.allclose(o_pos[:2], a_pos[[396, 400]], atol=1e-5)
    # Target: B's rotations at file frames 40, 44 on A's bones; the root where B's is (keep).
    idx = [a.names.index(n) for n in m.joint_names]
    assert np.allclose(np.abs(quat.dot(o.rotations[-2:, idx[1:]], b.rotations[[40, 44]][:, idx[1:]])), 1.0, atol=1e-6)
    assert np.allclose(o_pos[-2:, 0], b_pos[[40, 44], 0], atol=1e-5)
    assert np.allclose(o.offsets, a.offsets) and not np.allclose(a.offsets[1:], b.offsets[1:])
    # Generated: the interpolation of the model's view, in cm, back in metres.
    pr, pq = a_pos[[396, 400], 0] * 100, a.rotations[[396, 400]][:, idx].copy()
    pq[:, 0] = a_rot[[396, 400], 0]
    tr, tq = b_pos[[40, 44], 0] * 100, b.rotations[[40, 44]][:, idx].copy()
    tq[:, 0] = b_rot[[40, 44], 0]
    root, rot = baselines.interpolation(pr, pq, tr, tq, length=T)
    assert np.allclose(o_pos[2:-2, 0], root / 100, atol=1e-5)
    assert np.allclose(np.abs(quat.dot(o_rot[2:-2, 0], rot[:, 0])), 1.0, atol=1e-6)
    # The static finger (not a model joint) is held, the static chain joint too.
    assert np.allclose(quat.abs(o.rotations[:, a.names.index("LThumb")]), quat.abs(a.rotations[0, a.names.index("LThumb")]))


def test_transition_between_length(tmp_path):
    a = cmu_clip()
    m = StandIn(a)
    out = rig.transition_between(a, 100, a, 300, model=m, method="interpolation", length=7, scale=100)
    assert out.frames == 2 + 7 + 2
    out = rig.transition_between(a, 100, a, 300, model=m, method="qtg", length=5, scale=100)
    assert out.frames == 2 + 5 + 2
    with pytest.raises(ValueError, match="length: expected a whole number"):
        rig.transition_between(a, 100, a, 300, model=m, length=0, scale=100)


def test_the_shipped_model_refuses_the_cmu_rig_naming_the_joint_map():
    a = cmu_clip()
    with pytest.raises(ValueError) as e:
        qtg_runtime.transition_between(a, 100, a, 300)
    assert "clip_a: the skeleton lacks" in str(e.value) and "--joint-map" in str(e.value)
    # Mapped onto our names, the structure still differs: LowerBack sits between Hips and Spine.
    names = {"Hips": "Hips", "Spine": "Spine", "Spine1": "Chest", "Neck": "Neck", "Head": "Head",
             "LeftShoulder": "Shoulder_L", "LeftArm": "UpperArm_L", "LeftForeArm": "LowerArm_L", "LeftHand": "Hand_L",
             "RightShoulder": "Shoulder_R", "RightArm": "UpperArm_R", "RightForeArm": "LowerArm_R", "RightHand": "Hand_R",
             "LeftUpLeg": "UpperLeg_L", "LeftLeg": "LowerLeg_L", "LeftFoot": "Foot_L", "LeftToeBase": "Toes_L",
             "RightUpLeg": "UpperLeg_R", "RightLeg": "LowerLeg_R", "RightFoot": "Foot_R", "RightToeBase": "Toes_R"}
    with pytest.raises(ValueError) as e:
        qtg_runtime.transition_between(a, 100, a, 300, joint_map=names, scale=100)
    msg = str(e.value)
    assert "clip_a: joint 'Spine': its parent in the file is 'LowerBack', the model's is 'Hips'" in msg
    assert "out of scope" in msg


def test_prefixed_rig_in_metres_at_120_fps_through_a_joint_map(ours, model, sample_dir, tmp_path):
    beta = at_120_in_metres(ours, "Beta:")
    joint_map = {"Beta:" + n: n for n in ours.names}
    T = model.transition_length
    out = qtg_runtime.transition_between(beta, 160, beta, 160 + 4 * (T + 1), joint_map=joint_map, scale=100.0,
                                         place="keep")
    ref = qtg_runtime.transition_between(ours, 40, ours, 40 + T + 1, place="keep")
    assert out.names == beta.names and np.allclose(out.offsets, beta.offsets)
    assert np.allclose(fk(out)[1] * 100, fk(ref)[1], atol=1e-3)
    # Without the map: the missing joints are named and the map suggested.
    with pytest.raises(ValueError, match="lacks 21 of the model's 21 joints.*--joint-map"):
        qtg_runtime.transition_between(beta, 160, beta, 300)
    # Written and read back: past and target frames are the source's.
    path = tmp_path / "beta.bvh"
    bvh.save(path, out)
    o = bvh.load(path)
    assert o.names == beta.names
    b_pos = fk(beta)[1]
    assert np.allclose(fk(o)[1][:2], b_pos[[156, 160]], atol=1e-5)
    assert np.allclose(fk(o)[1][-2:], b_pos[[160 + 4 * 31, 160 + 4 * 32]], atol=1e-5)


def test_transition_between_takes_paths_and_matches_qtg_generate(model, sample_dir, tmp_path):
    a, b = sample_dir / TURN, sample_dir / RUN
    out = qtg_runtime.transition_between(a, 60, b, 20)
    assert qtg("--from", f"{a}:60", "--to", f"{b}:20", "--out", tmp_path / "o.bvh") == 0
    cli_out = bvh.load(tmp_path / "o.bvh")
    assert np.allclose(fk(out)[1], fk(cli_out)[1], atol=1e-3)
    A, B = bvh.load(a), bvh.load(b)
    bvh.save(tmp_path / "t.bvh", out)
    o = bvh.load(tmp_path / "t.bvh")
    assert np.allclose(o.rotations[:2], A.rotations[59:61], atol=1e-5) or \
        np.allclose(np.abs(quat.dot(o.rotations[:2], A.rotations[59:61])), 1.0, atol=1e-6)
    assert np.allclose(fk(o)[1][:2], fk(A)[1][59:61], atol=1e-3)
    # Target frames: B's pose (relative to its root) turned about the vertical by the placement.
    o_rel = fk(o)[1][-2:, 1:] - fk(o)[1][-2:, 1:2]
    b_rel = fk(B)[1][20:22, 1:] - fk(B)[1][20:22, 1:2]
    assert np.allclose(np.linalg.norm(o_rel, axis=-1), np.linalg.norm(b_rel, axis=-1), atol=1e-3)
    assert np.allclose(o_rel[..., 1], b_rel[..., 1], atol=1e-3)  # heights kept
    with pytest.raises(ValueError, match="clip_a .*: is a directory"):
        qtg_runtime.transition_between(tmp_path, 60, b, 20)
    with pytest.raises(ValueError, match="clip_b: frame_b frame 99 is out of range"):
        qtg_runtime.transition_between(a, 60, b, 99)


# ----------------------------------------------------------------------------- rest pose and structure


def test_a_rig_with_bones_along_y_is_refused(ours):
    along_y = bvh.Motion(names=list(ours.names), parents=ours.parents, offsets=ours.offsets.copy(),
                         positions=ours.positions.copy(), rotations=ours.rotations, frame_time=ours.frame_time,
                         channels=ours.channels)
    turn = quat.from_angle_axis(np.pi / 2, Z)  # +X -> +Y
    along_y.offsets[2:] = quat.rotate(turn, ours.offsets[2:])
    along_y.positions[:, 2:] = quat.rotate(turn, ours.positions[:, 2:])
    with pytest.raises(ValueError) as e:
        qtg_runtime.transition_between(along_y, 40, along_y, 71)
    msg = str(e.value)
    assert "joint 'Spine': its rest-pose bone points 90 degrees away from the model's" in msg
    assert "at most 20 allowed" in msg and "retargeting is out of scope" in msg
    # Bone lengths alone are fine.
    longer = bvh.Motion(names=list(ours.names), parents=ours.parents, offsets=ours.offsets * 1.2,
                        positions=ours.positions * 1.2, rotations=ours.rotations, frame_time=ours.frame_time,
                        channels=ours.channels)
    assert qtg_runtime.transition_between(longer, 40, longer, 71).frames == 34


def test_bone_angles():
    a = np.array([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 0], [1.0, 1.0, 0]])
    b = np.array([[3.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]])
    angles = rig.bone_angles(a, b)
    assert np.allclose(angles[[0, 1, 3]], [0.0, 90.0, 45.0]) and np.isnan(angles[2])


def test_joint_map_errors(ours, tmp_path):
    with pytest.raises(ValueError, match="clip: joints 'Neck' and 'Head' both become 'Head' through the joint map"):
        rig.mapped_names(ours.names, {"Neck": "Head"}, "clip")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"list.json: expected a JSON object"):
        rig.load_joint_map(tmp_path / "list.json")
    (tmp_path / "bad.json").write_text("{oops")
    with pytest.raises(ValueError, match=r"bad.json: not a JSON file"):
        rig.load_joint_map(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="names must be strings"):
        rig.check_joint_map({"Hips": 3})
    with pytest.raises(ValueError, match="its names not in the file: Typo"):
        rig.model_indices(ours, ["Hips", "Kopf"], "clip", {"Typo": "Kopf"})


def test_scale_motion_and_units(ours):
    m = rig.scale_motion(ours, 0.01)
    assert np.allclose(m.offsets, ours.offsets / 100) and np.allclose(m.positions, ours.positions / 100)
    assert np.allclose(m.end_sites[0][1], np.asarray(ours.end_sites[0][1]) / 100)
    assert rig.scale_motion(ours, 1.0) is ours and rig.UNITS["m"] == 100.0 and rig.UNITS["inch"] == 2.54
    with pytest.raises(ValueError, match="scale: expected a finite factor > 0"):
        rig.scale_motion(ours, 0.0)


def test_resample_refuses_a_runaway_frame_time():
    with pytest.raises(ValueError, match="would make .* frames .*Frame Time"):
        rig.resample(np.zeros((10, 3)), quat.identity((10, 2)), 1e-6, 30.0)


# ----------------------------------------------------------------------------- qtg generate


@pytest.fixture()
def beta_files(ours, tmp_path):
    path = tmp_path / "beta.bvh"
    bvh.save(path, at_120_in_metres(ours, "Beta:"))
    jmap = tmp_path / "map.json"
    jmap.write_text(json.dumps({"Beta:" + n: n for n in ours.names}))
    return path, jmap


def test_qtg_generate_on_the_prefixed_rig(model, ours, sample_dir, beta_files, tmp_path, capsys):
    path, jmap = beta_files
    out = tmp_path / "o.bvh"
    assert qtg("--clip", path, "--at", 160, "--units", "m", "--joint-map", jmap, "--out", out) == 0
    printed = capsys.readouterr().out
    # Frames in the file's numbers: past 156, 160; target 160 + 4 * 31 = 284, 288; the truth 156-288.
    assert "frames 156, 160 (a 120 fps file, resampled to 30 fps)" in printed
    assert "frames 284, 288" in printed and "frames 156-288" in printed
    assert qtg("--clip", sample_dir / TURN, "--at", 40, "--out", tmp_path / "ref.bvh") == 0
    ref_printed = capsys.readouterr().out
    o, ref = bvh.load(out), bvh.load(tmp_path / "ref.bvh")
    assert o.names[1] == "Beta:Hips" and np.allclose(o.offsets, ours.offsets / 100, atol=1e-6)
    assert np.allclose(fk(o)[1] * 100, fk(ref)[1], atol=2e-3)
    # The errors are the same in cm: the unit is undone only on the way out.
    pick = lambda text: dict(l.split()[:2] for l in text.splitlines() if l.strip().endswith(" cm") and l.startswith("  "))  # noqa: E731,E741
    assert pick(printed) == pick(ref_printed)
    # --scale 100 is --units m.
    assert qtg("--clip", path, "--at", 160, "--scale", 100, "--joint-map", jmap, "--out", tmp_path / "s.bvh") == 0
    assert np.allclose(fk(bvh.load(tmp_path / "s.bvh"))[1], fk(o)[1], atol=1e-6)


def test_qtg_generate_length(model, sample_dir, tmp_path):
    for method in ("interpolation", "qtg"):
        out = tmp_path / f"{method}.bvh"
        assert qtg("--clip", sample_dir / TURN, "--at", 40, "--length", 10, "--method", method, "--out", out) == 0
        truth = bvh.load(tmp_path / f"{method}.truth.bvh")
        assert bvh.load(out).frames == truth.frames == 14
        assert np.allclose(fk(truth)[1], fk(bvh.load(sample_dir / TURN))[1][39:53], atol=1e-3)


@pytest.mark.parametrize("case, message", [
    ("no map", "lacks 21 of the model's 21 joints"),
    ("neck1", "joint 'Head': its parent in the file is 'Neck1', the model's is 'Neck'"),
    ("cmu", "--joint-map"),
])
def test_qtg_generate_refusals(model, ours, beta_files, tmp_path, capsys, case, message):
    path, _ = beta_files
    if case == "neck1":
        path = tmp_path / "neck1.bvh"
        bvh.save(path, with_neck1(ours))
    elif case == "cmu":
        path = tmp_path / "cmu.bvh"
        bvh.save(path, cmu_clip())
    assert qtg("--clip", path, "--at", 160, "--units", "m", "--out", tmp_path / "o.bvh") == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and str(path) in err
    assert not (tmp_path / "o.bvh").exists()


def test_qtg_generate_file_safety(model, sample_dir, beta_files, tmp_path, capsys, monkeypatch):
    clip = sample_dir / TURN
    # A file where a folder should be: nothing is written.
    (tmp_path / "afile").write_text("x")
    assert qtg("--clip", clip, "--at", 40, "--out", tmp_path / "o.bvh", "--png", tmp_path / "afile" / "x.png") == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert not (tmp_path / "o.bvh").exists() and not (tmp_path / "o.truth.bvh").exists()
    # Upper-case .BVH.GZ: gzipped, and the truth beside it too.
    assert qtg("--clip", clip, "--at", 40, "--out", tmp_path / "U.BVH.GZ") == 0
    capsys.readouterr()
    assert (tmp_path / "U.BVH.GZ").read_bytes()[:2] == b"\x1f\x8b"
    assert (tmp_path / "U.truth.BVH.GZ").read_bytes()[:2] == b"\x1f\x8b"
    # A folder given as input.
    assert qtg("--from", tmp_path, "--to", clip, "--out", tmp_path / "d.bvh") == 2
    err = capsys.readouterr().err
    assert "is a directory" in err and "no such file" not in err
    # The joint map is an input: never overwritten.
    path, jmap = beta_files
    jbvh = tmp_path / "map.bvh"
    jbvh.write_text(jmap.read_text())
    assert qtg("--clip", path, "--at", 160, "--joint-map", jbvh, "--out", jbvh, "--force") == 2
    assert "is an input file" in capsys.readouterr().err and json.loads(jbvh.read_text())
    # A failed write names the output, not the temporary file.
    def full(path, data):
        raise OSError(28, "No space left on device", str(tmp_path / ".tmp-abc123o.bvh"))
    monkeypatch.setattr(bvh, "atomic_write_bytes", full)
    assert qtg("--clip", clip, "--at", 40, "--out", tmp_path / "full.bvh") == 2
    err = capsys.readouterr().err
    assert "--out" in err and "full.bvh: cannot write it (No space left on device)" in err and ".tmp-" not in err


def test_align_signs_picks_the_sign_nearest_the_reference():
    q = quat.normalize(np.array([[0.9, 0.1, 0.0, 0.4], [-0.9, -0.1, 0.0, -0.4]]))
    ref = np.array([-1.0, 0.0, 0.0, 0.0])
    out = quat.align_signs(q, ref)
    assert np.array_equal(out, np.stack([-q[0], q[1]]))  # the first flipped, the second kept


# ----------------------------------------------------------------------------- bad arguments


@pytest.mark.parametrize("frame", ["3", None, np.nan, np.inf, 1.5, 2.0, True, np.bool_(True), [40]])
def test_transition_between_refuses_frames_that_are_no_whole_numbers(frame):
    """Findings 11 and 15: frame_a='3' or None raised TypeError, nan and inf ValueError and
    OverflowError from int(), 1.5 and True were rounded silently."""
    a = cmu_clip()
    m = StandIn(a)
    with pytest.raises(ValueError, match=r"^clip_a: frame_a: expected a whole frame number"):
        rig.transition_between(a, frame, a, 300, model=m, method="interpolation", scale=100)
    with pytest.raises(ValueError, match=r"^clip_b: frame_b: expected a whole frame number"):
        rig.transition_between(a, 100, a, frame, model=m, method="interpolation", scale=100)
    assert rig.transition_between(a, np.int64(100), a, np.int32(-20), model=m, method="interpolation",
                                  scale=100).frames == 2 + 10 + 2


@pytest.mark.parametrize("frame_time", [0, 0.0, -0.03, 1e-9, 1e6, np.nan, np.inf, "0.03", None, True])
def test_transition_between_refuses_a_motion_of_a_bad_frame_time(frame_time):
    """Finding 11: frame_time=0 raised ZeroDivisionError, -0.03 said 'the clip has 2 frames'
    (it has 480), 1e-9 asked for a frame in 33333334..0."""
    a = cmu_clip()
    bad = dataclasses.replace(a, frame_time=frame_time)
    m = StandIn(a)
    with pytest.raises(ValueError, match=r"^clip_a frame_time: expected seconds per frame from 0\.0001 to 10"):
        rig.transition_between(bad, 100, a, 300, model=m, method="interpolation", scale=100)
    with pytest.raises(ValueError, match=r"^clip_b frame_time: expected seconds per frame"):
        rig.transition_between(a, 100, bad, 300, model=m, method="interpolation", scale=100)
    with pytest.raises(ValueError, match=r"^frame_time: expected seconds per frame"):
        rig.nominal_fps(frame_time)


@pytest.mark.parametrize("field, index, message", [
    ("rotations", (40, 3, 1), r"^clip_b: frame 40 has a rotation of joint '{joint}' that is not finite"),
    ("positions", (7, 0, 2), r"^clip_b: frame 7 has a position of joint '{joint}' that is not finite"),
])
def test_transition_between_names_the_frame_and_joint_of_a_value_that_is_not_finite(field, index, message):
    """Finding 25: a NaN in a Motion was named by an index of the model's context array
    ('past_rot: NaN or inf at index (1, 2, 0)'), not by its clip, frame and joint; it is
    refused whether or not the frame is one the transition uses."""
    a = cmu_clip()
    values = getattr(a, field).copy()
    values[index] = np.nan
    bad = dataclasses.replace(a, **{field: values})
    m = StandIn(a)
    with pytest.raises(ValueError, match=message.format(joint=a.names[index[1]])):
        rig.transition_between(a, 100, bad, 300, model=m, method="interpolation", scale=100)
    values[index] = np.inf
    with pytest.raises(ValueError, match=r"^clip_a: frame .* that is not finite \(NaN or inf\)$"):
        rig.transition_between(bad, 100, a, 300, model=m, method="interpolation", scale=100)


@pytest.mark.parametrize("frames", [0, 1])
def test_transition_between_says_a_clip_is_too_short(frames):
    """Finding 22: a 0- or 1-frame clip was told to pick a frame in 1..-1, 1..0 or 0..-1."""
    a = cmu_clip(fps=30.0)
    short = dataclasses.replace(a, positions=a.positions[:frames], rotations=a.rotations[:frames])
    m = StandIn(a)
    for args, where in (((short, 0, a, 30), "clip_a"), ((a, 30, short, 0), "clip_b")):
        with pytest.raises(ValueError, match=rf"^{where}: the clip is too short for frame_(a|b): it needs 2 frames, "
                                             rf"the clip has {frames}$"):
            rig.transition_between(*args, model=m, method="interpolation", scale=100)


def test_frame_at_says_the_clip_is_too_short_for_the_window(model, sample_dir, tmp_path, capsys):
    """Finding 22: `qtg generate --clip S --at 40 --length 10000` said 'needs a frame in
    1..-9773'."""
    frames = bvh.load(sample_dir / TURN).frames
    assert qtg("--clip", sample_dir / TURN, "--at", 40, "--length", 10_000, "--out", tmp_path / "o.bvh") == 2
    err = capsys.readouterr().err
    assert f"the clip is too short for --at: it needs 10004 frames, the clip has {frames}" in err, err
    assert "needs a frame in" not in err
    with pytest.raises(ValueError, match=r"^f\.bvh: the clip is too short for --at: it needs 13 frames at the model "
                                         r"rate, the clip has 10 \(37 in the file\)$"):
        rig.frame_at(4, 0.25, 10, 1, 11, "--at", "f.bvh")
    assert rig.frame_at(-12, 1.0, 13, 1, 11, "--at") == 1 and rig.frame_at(1, 1.0, 13, 1, 11, "--at") == 1


def test_transition_between_checks_its_other_arguments(model):
    """Finding 15: scale='abc', None or [1], length=[5], clip_a=5 or None, model='x.npz' raised
    TypeError or AttributeError from deep inside."""
    a = cmu_clip()
    m = StandIn(a)
    for scale in ("abc", None, [1], True, 0.0, -100.0, np.inf, np.nan):
        with pytest.raises(ValueError, match=r"^scale: expected a finite factor > 0, got "):
            rig.transition_between(a, 100, a, 300, model=m, method="interpolation", scale=scale)
    for length in ([5], "5", 5.0, 0, True):
        with pytest.raises(ValueError, match=r"^length: expected a whole number of frames >= 1"):
            rig.transition_between(a, 100, a, 300, model=m, method="interpolation", scale=100, length=length)
    for clip in (5, None, [a]):
        with pytest.raises(ValueError, match=r"^clip_a: expected a bvh\.Motion or the path of a \.bvh / \.bvh\.gz file"):
            rig.transition_between(clip, 100, a, 300, model=m, scale=100)
        with pytest.raises(ValueError, match=r"^clip_b: expected a bvh\.Motion"):
            rig.transition_between(a, 100, clip, 300, model=m, scale=100)
    for bad in (5, "nothing.npz"):
        with pytest.raises((ValueError, FileNotFoundError), match=r"^model: expected a qtg_runtime\.Model|no such model file"):
            rig.transition_between(a, 100, a, 300, model=bad, scale=100)


def test_transition_between_takes_the_path_of_a_weight_file(model, ours):
    """Finding 15: model='x.npz' raised AttributeError ('str' object has no attribute 'fps');
    a weight file's path (str, bytes, os.PathLike) is loaded."""
    want = rig.transition_between(ours, 20, ours, 80, model=model)
    for path in (model.path, os.fsencode(model.path)):
        got = rig.transition_between(ours, 20, ours, 80, model=path)
        np.testing.assert_allclose(got.rotations, want.rotations, atol=1e-6)
