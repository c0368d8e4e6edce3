"""Planted feet: finding the legs, foot contacts, the two-bone IK and the clean-up."""

import inspect

import numpy as np
import pytest

import qtg_runtime
from qtg_runtime import bvh, feet, metrics, quat, skeleton, space

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, strategies as st  # noqa: E402

OURS = ['Hips', 'Spine', 'Chest', 'Neck', 'Head', 'Shoulder_L', 'UpperArm_L', 'LowerArm_L', 'Hand_L', 'Shoulder_R',
        'UpperArm_R', 'LowerArm_R', 'Hand_R', 'UpperLeg_L', 'LowerLeg_L', 'Foot_L', 'Toes_L', 'UpperLeg_R',
        'LowerLeg_R', 'Foot_R', 'Toes_R']
OUR_PARENTS = [-1, 0, 1, 2, 3, 2, 5, 6, 7, 2, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19]


@pytest.fixture(scope="module")
def model():
    return qtg_runtime.load_model()


@pytest.fixture(scope="module")
def legs(model):
    return feet.find_feet(model.joint_names, model.parents)


# ----------------------------------------------------------------------------- find_feet


def test_find_feet_on_our_rig(model):
    assert list(model.joint_names) == OURS and model.parents.tolist() == OUR_PARENTS
    f = feet.find_feet(OURS, OUR_PARENTS)
    assert f == feet.Feet(feet.Leg(13, 14, 15, 16), feet.Leg(17, 18, 19, 20))
    assert f.foot_joints() == [OURS.index(n) for n in metrics.FEET]


def _chain(names_parents):
    names = [n for n, _ in names_parents]
    return names, [names.index(p) if p else -1 for _, p in names_parents]


MIXAMO = _chain([("mixamorig:Hips", None), ("mixamorig:Spine", "mixamorig:Hips"),
                 ("Beta:LeftUpLeg", "mixamorig:Hips"), ("mixamorig:LeftLeg", "Beta:LeftUpLeg"),
                 ("mixamorig:LeftFoot", "mixamorig:LeftLeg"), ("mixamorig:LeftToeBase", "mixamorig:LeftFoot"),
                 ("mixamorig:LeftToe_End", "mixamorig:LeftToeBase"),
                 ("Beta:RightUpLeg", "mixamorig:Hips"), ("mixamorig:RightLeg", "Beta:RightUpLeg"),
                 ("mixamorig:RightFoot", "mixamorig:RightLeg"), ("mixamorig:RightToeBase", "mixamorig:RightFoot")])
CMU = _chain([("Hips", None), ("LHipJoint", "Hips"), ("LeftUpLeg", "LHipJoint"), ("LeftLeg", "LeftUpLeg"),
              ("LeftFoot", "LeftLeg"), ("LeftToeBase", "LeftFoot"), ("RHipJoint", "Hips"),
              ("RightUpLeg", "RHipJoint"), ("RightLeg", "RightUpLeg"), ("RightFoot", "RightLeg"),
              ("RightToeBase", "RightFoot"), ("LowerBack", "Hips")])
LOWER = _chain([("pelvis", None), ("l_hip", "pelvis"), ("l_knee", "l_hip"), ("l_ankle", "l_knee"),
                ("r_hip", "pelvis"), ("r_knee", "r_hip"), ("r_ankle", "r_knee")])
BLENDER = _chain([("root", None), ("thigh.L", "root"), ("shin.L", "thigh.L"), ("foot.L", "shin.L"),
                  ("toe.L", "foot.L"), ("thigh.R", "root"), ("shin.R", "thigh.R"), ("foot.R", "shin.R"),
                  ("toe.R", "foot.R")])


@pytest.mark.parametrize("rig, want", [
    (MIXAMO, ("Beta:LeftUpLeg", "mixamorig:LeftLeg", "mixamorig:LeftFoot", "mixamorig:LeftToeBase",
              "Beta:RightUpLeg", "mixamorig:RightLeg", "mixamorig:RightFoot", "mixamorig:RightToeBase")),
    (CMU, ("LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase")),
    (LOWER, ("l_hip", "l_knee", "l_ankle", None, "r_hip", "r_knee", "r_ankle", None)),
    (BLENDER, ("thigh.L", "shin.L", "foot.L", "toe.L", "thigh.R", "shin.R", "foot.R", "toe.R")),
])
def test_find_feet_on_other_rigs(rig, want):
    names, parents = rig
    f = feet.find_feet(names, parents)
    got = tuple(names[j] if j >= 0 else None for leg in f for j in leg)
    assert got == want


def test_side_markings():
    for name in ("Foot_L", "LeftFoot", "l_ankle", "foot.L", "Bip01 L Foot", "LFoot", "mixamorig:LeftToeBase", "L_foot"):
        assert feet.side(name) == "left", name
    for name in ("Foot_R", "RightFoot", "r_ankle", "foot.R", "Bip01 R Foot", "RFoot", "R_Foot"):
        assert feet.side(name) == "right", name
    for name in ("Hips", "Spine", "LowerLeg", "Root"):
        assert feet.side(name) is None, name


def test_find_feet_none_without_feet():
    assert feet.find_feet(["Hips", "Spine", "Head"], [-1, 0, 1]) is None
    # One foot only, or a foot directly under the root (no knee and hip): no legs.
    assert feet.find_feet(["Hips", "UpLeg_L", "Knee_L", "Foot_L"], [-1, 0, 1, 2]) is None
    assert feet.find_feet(["Hips", "Foot_L", "Foot_R"], [-1, 0, 0]) is None


def test_find_feet_override():
    f = feet.find_feet(OURS, OUR_PARENTS, override={"left": "Foot_L", "right": ("UpperLeg_R", "LowerLeg_R", "Foot_R")})
    assert f == feet.Feet(feet.Leg(13, 14, 15, 16), feet.Leg(17, 18, 19, -1))
    with pytest.raises(ValueError, match="'Ankle_L'"):
        feet.find_feet(OURS, OUR_PARENTS, override=("Ankle_L", "Foot_R"))
    with pytest.raises(ValueError, match="'Foot_R' is not a child of 'LowerLeg_L'"):
        feet.find_feet(OURS, OUR_PARENTS, override=(("UpperLeg_L", "LowerLeg_L", "Foot_R"), "Foot_R"))
    with pytest.raises(ValueError, match="'Spine'.*knee and a hip"):
        feet.find_feet(OURS, OUR_PARENTS, override=("Spine", "Foot_R"))
    with pytest.raises(ValueError, match="missing right"):
        feet.find_feet(OURS, OUR_PARENTS, override={"left": "Foot_L"})


