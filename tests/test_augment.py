"""Mirroring (qtg_export.augment): a mirrored clip is the world mirror image of the clip with
left and right swapped, and its local rotations are ones the rig makes."""

import numpy as np
import pytest

from qtg_export import augment, dataset, train
from qtg_runtime import quat, space


def _frames(ds):
    return np.asarray(ds.data["root_pos"], np.float64), np.asarray(ds.data["rot"], np.float64)


def _angle_deg(q, mean):
    """Angles (degrees) between unit quaternions ``q (..., 4)`` and ``mean (4,)``."""
    return 2.0 * np.degrees(np.arccos(np.clip(np.abs(quat.normalize(q) @ mean), 0.0, 1.0)))


@pytest.fixture(scope="module")
def mirrored(sample_cache):
    ds = dataset.load(sample_cache)
    sampler = train.Sampler(ds, "train", dict(train.default_args(), augment="mirror"))
    pos, rot = _frames(ds)
    return ds, sampler.twin, sampler.planes, (pos, rot), augment.mirror(pos, rot, ds.parents, sampler.twin,
                                                                        sampler.planes)


def test_mirrored_local_rotations_are_ones_the_rig_makes(mirrored):
    # Each joint's mirrored local rotations lie about as near its own mean rotation as its
    # twin's rotations lie near the twin's: the frame reflections chosen from the offsets
    # alone turned the Bandai rig's neck by a half turn (mean 177 degrees from its own).
    ds, twin, planes, (pos, rot), (m_pos, m_rot) = mirrored
    names = ds.joint_names
    for j in range(1, len(names)):
        own = augment._mean_rotation(quat.normalize(rot[:, j]))
        twins = augment._mean_rotation(quat.normalize(rot[:, twin[j]]))
        spread_mirrored = _angle_deg(m_rot[:, j], own).mean()
        spread_twin = _angle_deg(rot[:, twin[j]], twins).mean()
        assert spread_mirrored < spread_twin + 15.0, (names[j], spread_mirrored, spread_twin)


def test_mirrored_positions_are_the_world_mirror_with_sides_swapped(mirrored):
    ds, twin, planes, (pos, rot), (m_pos, m_rot) = mirrored
    offsets = augment.mirror_offsets(ds.offsets, ds.parents, twin, planes)
    got = space.global_positions(m_pos, m_rot, offsets, ds.parents)
    want = space.global_positions(pos, rot, ds.offsets, ds.parents)[..., twin, :] @ augment.WORLD_MIRROR
    assert np.abs(got - want).max() < 1e-6 * np.abs(want).max()
    # The Bandai rig is symmetric: the mirrored skeleton is its own (to the capture's 0.04 cm).
    assert np.abs(offsets[1:] - ds.offsets[1:]).max() < 0.05


def test_mirroring_twice_gives_the_clip_back(mirrored):
    ds, twin, planes, (pos, rot), (m_pos, m_rot) = mirrored
    back_pos, back_rot = augment.mirror(m_pos, m_rot, ds.parents, twin, planes)
    assert np.abs(back_pos - pos).max() < 1e-9
    dots = np.abs(np.sum(quat.normalize(back_rot) * quat.normalize(rot), axis=-1))
    assert np.abs(dots - 1.0).max() < 1e-9


# A small symmetric rig: hips (legs along its y axis), a spine along x with one child (its
# reflection is not set by its offsets: its own y and z planes both fit), left and right legs
# whose bones point along +x and -x.
PARENTS = [-1, 0, 1, 0, 3, 0, 5]
NAMES = ["Hips", "Spine", "Neck", "Leg_L", "Shin_L", "Leg_R", "Shin_R"]
OFFSETS = np.array([[0, 90, 0], [15, 0, 0], [20, 0, 0], [-2, -8, 0], [40, 0, 0], [-2, 8, 0], [-40, 0, 0.0]])


def test_without_motion_a_joint_takes_its_parents_reflection_where_it_fits():
    twin = augment.mirror_pairs(NAMES)
    assert twin.tolist() == [0, 1, 2, 5, 6, 3, 4]
    planes = augment.mirror_planes(OFFSETS, PARENTS, twin)
    diag = [np.diag(p).tolist() for p in planes]
    assert diag[0] == [1, -1, 1]  # the legs lie along y: only the y plane maps them onto each other
    assert diag[1] == diag[2] == [1, -1, 1]  # a tie (y or z): the parent's
    assert diag[4][0] == -1  # +x onto -x: the x plane or the point reflection


