"""Forward kinematics on hand-built poses, heading extraction and removal."""


import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from qtg_runtime import bvh, quat, skeleton

X, Y, Z = np.eye(3)


def wrap(a):
    """Angles to (-pi, pi]."""
    return np.angle(np.exp(1j * np.asarray(a)))


def hand_pose():
    """A chain Root -> A -> B plus a branch Root -> C, with 90 degree rotations.

    Root at (1, 2, 3), turned 90 degrees about Y (which takes +Z to +X and +X to -Z);
    A 10 cm along the root's +Z and turned 90 degrees about X (which takes +Y to +Z);
    B 5 cm along A's +Y; C 2 cm along the root's +X.
    """
    parents = np.array([-1, 0, 1, 0])
    local_pos = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 10.0], [0.0, 5.0, 0.0], [2.0, 0.0, 0.0]])
    local_rot = np.stack([quat.from_angle_axis(np.pi / 2, Y), quat.from_angle_axis(np.pi / 2, X),
                          quat.identity(), quat.identity()])
    # By hand: A = root + Ry90 (0, 0, 10) = (1, 2, 3) + (10, 0, 0);
    # B = A + Ry90 Rx90 (0, 5, 0) = A + Ry90 (0, 0, 5) = A + (5, 0, 0);
    # C = root + Ry90 (2, 0, 0) = (1, 2, 3) + (0, 0, -2).
    expected = np.array([[1.0, 2.0, 3.0], [11.0, 2.0, 3.0], [16.0, 2.0, 3.0], [1.0, 2.0, 1.0]])
    return local_rot, local_pos, parents, expected


def test_forward_kinematics_hand_built_pose():
    local_rot, local_pos, parents, expected = hand_pose()
    g_rot, g_pos = skeleton.forward_kinematics(local_rot, local_pos, parents)
    np.testing.assert_allclose(g_pos, expected, atol=1e-12)
    # Global rotations: B carries both quarter turns, C only the root's.
    ry = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # 90 degrees about Y
    rx = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # 90 degrees about X
    np.testing.assert_allclose(quat.to_matrix(g_rot[0]), ry, atol=1e-12)
    np.testing.assert_allclose(quat.to_matrix(g_rot[2]), ry @ rx, atol=1e-12)
    np.testing.assert_allclose(quat.to_matrix(g_rot[3]), ry, atol=1e-12)
    # B's own +Y axis points along world +X (Rx90 takes Y to Z, Ry90 takes Z to X).
    np.testing.assert_allclose(quat.rotate(g_rot[2], Y), X, atol=1e-12)
    np.testing.assert_allclose(skeleton.global_positions(local_rot, local_pos, parents), expected, atol=1e-12)


def test_forward_kinematics_broadcasts_over_frames():
    local_rot, local_pos, parents, expected = hand_pose()
    F = 7
    rot = np.broadcast_to(local_rot, (F, 4, 4)).copy()
    pos = np.broadcast_to(local_pos, (F, 4, 3)).copy()
    shift = np.arange(F)[:, None] * np.array([1.0, 0.0, -2.0])
    pos[:, 0] += shift
    g_rot, g_pos = skeleton.forward_kinematics(rot[None], pos[None], parents)
    assert g_rot.shape == (1, F, 4, 4) and g_pos.shape == (1, F, 4, 3)
    np.testing.assert_allclose(g_pos[0], expected[None] + shift[:, None], atol=1e-12)
    # Offsets shared by all frames (J, 3) broadcast against (F, J, 4) rotations.
    g_pos2 = skeleton.global_positions(rot, local_pos, parents)
    np.testing.assert_allclose(g_pos2, np.broadcast_to(expected, (F, 4, 3)), atol=1e-12)