# ----------------------------------------------------------------------------- contacts


def test_foot_contacts_hand_case():
    # One joint resting at 4 cm: 3 frames still, 2 sliding fast, 2 still, 2 lifted.
    fast = feet.SPEED_CM + 1.0  # faster than the default threshold too
    x = np.array([0, 0, 0, 1, 2, 2, 2, 2, 2], float) * fast
    y = np.array([4, 4, 4, 4, 4, 4, 4, 20, 20], float)
    pos = np.stack([x, y, np.zeros(9)], axis=-1)[:, None, :]
    c = feet.foot_contacts(pos, floor=[4.0], height_cm=2.0, speed_cm=3.0)
    assert c[:, 0].tolist() == [True, True, True, False, True, True, True, False, False]
    # The default floor is the lowest height over the frames; batch dims and per-sequence floors.
    both = np.stack([pos, pos + [0, 50, 0]])
    np.testing.assert_array_equal(feet.foot_contacts(both), np.stack([c, c]))
    # Metrics: by height alone (default) or also by speed.
    by_height, v = metrics.foot_contacts(pos, [0], [4.0], 2.0)
    assert by_height[:, 0].tolist() == [True] * 6 + [False] * 2
    planted, _ = metrics.foot_contacts(pos, [0], [4.0], 2.0, speed=3.0)
    assert planted[:, 0].tolist() == [True, True, False, False, True, True, False, False]


def test_pin_offsets_hand_case():
    """A lone ankle low and sliding +1 cm/frame over frames 2..7 of 12, high elsewhere."""
    N = 12
    x = np.clip(np.arange(N) - 2.0, 0, 5)
    y = np.where((np.arange(N) >= 2) & (np.arange(N) <= 7), 12.0, 30.0)
    ankle = np.stack([x, y, np.zeros(N)], axis=-1)
    pos = np.stack([ankle, ankle + [15.0, 0, 0]], axis=-2)[:, None]  # (N, 1 leg, 2, 3)
    d = feet.pin_offsets(pos, floor=[[12.0, 4.0]], toes=[False], blend=3)
    assert d.shape == (N, 1, 3)
    np.testing.assert_allclose(d[:, 0, 1:], 0.0)
    want = [0, 1.25, 2.5, 1.5, 0.5, -0.5, -1.5, -2.5, -1.875, -1.25, -0.625, 0]
    np.testing.assert_allclose(d[:, 0, 0], want)
    # Pinned where the run starts: 0 at the start, the slide undone after.
    d = feet.pin_offsets(pos, floor=[[12.0, 4.0]], toes=[False], blend=3, pin="start")
    np.testing.assert_allclose(d[:, 0, 0], [0, 0, 0, -1, -2, -3, -4, -5, -3.75, -2.5, -1.25, 0])
    # A run reaching a fixed end is pinned where that frame has the foot.
    d = feet.pin_offsets(pos[:8], floor=[[12.0, 4.0]], toes=[False], blend=3)
    np.testing.assert_allclose(d[:, 0, 0], [0, 2.5, 5, 4, 3, 2, 1, 0])
    # Free ends: the run's mean, faded in over what frames there are.
    d = feet.pin_offsets(pos[:8], floor=[[12.0, 4.0]], toes=[False], blend=3, fixed_start=False, fixed_end=False)
    np.testing.assert_allclose(d[:, 0, 0], [2.5 / 3, 5 / 3, 2.5, 1.5, 0.5, -0.5, -1.5, -2.5])


# ----------------------------------------------------------------------------- two-bone IK


def _leg_skeleton():
    """root, hip, knee, ankle, toe: bones 40 and 42 cm down-ish, a 12 cm foot."""
    parents = [-1, 0, 1, 2, 3]
    offsets = np.array([[0, 0, 0], [8.0, -5.0, 0], [0, -40.0, 1.0], [0, -42.0, -1.0], [0, -5.0, 12.0]])
    return parents, offsets


def _solve(rot, root, target):
    """leg_ik on one pose ``rot (..., 5, 4)`` of :func:`_leg_skeleton`: the new pose."""
    parents, offsets = _leg_skeleton()
    local = np.broadcast_to(offsets, rot.shape[:-1] + (3,)).copy()
    local[..., 0, :] = root
    g_rot, g_pos = skeleton.forward_kinematics(rot, local, parents)
    globals_ = quat.to_matrix(g_rot[..., 1:3, :])
    new = feet.leg_ik(rot[..., 1:4, :], globals_, g_pos[..., 1, :], g_pos[..., 2, :], g_pos[..., 3, :], target)
    out = rot.copy()
    out[..., 1:4, :] = new
    return out, local, g_rot, g_pos


def _fk(rot, local):
    return skeleton.forward_kinematics(rot, local, _leg_skeleton()[0])


quaternions = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.2)


@given(st.lists(quaternions, min_size=5, max_size=5), st.lists(st.floats(-1, 1), min_size=3, max_size=3),
       st.floats(0.05, 0.95))
def test_ik_reaches_reachable_targets(qs, direction, reach):
    rot = quat.normalize(np.array(qs))
    d = np.array(direction)
    if np.linalg.norm(d) < 0.1:
        d = np.array([0.0, -1.0, 0.0])
    out, local, g_rot, g_pos = _solve(rot, np.array([1.0, 90.0, -3.0]), np.zeros(3))
    # A target at a reachable distance from the hip (bones of 40.01 and 42.01 cm).
    l1, l2 = np.linalg.norm(_leg_skeleton()[1][2]), np.linalg.norm(_leg_skeleton()[1][3])
    dist = abs(l1 - l2) + 0.01 + reach * (l1 + l2 - abs(l1 - l2) - 0.02)
    target = g_pos[1] + d / np.linalg.norm(d) * dist
    out, local, g_rot, g_pos = _solve(rot, np.array([1.0, 90.0, -3.0]), target)
    new_rot, new_pos = _fk(out, local)
    np.testing.assert_allclose(new_pos[3], target, atol=1e-5)
    # The hip stays, the foot keeps its global orientation (so the toe keeps its offset).
    np.testing.assert_allclose(new_pos[:2], g_pos[:2], atol=1e-9)
    assert abs(quat.dot(new_rot[3], g_rot[3])) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(new_pos[4] - new_pos[3], g_pos[4] - g_pos[3], atol=1e-6)
    bones = lambda p: np.linalg.norm(p[1:] - p[[0, 1, 2, 3]], axis=-1)  # noqa: E731
    np.testing.assert_allclose(bones(new_pos), bones(g_pos), atol=1e-6)
    assert np.all(np.abs(np.linalg.norm(out, axis=-1) - 1) < 1e-9)


