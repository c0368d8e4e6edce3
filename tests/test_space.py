"""Model space (qtg_runtime.space): relativising windows and putting them back in
the world reproduces the source clip's joint positions, computed by forward
kinematics on the full BVH skeleton; sign conventions; pose vectors."""

import numpy as np
import pytest

from qtg_runtime import bvh, quat, skeleton, space

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

L = 34


def model_arrays(motion):
    """The model's view of a BVH clip, built here from the full-skeleton FK: root
    (Hips) global position and rotation, the other 20 joints' local rotations; the
    model skeleton drops joint_Root. Returns (root_pos (F,3), rot (F,21,4), idx,
    offsets (21,3), parents (21,), full global positions (F,22,3))."""
    g_rot, g_pos = skeleton.forward_kinematics(motion.rotations, motion.positions, motion.parents)
    hips = motion.index("Hips")
    idx = [j for j in range(len(motion.names)) if j != motion.index("joint_Root")]
    assert idx[0] == hips
    parents = np.array([-1] + [idx.index(motion.parents[j]) for j in idx[1:]])
    rot = motion.rotations[:, idx].copy()
    rot[:, 0] = g_rot[:, hips]
    return g_pos[:, hips], rot, idx, motion.offsets[idx], parents, g_pos


def windows_of(x, starts):
    return np.stack([x[s:s + L] for s in starts])


@pytest.fixture(scope="module")
def clip(sample_clips):
    return bvh.load(next(p for p in sample_clips if "_walk-turn-left_" in p.name))  # the heading changes


def random_unit(rng, shape):
    q = rng.normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_model_skeleton_assumptions(clip):
    # Only the root and Hips carry position channels; every other joint sits at its offset.
    for j, chans in enumerate(clip.channels):
        if any(c.endswith("position") for c in chans):
            assert clip.names[j] in ("joint_Root", "Hips")
        else:
            np.testing.assert_array_equal(clip.positions[:, j], np.broadcast_to(clip.offsets[j], clip.positions[:, j].shape))


def test_relativise_then_to_world_reproduces_global_positions(clip):
    root_pos, rot, idx, offsets, parents, full = model_arrays(clip)
    starts = np.arange(0, clip.frames - L + 1, 7)
    pos_w, rot_w = windows_of(root_pos, starts), windows_of(rot, starts)
    expect = windows_of(full, starts)[:, :, idx]  # (N, L, 21, 3): FK on the 22-joint BVH skeleton

    pos, r, origin, heading = space.relativise(pos_w, rot_w)
    assert pos.shape == pos_w.shape and r.shape == rot_w.shape
    assert origin.shape == (len(starts), 3) and heading.shape == (len(starts), 4)
    back_pos, back_rot = space.to_world(pos, r, origin, heading)
    got = space.global_positions(back_pos, back_rot, offsets, parents)
    np.testing.assert_allclose(got, expect, atol=1e-4)
    # The world rotations come back too (up to sign).
    d = np.abs(np.sum(back_rot * rot_w, axis=-1))
    np.testing.assert_allclose(d, 1.0, atol=1e-9)


def test_relativised_first_frame(clip):
    root_pos, rot, *_ = model_arrays(clip)
    starts = np.arange(0, clip.frames - L + 1, 5)
    pos_w, rot_w = windows_of(root_pos, starts), windows_of(rot, starts)
    pos, r, origin, heading = space.relativise(pos_w, rot_w)
    np.testing.assert_allclose(pos[:, 0, [0, 2]], 0.0, atol=1e-9)  # root over the origin
    np.testing.assert_allclose(pos[:, 0, 1], pos_w[:, 0, 1], atol=1e-9)  # height kept
    np.testing.assert_allclose(skeleton.heading_angle(r[:, 0, 0]), 0.0, atol=1e-9)  # facing +Z
    f = quat.rotate(r[:, 0, 0], np.array([0.0, 0.0, 1.0]))
    assert np.all(f[:, 2] > 0.0)
    np.testing.assert_allclose(f[:, 0], 0.0, atol=1e-9)
    # origin: the ground point under the first root; heading: about +Y only.
    np.testing.assert_allclose(origin, pos_w[:, 0] * [1.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(heading[:, [1, 3]], 0.0, atol=1e-15)
    # Heading as an angle: the yaw of the root's forward axis, by hand.
    fw = quat.rotate(rot_w[:, 0, 0], np.array([0.0, 0.0, 1.0]))
    yaw = np.arctan2(fw[:, 0], fw[:, 2])
    by_hand = np.stack([np.cos(yaw / 2), 0 * yaw, np.sin(yaw / 2), 0 * yaw], -1)
    np.testing.assert_allclose(np.abs(np.sum(heading * by_hand, -1)), 1.0, atol=1e-12)
    assert np.ptp(yaw) > 0.5  # the clip turns: the windows have different headings
    # Local joint rotations are untouched (up to sign).
    np.testing.assert_allclose(np.abs(np.sum(r[..., 1:, :] * rot_w[..., 1:, :], -1)), 1.0, atol=1e-12)


def test_relativise_signs(clip):
    root_pos, rot, *_ = model_arrays(clip)
    _, r, _, _ = space.relativise(windows_of(root_pos, [0, 40]), windows_of(rot, [0, 40]))
    assert np.all(r[:, 0, :, 0] >= 0.0)  # w >= 0 on the first frame
    past = r[:, :-space.TARGET]
    assert np.all(np.sum(past[:, 1:] * past[:, :-1], -1) >= 0.0)  # continuous through the transition
    target = r[:, -space.TARGET:]
    assert np.all(np.sum(target[:, :1] * r[:, space.PAST - 1:space.PAST], -1) >= 0.0)  # target near the last past frame


def test_relativise_is_sign_invariant(clip):
    rng = np.random.default_rng(1)
    root_pos, rot, *_ = model_arrays(clip)
    pos_w, rot_w = windows_of(root_pos, [0, 33, 60]), windows_of(rot, [0, 33, 60])
    flips = rng.choice([-1.0, 1.0], size=rot_w.shape[:-1] + (1,))
    a = space.relativise(pos_w, rot_w)
    b = space.relativise(pos_w, rot_w * flips)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, atol=1e-12)


@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 6), st.integers(1, 4))
def test_canonical_signs_ignores_input_signs(seed, F, J):
    rng = np.random.default_rng(seed)
    q = random_unit(rng, (3, F, J))
    flips = rng.choice([-1.0, 1.0], size=(3, F, J, 1))
    a = space.canonical_signs(q)
    np.testing.assert_array_equal(a, space.canonical_signs(q * flips))
    assert np.all((a == q).all(-1) | (a == -q).all(-1))  # same rotations
    assert np.all(a[:, 0, :, 0] >= 0.0)
    assert np.all(np.sum(a[:, 1:] * a[:, :-1], -1) >= 0.0)


