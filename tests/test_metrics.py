"""Each metric on a case whose value can be worked out by hand."""

import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from qtg_runtime import metrics, quat


def test_mpjpe_hand_case():
    true = np.zeros((1, 2, 2, 3))  # 1 sequence, 2 frames, 2 joints
    pred = true.copy()
    pred[0, 0, 0] = (3.0, 4.0, 0.0)  # frame 0: joint 0 off by 5 cm, joint 1 exact
    pred[0, 1, :] = (0.0, 0.0, 2.0)  # frame 1: both off by 2 cm
    np.testing.assert_allclose(metrics.mpjpe_cm(pred, true), [[2.5, 2.0]])
    np.testing.assert_allclose(metrics.mpjpe_cm(pred, true, joints=[1]), [[0.0, 2.0]])
    np.testing.assert_allclose(metrics.joint_errors(pred, true), [[[5.0, 0.0], [2.0, 2.0]]])


def test_mae_hand_case():
    true = np.zeros((2, 4))
    pred = np.array([[1.0, -1.0, 0.0, 2.0], [0.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(metrics.mae(pred, true), [1.0, 0.0])


def test_l2q_hand_case():
    # One joint turned theta about X against the identity: |(cos(t/2) - 1, sin(t/2), 0, 0)|
    # = sqrt(2 - 2 cos(theta / 2)); a second joint exact but of the opposite sign: 0.
    theta = 1.0
    true = np.tile(quat.identity(), (1, 1, 2, 1))
    pred = true.copy()
    pred[0, 0, 0] = [math.cos(theta / 2), math.sin(theta / 2), 0, 0]
    pred[0, 0, 1] = -true[0, 0, 1]
    assert metrics.l2q(pred, true)[0, 0] == pytest.approx(math.sqrt(2 - 2 * math.cos(theta / 2)))
    # Two joints each off the same way: the norm over both, sqrt(2) times one.
    pred[0, 0, 1] = pred[0, 0, 0]
    assert metrics.l2q(pred, true)[0, 0] == pytest.approx(math.sqrt(2) * math.sqrt(2 - 2 * math.cos(theta / 2)))


def test_l2p_hand_case():
    true = np.zeros((1, 1, 2, 3))
    pred = true.copy()
    pred[..., 0] = 2.0  # both joints 2 cm off along x
    std = np.array([[2.0, 1.0, 1.0], [4.0, 1.0, 1.0]])
    mean = np.full((2, 3), 7.0)
    # normalised differences 1 and 0.5: sqrt(1 + 0.25)
    assert metrics.l2p(pred, true, mean, std)[0, 0] == pytest.approx(math.sqrt(1.25))
    with pytest.raises(ValueError, match="std"):
        metrics.l2p(pred, true, mean, np.ones(5))


def test_position_stats():
    pos = np.zeros((2, 2, 1, 3))
    pos[0, :, 0, 0] = [1.0, 3.0]
    pos[1, :, 0, 0] = [5.0, 7.0]
    mean, std = metrics.position_stats(pos)
    np.testing.assert_allclose(mean, [[4.0, 0.0, 0.0]])
    np.testing.assert_allclose(std, [[math.sqrt(5.0), 0.0, 0.0]])  # values 1 3 5 7 around 4


def test_npss_hand_case():
    # T = 2: the real FFT of (a, b) is (a + b, a - b). truth (1, 1): power (4, 0), cdf (1, 1);
    # prediction (1, -1): power (0, 4), cdf (0, 1); EMD |0 - 1| + |1 - 1| = 1.
    true = np.array([[[1.0], [1.0]]])
    assert metrics.npss(np.array([[[1.0], [-1.0]]]), true) == pytest.approx(1.0)
    assert metrics.npss(2 * true, true) == pytest.approx(0.0)  # the spectrum is normalised
    # Weighted by the true total power: a second feature with 4x the power and a perfect
    # prediction: (1 * 4 + 0 * 16) / 20 = 0.2.
    true2 = np.array([[[1.0, 2.0], [1.0, 2.0]]])
    pred2 = np.array([[[1.0, 2.0], [-1.0, 2.0]]])
    assert metrics.npss(pred2, true2) == pytest.approx(0.2)
    # A feature with no true power has no weight.
    true3 = np.array([[[1.0, 0.0], [1.0, 0.0]]])
    pred3 = np.array([[[1.0, 5.0], [-1.0, 1.0]]])
    assert metrics.npss(pred3, true3) == pytest.approx(1.0)


@given(st.integers(0, 10_000))
def test_npss_is_zero_for_identical_sequences(seed):
    x = np.random.default_rng(seed).normal(size=(3, 8, 5))
    assert metrics.npss(x, x) == pytest.approx(0.0, abs=1e-12)


def test_npss_accepts_quaternion_shapes():
    rng = np.random.default_rng(1)
    q = quat.normalize(rng.normal(size=(2, 6, 3, 4)))
    assert metrics.npss(q, q) == pytest.approx(0.0, abs=1e-12)
    assert metrics.npss(q, q.reshape(2, 6, 12)[..., ::-1].reshape(2, 6, 3, 4)) > 0


def foot_track():
    """One foot joint (index 1 of 2): 5 steps sliding 3 cm/frame on the floor, then 3
    steps 10 cm/frame at 20 cm up."""
    pos = np.zeros((9, 2, 3))
    pos[:, 0, 1] = 90.0  # the other joint, high up
    x = np.concatenate([np.arange(6) * 3.0, 15 + np.arange(1, 4) * 10.0])
    pos[:, 1, 0] = x
    pos[:, 1, 1] = [4.0] * 6 + [24.0] * 3
    return pos


def test_foot_skate_hand_case():
    pos = foot_track()
    floor = metrics.floor_heights(pos, [1], percentile=0)
    np.testing.assert_allclose(floor, [4.0])
    speed, ratio = metrics.foot_skate_cm(pos, [1], floor, height=2.0, speed=1.0)
    assert speed == pytest.approx(3.0)  # the 5 contact steps, 3 cm each; flying steps excluded
    assert ratio == pytest.approx(1.0)
    speed, ratio = metrics.foot_skate_cm(pos, [1], floor, height=2.0, speed=5.0)
    assert ratio == 0.0
    contact, v = metrics.foot_contacts(pos, [1], floor, 2.0)
    assert contact[:, 0].tolist() == [True] * 5 + [False] * 3
    np.testing.assert_allclose(v[:, 0], [3.0] * 5 + [10.0] * 3)
    # Vertical motion is not skating: lift-off in place.
    still = np.zeros((4, 1, 3))
    still[:, 0, 1] = [0.0, 0.5, 1.0, 1.5]
    assert metrics.foot_skate_cm(still, [0], [0.0], height=2.0)[0] == 0.0
    # No contact at all: NaN.
    assert math.isnan(metrics.foot_skate_cm(pos, [0], [0.0])[0])


def test_feet_in_windows_hand_case():
    """A leg of two 10 cm bones under a root 20 cm up, sliding 0.5 cm/frame in the truth; the
    candidate's 4 transition frames are the truth's moved 3 cm along x."""
    offsets = np.array([[0.0, 0.0, 0.0], [0.0, -10.0, 0.0], [0.0, -10.0, 0.0]])
    parents = np.array([-1, 0, 1])
    F = 2 + 4 + 2
    R = np.zeros((1, F, 3))
    R[0, :, 0] = 0.5 * np.arange(F)
    R[0, :, 1] = 20.0
    Q = np.zeros((1, F, 3, 4))
    Q[..., 0] = 1.0
    moved = R[:, 2:-2] + [3.0, 0.0, 0.0]
    found = metrics.feet_in_windows(R, Q, {"moved": (moved, Q[:, 2:-2])}, offsets, parents, [2])
    assert list(found) == ["truth", "moved"]
    assert found["truth"]["positions"].shape == (1, F, 3, 3)
    np.testing.assert_allclose(found["moved"]["positions"][0, 2:-2, 2, 0], R[0, 2:-2, 0] + 3.0)
    assert found["truth"]["skate_cm"] == pytest.approx(0.5)
    assert found["truth"]["mpjpe_cm"] == 0.0
    # Skate over the last past frame and the transition: steps of 3.5, 0.5, 0.5, 0.5 cm.
    assert found["moved"]["skate_cm"] == pytest.approx(1.25)
    assert found["moved"]["skate_ratio"] == pytest.approx(2.5)
    assert found["moved"]["skate_fraction"] == pytest.approx(0.25)  # one of 4 steps over 1 cm
    assert found["moved"]["mpjpe_cm"] == pytest.approx(3.0)


def test_seam_jumps_hand_cases():
    k = np.arange(8, dtype=float)  # frames: 2 past, 4 generated, 2 target
    pos = np.zeros((8, 1, 3))
    pos[:, 0, 0] = k * k  # constant acceleration 2 cm/frame^2
    j = metrics.seam_jumps(pos)
    assert j["velocity_start"] == pytest.approx(2.0) and j["velocity_end"] == pytest.approx(2.0)
    assert j["acceleration_start"] == pytest.approx(0.0) and j["acceleration_end"] == pytest.approx(0.0)
    pos[:, 0, 0] = 3.0 * k  # constant velocity
    j = metrics.seam_jumps(pos)
    assert all(v == pytest.approx(0.0) for v in j.values())
    # A pop of 10 cm onto the target frames: the end velocity jump is 10, the start one 0.
    pos[6:, 0, 0] += 10.0
    j = metrics.seam_jumps(pos)
    assert j["velocity_start"] == pytest.approx(0.0)
    assert j["velocity_end"] == pytest.approx(10.0)  # (x7 - x6) - (x6 - x5) = 3 - 13
    assert j["acceleration_end"] == pytest.approx(20.0)  # x7 - 3 x6 + 3 x5 - x4
    # Averaged over joints, batched.
    two = np.stack([pos[:, 0], np.zeros((8, 3))], axis=1)[None].repeat(3, axis=0)
    assert metrics.seam_jumps(two)["velocity_end"].shape == (3,)
    assert metrics.seam_jumps(two)["velocity_end"][0] == pytest.approx(5.0)


def test_shape_errors():
    with pytest.raises(ValueError, match="differs"):
        metrics.mpjpe_cm(np.zeros((2, 3, 3)), np.zeros((2, 4, 3)))
    with pytest.raises(ValueError, match=r"\(\.\.\., T, J, 3\)"):
        metrics.mpjpe_cm(np.zeros((2, 3, 4)), np.zeros((2, 3, 4)))
    with pytest.raises(ValueError, match="quaternions"):
        metrics.l2q(np.zeros((2, 3, 3)), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="npss"):
        metrics.npss(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="seam_jumps"):
        metrics.seam_jumps(np.zeros((5, 1, 3)))