def test_ik_degenerate_cases_are_finite():
    rot = quat.identity((5,))
    root = np.zeros(3)
    _, _, _, g_pos = _solve(rot, root, np.zeros(3))
    hip = g_pos[1]
    l1, l2 = 40.0125, 42.0119
    # Straight leg (knee in line: bend it to be straight first), targets: shorter, far away, at the hip.
    straight = rot.copy()
    for target, want in ((hip + [0, -60.0, 0], 60.0), (hip + [300.0, 0, 0], l1 + l2 - 1e-4),
                         (hip + [0, 1e-9, 0], abs(l1 - l2) + 1e-4), (g_pos[3], None)):
        out, local, _, g0 = _solve(straight, root, target)
        new_rot, new_pos = _fk(out, local)
        assert np.isfinite(out).all() and np.isfinite(new_pos).all()
        if want is not None:
            assert np.linalg.norm(new_pos[3] - hip) == pytest.approx(want, abs=1e-3)
    # An exactly straight leg: offsets in line.
    parents = [-1, 0, 1, 2]
    offsets = np.array([[0, 90.0, 0], [0, -40.0, 0], [0, -40.0, 0], [0, -10.0, 0]])
    rot = quat.identity((4,))
    g_rot, g_pos = skeleton.forward_kinematics(rot, offsets, parents)
    for target in (g_pos[2] + [0, 10.0, 0], g_pos[2] + [5.0, 0, 0], g_pos[2]):
        new = feet.leg_ik(rot[:3], quat.to_matrix(g_rot[:2]), g_pos[0], g_pos[1], g_pos[2], target)
        r2 = rot.copy()
        r2[:3] = new
        _, p2 = skeleton.forward_kinematics(r2, offsets, parents)
        assert np.isfinite(new).all()
        if target[1] > g_pos[2][1]:  # reachable: the knee bends forward (+z)
            np.testing.assert_allclose(p2[2], target, atol=1e-6)
            assert p2[1][2] > 1.0


def test_ik_unreachable_target_goes_as_near_as_it_can():
    rot = quat.normalize(np.array([[1, 0, 0, 0], [1, 0.1, 0, 0.1], [1, 0.3, 0, 0], [1, -0.2, 0, 0], [1, 0, 0, 0]]))
    _, _, _, g_pos = _solve(rot, np.zeros(3), np.zeros(3))
    target = g_pos[1] + np.array([100.0, -100.0, 0])
    out, local, _, _ = _solve(rot, np.zeros(3), target)
    _, p = _fk(out, local)
    u = (target - g_pos[1]) / np.linalg.norm(target - g_pos[1])
    np.testing.assert_allclose((p[3] - g_pos[1]) / np.linalg.norm(p[3] - g_pos[1]), u, atol=1e-6)
    assert np.linalg.norm(p[3] - g_pos[1]) == pytest.approx(40.0125 + 42.0119, abs=1e-2)


# ----------------------------------------------------------------------------- plant


def _pose(sample_clips, model):
    """One standing-on-both-feet frame of a sample clip, model joints: (root (3,), rot (J, 4))."""
    clip = bvh.load(sample_clips[-1])
    root, rot = _model_arrays(clip, model)
    gp = space.global_positions(root, rot, model.offsets, model.parents)
    fj = [model.joint_names.index(n) for n in ("Foot_L", "Foot_R")]
    f = np.argmin(gp[:, fj, 1].max(axis=-1))  # both ankles lowest
    return root[f], rot[f]


def _model_arrays(clip, model):
    idx = [clip.index(n) for n in model.joint_names]
    g_rot, g_pos = skeleton.forward_kinematics(clip.rotations, clip.positions, clip.parents)
    rot = clip.rotations[:, idx].copy()
    rot[:, 0] = g_rot[:, idx[0]]
    return g_pos[:, idx[0]], quat.unroll(rot, axis=0)


def _sliding_clip(sample_clips, model, T=30, slide=0.5):
    """A held pose that slides ``slide`` cm/frame for 20 frames (both feet planted), then
    jumps 10 cm/frame up for 3 frames and stays there."""
    root0, rot0 = _pose(sample_clips, model)
    t = np.arange(T)
    root = np.repeat(root0[None], T, axis=0)
    root[:, 0] += slide * np.minimum(t, 19)
    root[:, 1] += 10.0 * np.clip(t - 19, 0, 3)
    return root, np.repeat(rot0[None], T, axis=0)


def _ankles(root, rot, model, legs):
    return space.global_positions(root, rot, model.offsets, model.parents)[..., [legs.left.ankle, legs.right.ankle], :]


def test_plant_pins_a_sliding_foot(sample_clips, model, legs):
    root, rot = _sliding_clip(sample_clips, model)
    new_root, new_rot = feet.plant(root, rot, model.offsets, model.parents, legs)
    assert new_root.shape == root.shape and new_rot.shape == rot.shape
    np.testing.assert_array_equal(new_root, root)
    before, after = _ankles(root, rot, model, legs), _ankles(new_root, new_rot, model, legs)
    step = np.linalg.norm(np.diff(after[:20], axis=0)[..., [0, 2]], axis=-1)
    assert np.linalg.norm(np.diff(before[:20], axis=0)[..., [0, 2]], axis=-1).min() == pytest.approx(0.5)
    assert step.max() < 1e-6  # pinned
    # Pinned at the run's mean place: the ankle rests half way along the slide.
    np.testing.assert_allclose(after[:20, :, 0], np.repeat(before[:1, :, 0] + 0.5 * 19 / 2, 20, axis=0), atol=1e-6)
    # Heights kept (the pin is horizontal) and the feet keep their orientation.
    np.testing.assert_allclose(after[:, :, 1], before[:, :, 1], atol=1e-6)
    g0, _ = skeleton.forward_kinematics(rot, np.broadcast_to(model.offsets, rot.shape[:-1] + (3,)), model.parents)
    g1, _ = skeleton.forward_kinematics(new_rot, np.broadcast_to(model.offsets, rot.shape[:-1] + (3,)), model.parents)
    fj = [legs.left.ankle, legs.right.ankle, legs.left.toe, legs.right.toe]
    np.testing.assert_allclose(np.abs(quat.dot(g0[:, fj], g1[:, fj])), 1.0, atol=1e-9)
    # Only the legs' hip, knee and ankle rotations change.
    changed = np.flatnonzero(np.abs(new_rot - rot).max(axis=(0, 2)) > 0)
    assert set(changed) <= {13, 14, 15, 17, 18, 19} and {13, 14, 17, 18} <= set(changed)