def test_forward_kinematics_matches_matrix_chain_on_a_sample_clip(sample_clips):
    """FK by quaternions against FK by 4x4 homogeneous matrices (independent of quat.rotate/mul)."""
    m = bvh.load(sample_clips[0])
    rot, pos = m.rotations[::10], m.positions[::10]
    _, g_pos = skeleton.forward_kinematics(rot, pos, m.parents)
    local = np.zeros(rot.shape[:-1] + (4, 4))
    local[..., :3, :3] = quat.to_matrix(rot)
    local[..., :3, 3] = pos
    local[..., 3, 3] = 1.0
    world = [local[:, 0]]
    for j in range(1, len(m.parents)):
        world.append(world[m.parents[j]] @ local[:, j])
    world = np.stack(world, axis=1)
    np.testing.assert_allclose(g_pos, world[..., :3, 3], atol=1e-9)


@given(st.floats(-np.pi, np.pi), st.floats(-1.4, 1.4))
def test_heading_of_rotation_about_y_is_its_angle(a, tilt):
    q = quat.from_angle_axis(a, Y)
    assert abs(wrap(skeleton.heading_angle(q) - a)) < 1e-9
    assert min(np.linalg.norm(skeleton.heading(q) - q), np.linalg.norm(skeleton.heading(q) + q)) < 1e-9
    # Pitching forward or back (about the local X axis) does not change the heading.
    tilted = quat.mul(q, quat.from_angle_axis(tilt, X))
    assert abs(wrap(skeleton.heading_angle(tilted) - a)) < 1e-9


@given(st.tuples(*[st.floats(-1, 1)] * 4).map(np.array).filter(lambda q: np.linalg.norm(q) > 1e-3))
def test_remove_heading_faces_forward(q):
    q = q / np.linalg.norm(q)
    f = quat.rotate(q, skeleton.FORWARD)
    if np.hypot(f[0], f[2]) < skeleton.STEEP:
        return  # forward axis steep: the heading leans on the up axis (test_heading_is_continuous_through_vertical)
    r = skeleton.remove_heading(q)
    fr = quat.rotate(r, skeleton.FORWARD)
    assert abs(fr[0]) < 1e-9 and fr[2] > 0.0, "forward axis must project onto +Z"
    np.testing.assert_allclose(fr[1], f[1], atol=1e-9)  # the pitch is kept
    # heading * remove_heading = the rotation; the heading is a rotation about Y.
    h = skeleton.heading(q)
    np.testing.assert_allclose(h[[1, 3]], 0.0, atol=1e-15)
    assert min(np.linalg.norm(quat.mul(h, r) - q), np.linalg.norm(quat.mul(h, r) + q)) < 1e-9
    assert abs(skeleton.heading_angle(r)) < 1e-9


def test_heading_by_hand_and_batched():
    # Facing +X is a heading of +90 degrees (about +Y, +Z turns to +X).
    angles = np.array([0.0, np.pi / 2, -np.pi / 2, 3.0])
    q = quat.from_angle_axis(angles, Y)
    np.testing.assert_allclose(skeleton.heading_angle(q), angles, atol=1e-12)
    np.testing.assert_allclose(quat.rotate(q[1], skeleton.FORWARD), X, atol=1e-12)
    assert skeleton.heading(q.reshape(2, 2, 4)).shape == (2, 2, 4)


def test_forward_kinematics_rejects_bad_skeletons():
    local_rot, local_pos, parents, _ = hand_pose()
    with pytest.raises(ValueError, match="parents"):
        skeleton.forward_kinematics(local_rot, local_pos, np.array([-1, 0, 1]))
    with pytest.raises(ValueError, match="parent"):
        skeleton.forward_kinematics(local_rot, local_pos, np.array([-1, 2, 0, 0]))


