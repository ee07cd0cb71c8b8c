"""Angular-error metrics on hand-made cases."""

from __future__ import annotations

import math

import pytest
import torch

from lerobot_normals.normals import angular_error_deg, normal_error_stats


def _dirs(angles_deg: list[float]) -> torch.Tensor:
    a = torch.tensor(angles_deg, dtype=torch.float64).deg2rad()
    return torch.stack([a.sin(), torch.zeros_like(a), -a.cos()]).view(1, 3, 1, -1).float()


def test_angular_error_of_known_angles():
    target = _dirs([0.0] * 4)
    pred = _dirs([0.0, 90.0, 180.0, 33.0])
    err = angular_error_deg(pred, target).flatten()
    assert err.tolist() == pytest.approx([0.0, 90.0, 180.0, 33.0], abs=1e-3)
    # length does not matter, only direction
    assert angular_error_deg(pred * 3.0, target).flatten().tolist() == pytest.approx(err.tolist(), abs=1e-3)


def test_summary_statistics():
    target = _dirs([0.0] * 4)
    pred = _dirs([0.0, 10.0, 20.0, 40.0])
    s = normal_error_stats(pred, target)
    assert s["mean"] == pytest.approx(17.5, abs=1e-3)
    assert s["median"] == pytest.approx(15.0, abs=1e-3)  # midpoint of 10 and 20
    assert s["rmse"] == pytest.approx(math.sqrt((0 + 100 + 400 + 1600) / 4), abs=1e-3)
    assert s["pct_under_11.25"] == pytest.approx(50.0)
    assert s["pct_under_22.5"] == pytest.approx(75.0)
    assert s["pct_under_30"] == pytest.approx(75.0)
    assert s["n_valid"] == 4


def test_invalid_pixels_are_excluded():
    target = _dirs([0.0] * 3)
    pred = _dirs([0.0, 90.0, 0.0])
    pred[..., 2] = 0.0  # invalid prediction (zeros)
    valid = torch.tensor([True, False, True]).view(1, 1, 1, 3)
    s = normal_error_stats(pred, target, valid)
    assert s["n_valid"] == 1 and s["mean"] == pytest.approx(0.0, abs=1e-3)


def test_no_valid_pixel_is_an_error_not_nan():
    with pytest.raises(ValueError, match="no valid pixel"):
        normal_error_stats(torch.zeros(1, 3, 2, 2), _dirs([0.0] * 4).view(1, 3, 2, 2))


def test_shape_mismatch():
    with pytest.raises(ValueError, match="same shape"):
        angular_error_deg(torch.zeros(1, 3, 2, 2), torch.zeros(1, 3, 2, 3))
