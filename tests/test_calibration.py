"""The safety gate's calibration loss (qtg_export.calibration.loss_of)."""

import pytest

torch = pytest.importorskip("torch")

from qtg_export import calibration  # noqa: E402


def test_loss_is_the_mean_ratio_plus_the_weighted_excess_over_interpolation():
    errors, interp = torch.tensor([1.0, 3.0, 2.0]), torch.tensor([2.0, 2.0, 2.0])  # ratios 0.5, 1.5, 1.0
    assert float(calibration.loss_of(errors, interp)) == pytest.approx(1.0 + 0.5 / 3)
    assert float(calibration.loss_of(errors, interp, worse_weight=3.0)) == pytest.approx(1.0 + 1.5 / 3)
    assert float(calibration.loss_of(errors, interp, worse_weight=0.0)) == pytest.approx(1.0)


def test_a_window_where_interpolation_is_exact_does_not_divide_by_zero():
    loss = calibration.loss_of(torch.tensor([0.002]), torch.tensor([0.0]))
    assert float(loss) == pytest.approx(2.0 + 1.0)  # the ratio over the 1e-3 floor, and its excess