def test_plant_does_not_pop(sample_clips, model, legs):
    root, rot = _sliding_clip(sample_clips, model, slide=1.0)
    new_root, new_rot = feet.plant(root, rot, model.offsets, model.parents, legs, blend=3)
    before, after = _ankles(root, rot, model, legs), _ankles(new_root, new_rot, model, legs)
    correction = after - before
    size = np.linalg.norm(correction, axis=-1).max()
    assert size > 5.0
    jump = np.linalg.norm(np.diff(correction, axis=0), axis=-1).max()
    assert jump <= size / 4 + 1e-6  # faded out over blend + 1 = 4 frames, never all at once
    # With blend=0 the correction stops at once.
    _, popped = feet.plant(root, rot, model.offsets, model.parents, legs, blend=0)
    jump0 = np.linalg.norm(np.diff(_ankles(root, popped, model, legs) - before, axis=0), axis=-1).max()
    assert jump0 > 2 * jump


def test_plant_is_a_no_op_without_contact(sample_clips, model, legs):
    root, rot = _sliding_clip(sample_clips, model)
    # Every foot moving fast (faster than speed_cm): no contact anywhere.
    root[:, 0] = root[0, 0] + (feet.SPEED_CM + 1.5) * np.arange(len(root))
    new_root, new_rot = feet.plant(root, rot, model.offsets, model.parents, legs)
    np.testing.assert_array_equal(new_rot, rot)
    np.testing.assert_array_equal(new_root, root)
    assert feet.plant(root, rot, model.offsets, model.parents, None)[1] is not rot
    np.testing.assert_array_equal(feet.plant(root, rot, model.offsets, model.parents, None)[1], rot)


def test_plant_batch_dims_and_dtype(sample_clips, model, legs):
    root, rot = _sliding_clip(sample_clips, model)
    roots = np.stack([root, root + [5.0, 0, 0], root + [0, 0, 40.0]]).reshape(3, 1, 30, 3)
    rots = np.stack([rot, rot, rot]).reshape(3, 1, 30, -1, 4)
    _, batched = feet.plant(roots, rots, model.offsets, model.parents, legs)
    assert batched.shape == rots.shape
    for i in range(3):
        _, one = feet.plant(roots[i, 0], rots[i, 0], model.offsets, model.parents, legs)
        np.testing.assert_allclose(batched[i, 0], one, atol=1e-12)
    r32, q32 = feet.plant(root.astype(np.float32), rot.astype(np.float32), model.offsets, model.parents, legs)
    assert r32.dtype == q32.dtype == np.float32
    np.testing.assert_allclose(q32, feet.plant(root, rot, model.offsets, model.parents, legs)[1], atol=1e-4)


@pytest.mark.parametrize("with_context", [True, False])
def test_plant_in_chunks_equals_one_pass(sample_clips, model, legs, monkeypatch, with_context):
    """A large batch goes in chunks of CHUNK_FRAMES window frames: the same frames as one
    pass over the whole batch (to rounding: the matrix products may sum in another order), with two leading dimensions, a floor per sequence and
    chunks that do not divide the batch."""
    R, Q = _windows(sample_clips, model, stride=10)
    n = len(R) - len(R) % 3
    R, Q = R[:n].reshape((3, -1) + R.shape[1:]), Q[:n].reshape((3, -1) + Q.shape[1:])
    past, target = (R[..., :2, :], Q[..., :2, :, :]), (R[..., -2:, :], Q[..., -2:, :, :])
    root, rot = R[..., 2:-2, :] + [0.5, 0.0, 0.0], Q[..., 2:-2, :, :]
    floor = np.random.default_rng(0).uniform(0.0, 6.0, R.shape[:2] + (2, 2))
    context = past + target if with_context else None
    one = feet.plant(root, rot, model.offsets, model.parents, legs, context=context, floor=floor)
    frames = R.shape[-2] if with_context else root.shape[-2]
    monkeypatch.setattr(feet, "CHUNK_FRAMES", 3 * frames)  # chunks of 3 sequences
    chunked = feet.plant(root, rot, model.offsets, model.parents, legs, context=context, floor=floor)
    assert (np.abs(one[1] - rot) > 1e-9).any()  # something was planted
    np.testing.assert_array_equal(chunked[0], one[0])
    np.testing.assert_allclose(chunked[1], one[1], rtol=0, atol=1e-10)
    monkeypatch.setattr(feet, "CHUNK_FRAMES", 5 * frames + 1)  # chunks of 5: the last one shorter
    assert (R.shape[0] * R.shape[1]) % 5 != 0
    uneven = feet.plant(root, rot, model.offsets, model.parents, legs, context=context, floor=floor)
    np.testing.assert_allclose(uneven[1], one[1], rtol=0, atol=1e-10)
    shared = floor[0, 0]  # one floor for every sequence, broadcast
    monkeypatch.setattr(feet, "CHUNK_FRAMES", 10 ** 9)
    whole = feet.plant(root, rot, model.offsets, model.parents, legs, context=context, floor=shared)
    monkeypatch.setattr(feet, "CHUNK_FRAMES", 5 * frames)
    np.testing.assert_allclose(feet.plant(root, rot, model.offsets, model.parents, legs, context=context,
                                          floor=shared)[1], whole[1], rtol=0, atol=1e-10)