def test_motion_breaks_the_tie_the_offsets_leave():
    # The spine held turned a quarter about x (its frame's y up the body's z): the hips'
    # y plane, carried down, would mirror it to the other quarter turn; the z plane keeps it.
    twin = augment.mirror_pairs(NAMES)
    rot = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (50, len(NAMES), 1))
    rng = np.random.default_rng(0)
    angle = np.radians(90.0 + rng.normal(0.0, 5.0, 50))
    rot[:, 1] = np.stack([np.cos(angle / 2), np.sin(angle / 2), 0 * angle, 0 * angle], axis=-1)
    planes = augment.mirror_planes(OFFSETS, PARENTS, twin, rot=rot)
    assert np.diag(planes[1]).tolist() == [1, 1, -1]
    m_rot = augment.mirror(np.zeros((50, 3)), rot, PARENTS, twin, planes)[1]
    mean = augment._mean_rotation(rot[:, 1])
    assert _angle_deg(m_rot[:, 1], mean).mean() < 10.0
    offsets_only = augment.mirror(np.zeros((50, 3)), rot, PARENTS, twin, augment.mirror_planes(OFFSETS, PARENTS, twin))[1]
    assert _angle_deg(offsets_only[:, 1], mean).mean() > 170.0  # the half turn the motion avoids


def test_an_asymmetric_rig_is_refused():
    offsets = OFFSETS.copy()
    offsets[3] = [-2, -8, 5]  # the left hip off the plane of the right one
    with pytest.raises(ValueError, match="joint 0: no reflection of its frame"):
        augment.mirror_planes(offsets, PARENTS, augment.mirror_pairs(NAMES))


def test_posture_turns_each_joint_by_its_constant_offset():
    rng = np.random.default_rng(0)
    rot = quat.normalize(rng.normal(size=(3, 7, 5, 4)))  # (N, F, J, 4)
    offsets = augment.random_rotations(rng, (3, 5), np.deg2rad(40))
    offsets[:, 2] = (1.0, 0.0, 0.0, 0.0)
    before = rng.random((3, 5)) < 0.5
    got = augment.posture(rot, offsets, before)
    assert np.array_equal(got[:, :, 2], rot[:, :, 2])  # identity: untouched
    for n in range(3):
        for j in (0, 1, 3, 4):
            q = quat.mul_inv(got[n, :, j], rot[n, :, j]) if before[n, j] else quat.inv_mul(rot[n, :, j], got[n, :, j])
            assert np.allclose(q, offsets[n, j], atol=1e-12), (n, j)
    angles = 2 * np.degrees(np.arccos(np.abs(offsets[..., 0])))
    assert angles.max() <= 40 + 1e-9
    turns = augment.random_rotations(rng, (1000,), np.pi / 2, axis=np.array([0.0, 1.0, 0.0]))
    assert np.abs(turns[:, [1, 3]]).max() == 0 and 2 * np.degrees(np.arccos(np.abs(turns[:, 0]))).max() <= 90 + 1e-9


def test_sampler_offsets_some_joints_of_some_windows_by_a_constant_rotation(sample_cache):
    ds = dataset.load(sample_cache)
    args = dict(train.default_args(), augment="posture", p_posture=1.0)
    sampler = train.Sampler(ds, "train", args)
    n, batch, J = 12, 64, len(ds.joint_names)
    got, _ = sampler.sample(np.random.default_rng(4), n, batch)
    plain, _ = train.Sampler(ds, "train", dict(args, augment="none")).sample(np.random.default_rng(4), n, batch)
    rng = np.random.default_rng(4)
    sampler.draw(rng, n, batch)
    offsets, before = sampler.draw_posture(rng, batch)
    moved = offsets[..., 0] != 1.0
    assert 0.15 < moved.mean() < 0.35 and before[:, 0].all()  # about augment.POSTURE_JOINTS of them; the root turned in the world
    assert np.abs(offsets[:, 0, [1, 3]]).max() == 0  # the root's: about the up axis only
    r_got, r_plain = (space.unpack(w.astype(np.float64))[1] for w in (got, plain))
    for b in range(batch):
        for j in range(1, J):  # below the root, local rotations: relativising leaves them alone
            q = (quat.mul_inv(r_got[b, :, j], r_plain[b, :, j]) if before[b, j] else
                 quat.inv_mul(r_plain[b, :, j], r_got[b, :, j]))
            assert np.abs(np.abs(q @ offsets[b, j]) - 1).max() < 1e-5, (b, j)
    none = train.Sampler(ds, "train", dict(args, p_posture=0.0))
    rng = np.random.default_rng(4)
    none.draw(rng, n, batch)
    assert (none.draw_posture(rng, batch)[0][..., 0] == 1.0).all()


