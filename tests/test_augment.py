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