def test_plant_names_a_floor_of_the_wrong_shape(model, legs):
    rot = quat.identity((4, 30, model.num_joints))
    with pytest.raises(ValueError, match=r"plant floor: .*\(4, 2, 2\).*got \(3,\)"):
        feet.plant(np.zeros((4, 30, 3)), rot, model.offsets, model.parents, legs, floor=np.zeros(3))


LEGS7 = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot"]
TREE7 = [-1, 0, 1, 2, 0, 4, 5]


@pytest.mark.parametrize("parents", [[-1, 3, 1, 2, 0, 4, 5], TREE7[::-1], OUR_PARENTS[::-1]],
                         ids=["cycle", "reversed", "ours reversed"])
def test_parents_that_are_no_tree_are_refused_not_walked_forever(parents, raised_within):
    """Finding 6: find_feet, prepare and plant looped forever on a cycle in ``parents``."""
    names = LEGS7 if len(parents) == 7 else OURS
    legs7 = feet.find_feet(LEGS7, TREE7)
    assert legs7 == feet.Feet(feet.Leg(1, 2, 3), feet.Leg(4, 5, 6))
    J = len(parents)
    rot = quat.identity((5, J))
    legs = legs7 if J == 7 else feet.Feet(feet.Leg(13, 14, 15, 16), feet.Leg(17, 18, 19, 20))
    for where, f in (("find_feet", lambda: feet.find_feet(names, parents)),
                     ("prepare", lambda: feet.prepare(np.ones((J, 3)), parents, legs)),
                     ("prepare", lambda: feet.plant(np.zeros((5, 3)), rot, np.ones((J, 3)), parents, legs))):
        e = raised_within(f)
        assert isinstance(e, ValueError) and str(e).startswith(f"{where}: parents do not form a tree"), e


def test_plant_of_integer_frames_gives_floats(sample_clips, model, legs):
    """Finding 8: integer rotations came back int64, a changed joint as [0 0 0 0]."""
    root, rot = _sliding_clip(sample_clips, model)
    rot_int = np.round(rot * 1000).astype(np.int64)
    root_int = np.round(root).astype(np.int32)
    new_root, new_rot = feet.plant(root_int, rot_int, model.offsets, model.parents, legs)
    assert new_root.dtype == new_rot.dtype == np.float64
    np.testing.assert_array_equal(new_root, root_int)
    want = feet.plant(root_int.astype(float), rot_int / 1000.0, model.offsets, model.parents, legs)[1]
    assert np.abs(want - rot_int / 1000.0).max() > 1e-3  # something was planted
    np.testing.assert_allclose(quat.normalize(new_rot), quat.normalize(want), atol=1e-12)
    assert feet.plant(root_int, rot_int, model.offsets, model.parents, None)[1].dtype == np.float64
    assert feet.plant(root, rot.astype(np.float16), model.offsets, model.parents, legs)[1].dtype == np.float16


def _bad_plant_calls(model, legs):
    """(what the message starts with, plant's arguments spoilt)."""
    T, J = 30, model.num_joints
    rot = quat.identity((T, J))
    root = np.zeros((T, 3)) + [0.0, 90.0, 0.0]
    ctx = (root[:2], rot[:2], root[-2:], rot[:2])

    def spoilt(a, index, value):
        a = np.array(a, dtype=np.float64)
        a[index] = value
        return a

    def with_ctx(k, value):
        c = list(ctx)
        c[k] = value
        return dict(context=tuple(c))

    yield "plant rot: NaN or inf at index (3, 5, 0)", dict(rot=spoilt(rot, (3, 5, 0), np.nan))
    yield "plant root: NaN or inf at index (2, 1)", dict(root=spoilt(root, (2, 1), np.inf))
    yield "plant context past_root: NaN or inf at index (1, 0)", with_ctx(0, spoilt(ctx[0], (1, 0), np.nan))
    yield "plant context target_rot: NaN or inf at index (0, 2, 3)", with_ctx(3, spoilt(ctx[3], (0, 2, 3), -np.inf))
    for floor in (np.nan, np.inf, [[0.0, 0.0], [0.0, np.nan]]):
        yield "plant floor: NaN or inf", dict(floor=floor)
    for floor in (-1e300, 1e300, 2e6):
        yield "plant floor: ", dict(floor=floor)
    yield "plant floor: expected real numbers", dict(floor="x")
    yield "plant floor: not an array of numbers", dict(floor=[[0.0, 1.0], [2.0]])
    for name in ("height_cm", "speed_cm"):
        for value in (np.nan, np.inf, -1.0, "a", None if name == "height_cm" else [3.0], True):
            yield f"plant {name}: expected a finite number of cm >= 0", {name: value}
    for blend in (-1, 1.5, 10 ** 9, True, "3", None):
        yield "plant blend must be a whole number of frames from 0 to 10000", dict(blend=blend)
    for dtype in (complex, object, str):
        yield "plant rot: expected real numbers, got dtype", dict(rot=rot.astype(dtype))
        yield "plant context past_rot: expected real numbers, got dtype", with_ctx(1, ctx[1].astype(dtype))
    yield "plant rot: not an array of numbers", dict(rot=[[[1.0, 0.0, 0.0, 0.0]] * J, [[1.0, 0.0, 0.0]] * J])
    yield "plant context: expected (past_root, past_rot, target_root, target_rot)", dict(context=ctx[:3])
    for legs_ in ("left", 3, (legs.left,), (legs.left, "right"), (legs.left, (13, 14.0, 15))):
        yield "feet: expected the legs from find_feet", dict(feet=legs_)


def test_plant_refuses_bad_values_naming_the_argument(model, legs):
    """Findings 9 and 15: NaN in, NaN out; NaN, inf or absurd floors, thresholds and blends
    planted nothing (or every frame); complex, object or str arrays, a string threshold or
    feet='left' raised from deep inside NumPy. Each is a ValueError naming the argument."""
    T, J = 30, model.num_joints
    base = dict(root=np.zeros((T, 3)) + [0.0, 90.0, 0.0], rot=quat.identity((T, J)), feet=legs)
    for start, spoilt in _bad_plant_calls(model, legs):
        args = dict(base, **spoilt)
        with pytest.raises(ValueError) as e:
            feet.plant(args.pop("root"), args.pop("rot"), model.offsets, model.parents, args.pop("feet"), **args)
        assert str(e.value).startswith(start), (spoilt, str(e.value))
    # The bounds themselves are fine.
    ok = feet.plant(base["root"], base["rot"], model.offsets, model.parents, legs, height_cm=0, speed_cm=0.0,
                    blend=np.int64(0), floor=[[0.0, 0.0], [0.0, 0.0]])
    assert np.isfinite(ok[1]).all()
    assert feet.plant(base["root"], base["rot"], model.offsets, model.parents, legs, blend=10_000)[1].shape == (T, J, 4)