def test_ancestors_and_connected_subtree():
    # 0 root; 1 static under the root; 2, 3 under 1; 4 under 3; 5 under the root; 6 under 5.
    parents = np.array([-1, 0, 1, 1, 3, 0, 6 - 1])
    assert skeleton.ancestors(parents, 4) == [3, 1, 0] and skeleton.ancestors(parents, 0) == []
    # 2 and 4 meet at 1: the subtree is 1, 2, 3, 4 (3 joins as the link to 4), nothing above 1.
    assert skeleton.connected(parents, [4, 2]) == [1, 2, 3, 4]
    # 4 and 6 meet at the root: 5 links 6, 1 and 3 link 4.
    assert skeleton.connected(parents, [6, 4]) == [0, 1, 3, 4, 5, 6]
    assert skeleton.connected(parents, [4]) == [4] and skeleton.connected(parents, []) == []


CYCLE = [-1, 3, 1, 2, 0, 4, 5]  # 1 -> 3 -> 2 -> 1
TREE = [-1, 0, 1, 2, 0, 4, 5]


@pytest.mark.parametrize("parents, joint", [
    (CYCLE, 1), (TREE[::-1], 0), ([-1, 0, -1], 2), ([0, 0], 0), ([-1, 1], 1), ([-1, 5], 1),
], ids=["cycle", "reversed", "second root", "no root", "own parent", "outside"])
def test_check_parents_refuses_what_is_no_tree_stored_parents_first(parents, joint):
    """Finding 6: a cycle made every walk up the tree (feet.find_feet, feet.plant) loop forever."""
    with pytest.raises(ValueError, match=rf"^where: parents do not form a tree .* joint {joint} has parent "):
        skeleton.check_parents(parents, "where")
    with pytest.raises(ValueError, match="parents do not form a tree"):
        skeleton.forward_kinematics(quat.identity((len(parents),)), np.zeros((len(parents), 3)), parents)
    with pytest.raises(ValueError, match=r"^parents: expected \(J,\) integer parent indices"):
        skeleton.check_parents(np.array(parents, float))
    assert skeleton.check_parents(TREE).tolist() == TREE and skeleton.check_parents([]).tolist() == []


def test_ancestors_and_connected_refuse_a_cycle(raised_within):
    for f in (lambda: skeleton.ancestors(np.array(CYCLE), 2), lambda: skeleton.connected(CYCLE, [2, 6])):
        e = raised_within(f)
        assert isinstance(e, ValueError) and "parents do not form a tree" in str(e), e
    assert skeleton.connected(TREE, [3, 6]) == list(range(7))


def test_heading_is_continuous_through_vertical():
    """Issue 14 item 12: a root facing straight down (or up) used to spin its heading on a
    1e-12 change; now a tiny change of the rotation makes a tiny change of the heading,
    and lying face down the character faces where its head points."""
    down = quat.from_angle_axis(np.pi / 2, np.array([1.0, 0.0, 0.0]))  # +Z forward -> -Y: face down, head along +Z
    assert abs(skeleton.heading_angle(down)) < 1e-9
    rng = np.random.default_rng(0)
    for base in (down, quat.from_angle_axis(-np.pi / 2, np.array([1.0, 0.0, 0.0])),
                 quat.mul(quat.from_angle_axis(1.0, skeleton.UP), down)):
        a0 = skeleton.heading_angle(base)
        for _ in range(50):
            axis = rng.normal(size=3)
            tiny = quat.from_angle_axis(1e-9, axis / np.linalg.norm(axis))
            a = skeleton.heading_angle(quat.mul(tiny, base))
            assert abs(np.angle(np.exp(1j * (a - a0)))) < 1e-6
        # and across the whole steep cap: a small turn, a small change
        for angle in np.linspace(-0.5, 0.5, 41):
            tilt = quat.from_angle_axis(angle, np.array([1.0, 0.0, 0.0]))
            b = skeleton.heading_angle(quat.mul(tilt, base))
            c = skeleton.heading_angle(quat.mul(quat.from_angle_axis(angle + 1e-6, np.array([1.0, 0.0, 0.0])), base))
            assert abs(np.angle(np.exp(1j * (b - c)))) < 1e-4
