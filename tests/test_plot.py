"""export/plot.py: views, still frames, exact-scale panels, valid PNG and GIF files."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

pytest.importorskip("matplotlib")
PIL = pytest.importorskip("PIL")

from qtg_export import plot  # noqa: E402

PHASES = ["past"] * 2 + ["generated"] * 30 + ["target"] * 2


def test_still_frames_of_the_paper_layout():
    # Last past frame, every 5th generated frame centred in 2..31, first target frame.
    assert plot.still_frames(PHASES, 5) == [1, 4, 9, 14, 19, 24, 29, 32]
    assert plot.still_frames(PHASES, 1) == list(range(1, 33))
    assert plot.still_frames(PHASES, 30) == [1, 16, 32]


@given(st.floats(-np.pi, np.pi), st.floats(20.0, 500.0))
def test_path_axes_follow_the_path_and_left_is_left(heading, distance):
    # A character walking with heading h (turned h about +Y from facing +Z) has its left
    # at heading h + 90 degrees; the views put 'along' right and 'left' up the page.
    d = np.array([np.sin(heading), 0.0, np.cos(heading)])
    pos = np.zeros((5, 3, 3))
    pos[:, 0] = np.linspace(0.0, distance, 5)[:, None] * d + np.array([3.0, 90.0, -7.0])
    along, left = plot.path_axes(pos)
    assert np.allclose(along, d, atol=1e-9)
    assert np.allclose(left, [np.sin(heading + np.pi / 2), 0.0, np.cos(heading + np.pi / 2)], atol=1e-9)


def test_path_axes_of_a_character_standing_still():
    pos = np.zeros((4, 2, 3))
    along, left = plot.path_axes(pos)
    assert np.allclose(along, [0, 0, 1]) and np.allclose(left, [1, 0, 0])


def test_project():
    along, left = np.array([1.0, 0, 0]), np.array([0, 0, -1.0])
    side, top = plot.project(np.array([[4.0, 5.0, 6.0]]), along, left, np.array([1.0, 0.0, 1.0]))
    assert np.allclose(side, [[3.0, 5.0]]) and np.allclose(top, [[3.0, -5.0]])


@pytest.mark.parametrize("span, rows, expect_stacked", [
    (120.0, 1, False), (120.0, 2, False), (225.0, 2, False), (400.0, 1, True), (600.0, 2, True), (400.0, 2, None)])
def test_panels_share_one_scale(span, rows, expect_stacked):
    # Short paths: side and top views beside each other; long ones: stacked.
    L = dict(x=(0.0, span), side=(-5.0, 150.0), top=(-40.0, 40.0))
    (W, H), rects, stacked = plot._panels(rows, L)
    assert expect_stacked is None or stacked == expect_stacked
    assert 9.0 - 1e-9 <= W <= 14.0 + 1e-9 and H <= 11.0 + 1e-9
    scales = []
    for (r, k), (x, y, w, h) in rects.items():
        assert 0.0 <= x and x + w <= 1.0 + 1e-9 and 0.0 <= y and y + h <= 1.0 + 1e-9
        cm = L["side"] if k == 0 else L["top"]
        scales += [w * W / span, h * H / (cm[1] - cm[0])]
    assert np.allclose(scales, scales[0])
    assert len(rects) == 2 * rows


def _walker(F=34, J=3, speed=4.0):
    """A stick figure of 3 joints (hips, head, foot) walking along +X."""
    pos = np.zeros((F, J, 3))
    pos[:, 0] = np.stack([np.arange(F) * speed, np.full(F, 90.0), np.zeros(F)], -1)
    pos[:, 1] = pos[:, 0] + [0.0, 60.0, 0.0]
    pos[:, 2] = pos[:, 0] + np.stack([10 * np.sin(np.arange(F) / 3), np.full(F, -88.0), np.zeros(F)], -1)
    return pos


def test_frame_numbers_never_overlap():
    assert list(plot.labelled([1, 4, 9, 14], [0.0, 10.0, 20.0, 30.0], 2.0)) == [1, 4, 9, 14]  # walking
    assert list(plot.labelled([1, 4, 9, 14], [0.0, 0.5, 1.0, 0.2], 2.0)) == [1]  # standing still
    assert list(plot.labelled([1, 4, 9], [0.0, 1.0, 2.5], 2.0)) == [1, 9]


def test_strip_writes_a_png(tmp_path):
    from PIL import Image

    path = tmp_path / "s.png"
    plot.strip(path, [("generated", _walker()), ("ground truth", _walker(speed=4.5))], [-1, 0, 0], PHASES, title="t")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size[0] > 500 and im.size[1] > 300


def test_animate_writes_a_looping_gif(tmp_path):
    from PIL import Image

    path = tmp_path / "a.gif"
    plot.animate(path, [("generated", _walker())], [-1, 0, 0], PHASES, fps=30.0)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 34 and im.info.get("loop") == 0
        durations = []
        for i in range(im.n_frames):
            im.seek(i)
            durations.append(im.info["duration"])
    assert durations[0] > durations[1] and durations[-1] > durations[-2]  # first and last frames held
    assert not list(tmp_path.glob(".tmp-*"))