def test_prepare_checks_its_arguments(model, legs):
    with pytest.raises(ValueError, match="prepare offsets: NaN or inf at index"):
        feet.prepare(np.full((model.num_joints, 3), np.nan), model.parents, legs)
    with pytest.raises(ValueError, match="prepare offsets: expected real numbers"):
        feet.prepare(np.full((model.num_joints, 3), "a"), model.parents, legs)
    with pytest.raises(ValueError, match="feet: expected the legs from find_feet"):
        feet.prepare(model.offsets, model.parents, "left")
    # Plain tuples of indices are legs too.
    assert feet.prepare(model.offsets, model.parents, tuple(map(tuple, legs))).key == \
        feet.prepare(model.offsets, model.parents, legs).key


def test_contact_speed_by_length():
    """The table's values at its lengths, linear in between, constant beyond its ends."""
    table = feet.SPEED_BY_LENGTH
    for (n0, s0), (n1, s1) in zip(table[:-1], table[1:]):
        assert feet.contact_speed(n0) == s0 and feet.contact_speed(n1) == s1
        assert feet.contact_speed(n0 + (n1 - n0) / 3) == pytest.approx(s0 + (s1 - s0) / 3)
    assert feet.contact_speed(1) == table[0][1]
    assert feet.contact_speed(10_000) == feet.SPEED_BY_LENGTH[-1][1]
    assert feet.SPEED_CM == feet.contact_speed(30)
    lengths = [n for n, _ in feet.SPEED_BY_LENGTH]
    assert lengths == sorted(set(lengths))  # np.interp needs increasing lengths


@pytest.mark.parametrize("T", [8, 45])
def test_plant_takes_the_contact_speed_of_its_length(model, legs, T):
    """The default threshold is contact_speed(T): feet sliding just under it at T frames are
    pinned, just over it left alone, and the default gives what the explicit value gives."""
    J = model.num_joints
    rot = quat.identity((T, J))
    s = feet.contact_speed(T)
    for speed, pinned in ((s - 0.3, True), (s + 0.3, False)):
        root = np.zeros((T, 3)) + [0.0, 90.0, 0.0]
        root[:, 0] = speed * np.arange(T)
        _, default = feet.plant(root, rot, model.offsets, model.parents, legs)
        _, explicit = feet.plant(root, rot, model.offsets, model.parents, legs, speed_cm=s)
        np.testing.assert_array_equal(default, explicit)
        assert (np.abs(default - rot).max() > 1e-3) == pinned


def test_plant_finite_on_degenerate_input(model, legs):
    # Identity rotations (the rest pose) everywhere, the root sliding: straight legs if the
    # rest pose has them, and pins that may be out of reach.
    T, J = 30, model.num_joints
    rot = quat.identity((T, J))
    root = np.zeros((T, 3)) + [0.0, 90.0, 0.0]
    root[:, 0] = 2.0 * np.arange(T)
    _, new_rot = feet.plant(root, rot, model.offsets, model.parents, legs, speed_cm=5.0)
    assert np.isfinite(new_rot).all()
    # Zero-length context and non-unit quaternions, of tiny and huge scales.
    ctx = (root[:2] - [4.0, 0, 0], 3.0 * rot[:2], root[-2:] + [4.0, 0, 0], -rot[:2])
    _, new_rot = feet.plant(root, rot * 2.0, model.offsets, model.parents, legs, context=ctx)
    assert np.isfinite(new_rot).all()
    for scale in (1e-150, 1e200):
        with np.errstate(over="raise", invalid="raise"):
            _, scaled = feet.plant(root, rot * scale, model.offsets, model.parents, legs, context=ctx)
        scaled = scaled / np.abs(scaled).max(axis=-1, keepdims=True)  # the untouched joints keep their scale
        np.testing.assert_allclose(quat.normalize(scaled), quat.normalize(new_rot), atol=1e-9)


def test_plant_checks_shapes(model, legs):
    rot = quat.identity((30, model.num_joints))
    with pytest.raises(ValueError, match=r"root \(\.\.\., T, 3\)"):
        feet.plant(np.zeros((29, 3)), rot, model.offsets, model.parents, legs)
    with pytest.raises(ValueError, match="past_rot"):
        feet.plant(np.zeros((30, 3)), rot, model.offsets, model.parents, legs,
                   context=(np.zeros((2, 3)), rot[:2, :5], np.zeros((2, 3)), rot[:2]))


def _unplanted(model, *context):
    """The model's transitions without the foot clean-up, which generate_transition may apply."""
    off = {"plant_feet": False} if "plant_feet" in inspect.signature(model.generate_transition).parameters else {}
    return model.generate_transition(*context, **off)


def _windows(sample_clips, model, T=30, stride=20):
    R, Q = [], []
    for path in sample_clips:
        root, rot = _model_arrays(bvh.load(path), model)
        for s in range(0, len(root) - T - 4, stride):
            R.append(root[s:s + T + 4])
            Q.append(rot[s:s + T + 4])
    return np.array(R), np.array(Q)


def _drift(past_root, past_rot, target_root, target_rot, R=None, Q=None):
    """The true transition with its root drifting 1 cm/frame sideways (back at the target
    by a step): every planted foot slides."""
    T = R.shape[1] - 4
    drift = np.minimum(np.arange(1, T + 1), T + 1 - np.arange(1, T + 1)) * 1.0
    return R[:, 2:-2] + drift[:, None] * [1.0, 0.0, 0.0], Q[:, 2:-2]


