"""The runtime's shared argument checks (qtg_runtime.validate, files.path_of) on their own."""

import os
import pathlib
import warnings

import numpy as np
import pytest

from qtg_runtime import files, validate


def roots(*frames):
    """One context's roots ``(1, 4, 3)``: the first past frame at (10, 90, -20), the others offset by ``frames``."""
    first = np.array([10.0, 90.0, -20.0])
    return np.array([[first] + [first + f for f in frames]])


@pytest.mark.parametrize("offsets, message", [
    (([0, 0, 0], [0, 0, 999_000.0], [0, 0, 0]), None),
    (([0, 0, 0], [0, 0, 1_000_100.0], [0, 0, 0]), r"^target_root: frame 0 is 1e\+06 cm"),
    (([7.1e5, 0, 7.1e5], [0, 0, 0], [0, 0, 0]), r"^past_root: frame 1 is 1e\+06 cm"),  # each component within
    (([0, 0, 0], [0, 0, 0], [0, 1e6, 0]), r"^target_root: frame 1 is 1e\+06 cm"),  # the height counts
    (([0, 0, 0], [0, 0, 0], [-1.7e308, 0, 1.7e308]), r"^target_root: frame 1 is inf cm"),  # beyond float64
    (([0, 0, 0], [1e200, 0, 0], [0, 0, 0]), r"^target_root: frame 0 is 1e\+200 cm"),
])
def test_check_distance(offsets, message):
    """The one distance rule of the model and the baselines (finding 28): Euclidean, from the
    first past frame's ground point, with no overflow warning whatever the roots."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        if message is None:
            validate.check_distance(roots(*offsets), ())
        else:
            with pytest.raises(ValueError, match=message):
                validate.check_distance(roots(*offsets), ())
    if message:
        batch = np.concatenate([roots([0, 0, 0], [0, 0, 0], [0, 0, 0]), roots(*offsets)])[[0, 1, 0, 0]]
        with pytest.raises(ValueError, match=r", batch item \(0, 1\) is "):
            validate.check_distance(batch, (2, 2))
    validate.check_distance(np.zeros((0, 4, 3)), (0,))


def test_as_array_names_what_is_no_array():
    with pytest.raises(ValueError, match=r"^past_rot: not an array of numbers \(setting an array element"):
        validate.as_array("past_rot", [[1.0, 2.0], [3.0]])
    assert validate.as_array("x", [[1, 2]]).shape == (1, 2)


def test_scalar_kinds():
    for x in (3, np.int64(3), np.uint8(3)):
        assert validate.is_whole(x) and validate.is_number(x)
    for x in (3.0, np.float32(3.5), np.nan):
        assert validate.is_number(x) and not validate.is_whole(x)
    for x in (True, np.bool_(False), "3", None, [3], np.array(3), 3j):
        assert not validate.is_number(x) and not validate.is_whole(x)
    assert validate.check_length(0, "blend", lo=0) == 0
    with pytest.raises(ValueError, match="^blend must be a whole number of frames from 0 to 10000, not -1$"):
        validate.check_length(-1, "blend", lo=0)


def test_path_of(tmp_path):
    path = tmp_path / "a.npz"
    for p in (path, str(path), os.fsencode(path)):
        assert files.path_of(p) == str(path)
    assert isinstance(files.path_of(pathlib.PurePosixPath("x")), str)
    for bad in (5, None, ["a"], 2.5):
        with pytest.raises(ValueError, match=r"^what: expected a file path \(str, bytes or os\.PathLike\), got "):
            files.path_of(bad, "what")
