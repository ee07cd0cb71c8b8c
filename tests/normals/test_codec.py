"""uint8 storage of normals: round-trip error bound, invalid pixels, LeRobot's float images, PNG."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from lerobot_normals.normals import angular_error_deg, decode_normals, encode_normals


def _random_unit(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(1, 3, n, 1, generator=g, dtype=torch.float64)
    v[:, 2] = -v[:, 2].abs()  # camera-facing hemisphere
    return (v / v.norm(dim=1, keepdim=True)).float()


# One code step is 2/255 in a component, so rounding leaves an error e uniform in [-h, h]^3, h = 1/255.
# The angular error is, to first order, the part of e perpendicular to n: |e - (e.n) n| radians.
HALF_STEP = 1.0 / 255.0


def test_round_trip_error_matches_the_quantisation_model():
    n = _random_unit(200_000)
    decoded, valid = decode_normals(encode_normals(n))
    assert valid.all()
    err = angular_error_deg(decoded, n).double()
    # Worst case: a corner of the cube perpendicular to n, |e| = h sqrt(3) = 0.389 degrees.
    assert err.max() <= math.degrees(HALF_STEP * math.sqrt(3)) * 1.001
    # RMS, exactly for every n: E[e e^T] = h^2/3 I, so E|P e|^2 = tr(P) h^2 / 3 = 2 h^2 / 3 (P projects onto
    # the plane perpendicular to n): 0.18346 degrees. Measured over seeds 0-5: within 0.16 % of it; the
    # bound (1 %) leaves 6x that, while a half-step bias (floor for round) or decoding with /256 doubles
    # it (0.37 degrees, measured).
    rms = err.pow(2).mean().sqrt().item()
    assert rms == pytest.approx(math.degrees(HALF_STEP * math.sqrt(2 / 3)), rel=0.01)
    # Mean, from the same model sampled independently of the codec (uniform cube error, same normals):
    # 0.1696 degrees; the codec's measured mean agrees within 0.1 % over seeds 0-5, bound 1 %.
    e = (
        torch.rand(200_000, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 2 - 1
    ) * HALF_STEP
    nn = n[0, :, :, 0].T.double()
    perp = e - (e * nn).sum(dim=1, keepdim=True) * nn
    assert err.mean().item() == pytest.approx(math.degrees(perp.norm(dim=1).mean().item()), rel=0.01)
    assert torch.allclose(decoded.norm(dim=1), torch.ones(1, 200_000, 1), atol=1e-6)


def test_encoding_formula_is_round_half_scaled():
    n = torch.tensor([1.0, -1.0, 0.0]).view(1, 3, 1, 1)
    assert encode_normals(n).flatten().tolist() == [255, 0, 128]


def test_invalid_pixels_are_zero_both_ways():
    n = _random_unit(10)
    valid = torch.ones(1, 1, 10, 1, dtype=torch.bool)
    valid[0, 0, 3] = False
    n[0, :, 7] = 0.0  # an invalid pixel given as zeros
    q = encode_normals(n, valid)
    assert (q[0, :, 3] == 0).all() and (q[0, :, 7] == 0).all()
    decoded, dvalid = decode_normals(q)
    assert dvalid.flatten().tolist() == [i not in (3, 7) for i in range(10)]
    assert (decoded[0, :, 3] == 0).all() and (decoded[0, :, 7] == 0).all()


def test_lerobot_float_images_decode_like_uint8():
    q = encode_normals(_random_unit(1000, seed=1))
    from_uint8, v1 = decode_normals(q)
    from_float, v2 = decode_normals(q.float() / 255.0)  # what LeRobotDataset returns for PNG features
    assert torch.equal(v1, v2)
    assert torch.allclose(from_uint8, from_float, atol=1e-6)


def test_png_round_trip_is_lossless(tmp_path):
    q = encode_normals(_random_unit(64 * 64, seed=2).view(1, 3, 64, 64))[0]
    path = str(tmp_path / "n.png")
    cv2.imwrite(path, q.permute(1, 2, 0).numpy()[..., ::-1])
    back = torch.from_numpy(np.ascontiguousarray(cv2.imread(path)[..., ::-1])).permute(2, 0, 1)
    assert torch.equal(back, q)


def test_channel_last_layout():
    n = _random_unit(50, seed=3)
    q_first = encode_normals(n)
    q_last = encode_normals(n.permute(0, 2, 3, 1), channel_dim=-1)
    assert torch.equal(q_first.permute(0, 2, 3, 1), q_last)
    d, v = decode_normals(q_last, channel_dim=-1)
    assert d.shape == (1, 50, 1, 3) and v.shape == (1, 50, 1, 1)


@pytest.mark.parametrize(
    "value, match",
    [
        (torch.full((1, 3, 2, 2), float("nan")), "NaN or inf"),
        (torch.ones(1, 2, 2, 2), r"expected shape \(\.\.\., 3, H, W\)"),
        (torch.ones(1, 3, 2, 2, dtype=torch.int64), "floating dtype"),
    ],
)
def test_encode_bad_input(value, match):
    with pytest.raises(ValueError, match=match):
        encode_normals(value)


def test_decode_bad_input():
    with pytest.raises(ValueError, match=r"float input must be an image in \[0, 1\]"):
        decode_normals(torch.full((1, 3, 2, 2), 2.0))
    with pytest.raises(ValueError, match="expected uint8 or float"):
        decode_normals(torch.ones(1, 3, 2, 2, dtype=torch.int32))
    with pytest.raises(ValueError, match="does not match"):
        encode_normals(_random_unit(4), torch.ones(1, 1, 3, 1, dtype=torch.bool))