@pytest.mark.parametrize("method", ["drift", "qtg"])
def test_plant_on_real_windows(sample_clips, model, legs, method):
    """On the sample clips' windows: less skate, MPJPE not raised, the seams kept; on
    the shipped model's transitions and on the truth made to slide."""
    R, Q = _windows(sample_clips, model)
    past, target = (R[:, :2], Q[:, :2]), (R[:, -2:], Q[:, -2:])
    if method == "drift":
        root, rot = _drift(*past, *target, R=R, Q=Q)
    else:
        root, rot = _unplanted(model, *past, *target)
    new_root, new_rot = feet.plant(root, rot, model.offsets, model.parents, legs, context=past + target)
    assert np.isfinite(new_rot).all()

    fj = legs.foot_joints()
    found = metrics.feet_in_windows(R, Q, {"before": (root, rot), "after": (new_root, new_rot)},
                                    model.offsets, model.parents, fj)
    before, after = found["before"]["positions"], found["after"]["positions"]
    skate = [found[k]["skate_cm"] for k in ("truth", "before", "after")]
    mpjpe = [found[k]["mpjpe_cm"] for k in ("before", "after")]
    print(method, "skate truth, before, after", skate, "mpjpe before, after", mpjpe)
    assert skate[2] < 0.9 * skate[1]  # the model shipped 2026-12-16: 0.87 on these windows (the one before: < 0.85)
    assert mpjpe[1] < 1.02 * mpjpe[0]
    # The frames next to the context move no more than the feet do anyway.
    for k in (2, -3):
        moved = np.linalg.norm(after[:, k, fj] - before[:, k, fj], axis=-1).max()
        step = np.linalg.norm(before[:, k, fj] - before[:, k - 1 if k > 0 else k + 1, fj], axis=-1).max()
        assert moved <= step + 1e-6


# ----------------------------------------------------------------------------- the previous implementation