def test_freeze_holds_the_chosen_joints_at_one_frame():
    rng = np.random.default_rng(0)
    rot = quat.normalize(rng.normal(size=(3, 7, 5, 4)))  # (B, F, J, 4)
    joints = np.zeros((3, 5), bool)
    joints[0, [1, 2]] = True
    joints[2, 4] = True  # window 1 keeps every joint moving
    hold = np.array([0, 3, 6])
    before = rot.copy()
    got = augment.freeze(rot, joints, hold)
    assert np.array_equal(rot, before)  # a new array
    for b in range(3):
        for j in range(5):
            want = np.broadcast_to(rot[b, hold[b], j], (7, 4)) if joints[b, j] else rot[b, :, j]
            assert np.array_equal(got[b, :, j], want), (b, j)


@pytest.mark.parametrize("kind, side, want", [
    ("wave-both-hands", "left", "wave-right-hand"), ("raise-up-both-hands", "right", "raise-up-left-hand"),
    ("wave_both_hands", "left", "wave_right_hand"), ("wave-both-hands", None, "wave-both-hands"),
    ("walk", "left", "walk"), ("wave-left-hand", "right", "wave-left-hand")])
def test_frozen_kind_names_what_a_both_sides_kind_becomes(kind, side, want):
    assert dataset.frozen_kind(kind, side) == want


def test_sampler_holds_one_limb_still_in_some_windows(sample_cache):
    ds = dataset.load(sample_cache)
    args = dict(train.default_args(), augment="freeze", p_freeze=1.0)
    sampler = train.Sampler(ds, "train", args)
    n, batch = 12, 32
    got, _ = sampler.sample(np.random.default_rng(6), n, batch)
    plain, _ = train.Sampler(ds, "train", dict(args, augment="none")).sample(np.random.default_rng(6), n, batch)
    rng = np.random.default_rng(6)
    _, clip, *_ = sampler.draw(rng, n, batch)
    joints, hold, mirror_ok = sampler.draw_freeze(rng, batch, clip)
    assert joints.any(axis=1).mean() > 0.5  # p 1: every window but those a held-out kind rules out
    assert {tuple(m) for m in joints} <= {tuple(m) for m in sampler.limbs}
    r_got, r_plain = (space.unpack(w.astype(np.float64))[1] for w in (got, plain))
    frame = np.floor(hold * (n + 4)).astype(int)
    for b in range(batch):
        for j in range(1, len(ds.joint_names)):  # below the root, local rotations: relativising leaves them alone
            want = r_plain[b, frame[b], j] if joints[b, j] else r_plain[b, :, j]
            assert np.abs(np.abs(np.sum(r_got[b, :, j] * want, axis=-1)) - 1).max() < 1e-5, (b, j)
    assert not np.allclose(r_got, r_plain)


def test_sampler_never_holds_a_limb_still_into_a_held_out_kind(sample_cache):
    ds = dataset.load(sample_cache)
    ds.kinds = ["wave-both-hands"] + ["walk"] * (len(ds.kinds) - 1)
    ds.holdout_kinds = ("wave-right-hand",)
    sampler = train.Sampler(ds, "train", dict(train.default_args(), augment="freeze,mirror", p_freeze=1.0))
    names = list(ds.joint_names)
    tops = [names[int(np.argmax(m))] for m in sampler.limbs]  # each limb's first joint
    left, right = tops.index("Shoulder_L"), tops.index("Shoulder_R")
    # The both-hands wave with its left arm still would be a right-hand wave: never made; with its
    # right arm still it is a left-hand wave, whose mirror image is a right-hand wave: never mirrored.
    assert not sampler.freezable[0, left] and sampler.freezable[0, right] and sampler.frozen_mirrorable[0, left]
    assert not sampler.frozen_mirrorable[0, right] and sampler.freezable[1:].all() and sampler.frozen_mirrorable[1:].all()
    clip = np.zeros(400, int)
    joints, _, mirror_ok = sampler.draw_freeze(np.random.default_rng(0), 400, clip)
    assert not joints[:, names.index("UpperArm_L")].any() and joints[:, names.index("UpperArm_R")].any()
    assert not mirror_ok[joints[:, names.index("UpperArm_R")]].any() and mirror_ok[~joints.any(axis=1)].all()


def test_freeze_is_refused_on_a_rig_whose_feet_are_not_found(sample_cache):
    ds = dataset.load(sample_cache)
    ds.joint_names = [f"joint{j}" for j in range(len(ds.joint_names))]
    with pytest.raises(ValueError, match="--augment freeze: the joint names show no feet"):
        train.Sampler(ds, "train", dict(train.default_args(), augment="freeze"))