@given(st.integers(0, 2 ** 32 - 1))
def test_to_local_to_world_inverse(seed):
    rng = np.random.default_rng(seed)
    pos = rng.normal(scale=100.0, size=(2, 5, 3))
    rot = random_unit(rng, (2, 5, 4))
    origin = rng.normal(scale=100.0, size=(2, 3)) * [1.0, 0.0, 1.0]
    yaw = rng.uniform(-np.pi, np.pi, size=2)
    heading = quat.from_angle_axis(yaw, np.array([0.0, 1.0, 0.0]))
    lp, lr = space.to_local(pos, rot, origin, heading)
    # By hand: subtract the origin, turn by -yaw about +Y.
    d = pos - origin[:, None]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    np.testing.assert_allclose(lp, np.stack([c * d[..., 0] - s * d[..., 2], d[..., 1], s * d[..., 0] + c * d[..., 2]], -1), atol=1e-9)
    np.testing.assert_array_equal(lr[..., 1:, :], rot[..., 1:, :])
    wp, wr = space.to_world(lp, lr, origin, heading)
    np.testing.assert_allclose(wp, pos, atol=1e-9)
    np.testing.assert_allclose(wr, rot, atol=1e-12)


@given(hnp.arrays(np.float64, (2, 3, 3 + 4 * 21), elements=st.floats(-10, 10, allow_nan=False, width=64)))
def test_pack_unpack(pose):
    pos, rot = space.unpack(pose)
    assert pos.shape == (2, 3, 3) and rot.shape == (2, 3, 21, 4)
    np.testing.assert_array_equal(pos, pose[..., :3])
    np.testing.assert_array_equal(rot[..., 2, :], pose[..., 3 + 8:3 + 12])
    np.testing.assert_array_equal(space.pack(pos, rot), pose)


def test_global_positions_by_hand():
    # Root at (1, 2, 3) turned 90 degrees about +Y; one child 10 cm along +Z of it.
    root_rot = quat.from_angle_axis(np.pi / 2, np.array([0.0, 1.0, 0.0]))
    rot = np.stack([root_rot, quat.identity()])
    got = space.global_positions(np.array([1.0, 2.0, 3.0]), rot, np.array([[0.0, 0, 0], [0, 0, 10.0]]), np.array([-1, 0]))
    np.testing.assert_allclose(got, [[1.0, 2.0, 3.0], [11.0, 2.0, 3.0]], atol=1e-12)


def test_cache_windows_back_in_the_world_match_full_skeleton_fk(sample_cache, sample_clips):
    """Windows of the prepared cache (float32, 21 model joints) relativised, put back with
    to_world and posed on the cache's model skeleton give the joint positions of forward
    kinematics on the full 22-joint BVH skeleton, within 1e-4 cm, for every window of
    every sample clip."""
    from qtg_export import dataset

    ds = dataset.load(sample_cache)
    by_name = {p.name: p for p in sample_clips}
    assert sorted(ds.names) == sorted(by_name)
    every = ds.window_index(None, stride=1)
    for i, name in enumerate(ds.names):
        m = bvh.load(by_name[name])
        _, full = skeleton.forward_kinematics(m.rotations, m.positions, m.parents)  # (F, 22, 3)
        idx = [m.index(n) for n in ds.joint_names]
        index = every[every[:, 0] == i]
        assert len(index) == m.frames - L + 1
        pos_w, rot_w = ds.world_windows(index)
        pos, rot, origin, heading = space.relativise(pos_w, rot_w)
        np.testing.assert_allclose(pos[:, 0, [0, 2]], 0.0, atol=1e-9)
        np.testing.assert_allclose(skeleton.heading_angle(rot[:, 0, 0]), 0.0, atol=1e-9)
        back_pos, back_rot = space.to_world(pos, rot, origin, heading)
        got = space.global_positions(back_pos, back_rot, ds.offsets, ds.parents)
        expect = full[index[:, 1][:, None] + np.arange(L)][:, :, idx]
        np.testing.assert_allclose(got, expect, atol=1e-4, err_msg=name)