def _reference():
    """tests/feet_reference.py: the previous, slower ``plant`` (loaded by path, not on sys.path)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("feet_reference", Path(__file__).with_name("feet_reference.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def reference():
    return _reference()


@pytest.mark.parametrize("method", ["drift", "qtg"])
def test_plant_equals_the_previous_version(sample_clips, model, legs, reference, method):
    """On the sample clips' windows, with and without context, both pins, several blends,
    the FootRig and the plain legs: the same frames as the previous implementation."""
    R, Q = _windows(sample_clips, model)
    past, target = (R[:, :2], Q[:, :2]), (R[:, -2:], Q[:, -2:])
    root, rot = _drift(*past, *target, R=R, Q=Q) if method == "drift" else _unplanted(model, *past, *target)
    rig = feet.prepare(model.offsets, model.parents, legs)
    # Per-sequence floors (B, legs, (ankle, toe)): each window's lowest heights, 1 cm up.
    g = space.global_positions(R, Q, model.offsets, model.parents)
    floor = g[..., [[legs.left.ankle, legs.left.toe], [legs.right.ankle, legs.right.toe]], 1].min(axis=1) + 1.0
    for context in (past + target, None):
        for kw in ({}, {"pin": "start"}, {"blend": 0}, {"blend": 5, "speed_cm": 4.0}, {"floor": floor}):
            want_root, want = reference.plant(root, rot, model.offsets, model.parents, legs, context=context, **kw)
            got_root, got = feet.plant(root, rot, model.offsets, model.parents, rig, context=context, **kw)
            assert np.abs(want - rot).max() > 0.05  # the clean-up did something
            np.testing.assert_array_equal(got_root, want_root)
            np.testing.assert_allclose(got, want, atol=1e-7)  # arccos near 1 amplifies rounding
            # The same joints and frames untouched (a moved quaternion's exact zeros may come
            # out as rounding noise in one version and exactly zero in the other).
            assert np.array_equal((got == rot).all(-1), (want == rot).all(-1))
    # One window at a time (batch 1, float32) as the model calls it.
    for i in (0, len(R) // 2):
        ctx = tuple(a[i] for a in past + target)
        want = reference.plant(root[i], rot[i], model.offsets, model.parents, legs, context=ctx)[1]
        got = feet.plant(root[i].astype(np.float32), rot[i].astype(np.float32), model.offsets, model.parents,
                         rig, context=tuple(a.astype(np.float32) for a in ctx))[1]
        assert got.dtype == np.float32
        np.testing.assert_allclose(got, want, atol=1e-4)


@given(st.integers(0, 2 ** 32 - 1), st.booleans(), st.booleans(), st.sampled_from(["mean", "start"]),
       st.integers(0, 4))
def test_pin_offsets_equal_the_previous_version(seed, fixed_start, fixed_end, pin, blend):
    """Random walks of two legs that often rest: the same displacements as before."""
    rng = np.random.default_rng(seed)
    N = int(rng.integers(2, 25))
    rest = rng.random((2, N, 2, 1)) < 0.6
    walk = np.cumsum(np.where(rest, rng.normal(0, 0.5, (2, N, 2, 3)), rng.normal(0, 5, (2, N, 2, 3))), axis=1)
    walk[..., 1] = np.where(rest[..., 0], 0.5, 8.0) + rng.random((2, N, 2))
    pos = np.stack([walk, walk + [0.0, -0.3, 12.0]], axis=-2)  # (2 batch, N, S=2, ankle/toe, 3)
    toes = [True, bool(seed % 2)]
    kw = dict(blend=blend, fixed_start=fixed_start, fixed_end=fixed_end, toes=toes, pin=pin)
    want = _reference().pin_offsets(pos, None, **kw)
    np.testing.assert_allclose(feet.pin_offsets(pos, None, **kw), want, atol=1e-9)


def test_leg_ik_equals_the_previous_version(reference):
    rng = np.random.default_rng(7)
    rot = quat.normalize(rng.normal(size=(200, 5, 4)))
    parents, offsets = _leg_skeleton()
    local = np.broadcast_to(offsets, rot.shape[:-1] + (3,)).copy()
    g_rot, g_pos = skeleton.forward_kinematics(rot, local, parents)
    target = g_pos[:, 3] + rng.normal(0, 20, (200, 3))
    target[:10] = g_pos[:10, 3]  # no move
    target[10:20] = g_pos[10:20, 1] + 500.0  # out of reach
    args = rot[:, 1:4], quat.to_matrix(g_rot[:, 1:3]), g_pos[:, 1], g_pos[:, 2], g_pos[:, 3], target
    # (Angles near 0 are arccos of cosines near 1: rounding of 1e-16 gives 1e-8.)
    np.testing.assert_allclose(feet.leg_ik(*args), reference.leg_ik(*args), atol=1e-7)
    for got, want in zip(feet.two_bone_ik(*args[2:]), reference.two_bone_ik(*args[2:])):
        np.testing.assert_allclose(got, want, atol=1e-7)


def test_plant_ik_turns_in_the_world_as_leg_ik_does_in_the_joints_frames():
    """plant's IK composes the turns with the chain's global rotations (conj(parent) * turns
    * own); leg_ik turns about axes in the hip's and knee's frames: the same rotations, and
    straight legs (which bend towards the root's facing) too."""
    rng = np.random.default_rng(11)
    rot = quat.normalize(rng.normal(size=(300, 5, 4)))
    parents, offsets = _leg_skeleton()
    local = np.broadcast_to(offsets, rot.shape[:-1] + (3,)).copy()
    g_rot, g_pos = skeleton.forward_kinematics(rot, local, parents)
    g_pos[:20, 2] = (g_pos[:20, 1] + g_pos[:20, 3]) / 2  # straight legs (both versions take the same points)
    target = g_pos[:, 3] + rng.normal(0, 6, (300, 3)) * [1.0, 0.0, 1.0]
    forward = quat.rotate(g_rot[:, 0], np.array([0.0, 0.0, 1.0]))
    want = feet.leg_ik(rot[:, 1:4], quat.to_matrix(g_rot[:, 1:3]), g_pos[:, 1], g_pos[:, 2], g_pos[:, 3], target,
                       forward)
    points = np.stack([g_pos[:, 1], g_pos[:, 2], g_pos[:, 3], target]).transpose(0, 2, 1)  # (4, 3, n)
    got = feet._leg_ik_chain(g_rot[:, :4].transpose(2, 1, 0), rot[:, 1:4].transpose(2, 1, 0), points,
                             lambda: forward.T)
    np.testing.assert_allclose(got.transpose(2, 1, 0), want, atol=1e-9)
    assert np.abs(want - rot[:, 1:4]).max() > 0.1  # the legs did turn


def test_plant_on_an_uneven_rig_equals_the_previous_version(reference):
    """Legs of different depths (the right hip below an extra joint, no right toe) and a
    trunk of two joints shared by both: padded chains give the same frames as before."""
    names, parents = _chain([("Root", None), ("Pelvis", "Root"), ("UpLeg_L", "Pelvis"), ("Knee_L", "UpLeg_L"),
                             ("Foot_L", "Knee_L"), ("Toe_L", "Foot_L"), ("Side_R", "Pelvis"), ("UpLeg_R", "Side_R"),
                             ("Knee_R", "UpLeg_R"), ("Foot_R", "Knee_R"), ("Spine", "Root")])
    legs = feet.find_feet(names, parents)
    assert legs == feet.Feet(feet.Leg(2, 3, 4, 5), feet.Leg(7, 8, 9, -1))
    rig = feet.prepare(np.zeros((11, 3)), parents, legs)
    # The trunk (Root, Pelvis), then level by level (left, right): the left chain is padded.
    assert rig.joints.tolist() == [0, 1, 0, 6, 2, 7, 3, 8, 4, 9] and rig.pad[:, :, 0].tolist() == [
        [True, False], [False, False], [False, False], [False, False]]
    offsets = np.array([[0, 0, 0], [0, 2.0, 0], [9.0, -3, 0], [0, -40.0, 2], [0, -42.0, -2], [0, -4.0, 12],
                        [-4.0, -1, 0], [-5.0, -2, 0], [0, -40.0, 2], [0, -42.0, -2], [0, 10.0, 0]])
    rng = np.random.default_rng(3)
    T = 24
    rot = quat.normalize(quat.identity((2, T + 4, 11)) + rng.normal(0, 0.02, (2, T + 4, 11, 4)))
    root = np.zeros((2, T + 4, 3)) + [0.0, 90.0, 0.0]
    root[..., 0] += 0.6 * np.arange(T + 4)  # both feet low and sliding 0.6 cm/frame: planted
    root[1, 12:, 1] += 20.0  # ... the second one lifts off half way
    ctx = (root[:, :2], rot[:, :2], root[:, -2:], rot[:, -2:])
    args = (root[:, 2:-2], rot[:, 2:-2], offsets, parents)
    want = reference.plant(*args, legs, context=ctx)[1]
    got = feet.plant(*args, feet.prepare(offsets, parents, legs), context=ctx)[1]
    assert np.abs(want - rot[:, 2:-2]).max() > 0.01
    np.testing.assert_allclose(got, want, atol=1e-7)
    np.testing.assert_allclose(feet.plant(*args, legs)[1], reference.plant(*args, legs)[1], atol=1e-7)
    with pytest.raises(ValueError, match="FootRig is of 11 joints"):
        feet.plant(root[:, :, :5], rot[:, :, :5], offsets[:5], parents[:5], rig)


def test_prepare(model, legs):
    rig = feet.prepare(model.offsets, model.parents, legs)
    assert rig.feet == legs and rig.num_joints == model.num_joints and rig.pad is None
    assert rig.joints.tolist() == [0, 13, 17, 14, 18, 15, 19]  # the root, then (hips, knees, ankles)
    assert rig.trunk == 1 and rig.leg_joints.tolist() == [[13, 17], [14, 18], [15, 19]]
    # Each level turns the offset of the one below it (the ankle: the toe's); at rest, unturned.
    rest = feet._products(np.array([1.0, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(rig.turns @ rest, model.offsets[[[13, 17], [14, 18], [15, 19], [16, 20]]])
    assert feet.prepare(model.offsets, model.parents, rig) is rig and feet.prepare(model.offsets, model.parents,
                                                                                     None) is None
    with pytest.raises(ValueError, match=r"offsets \(21, 3\)"):
        feet.prepare(model.offsets[:5], model.parents, legs)
    with pytest.raises(ValueError, match="not a hip -> knee -> ankle chain"):
        feet.prepare(model.offsets, model.parents, feet.Feet(feet.Leg(13, 15, 14, 16), legs.right))
    with pytest.raises(ValueError, match="outside 0..20"):
        feet.prepare(model.offsets, model.parents, feet.Feet(feet.Leg(13, 14, 15, 99), legs.right))
