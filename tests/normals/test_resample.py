"""resample_depth: exact on planes along each output pixel's own ray, never blends across an edge."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_normals.normals.cameras import Camera, camera_rays
from lerobot_normals.normals.resample import resample_depth, resize_maps

H, W, F = 96, 128, 110.0
SRC = Camera("pinhole", [[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]], (), H, W)
N = np.array([0.2, -0.35, -1.0]) / np.linalg.norm([0.2, -0.35, -1.0])


def _plane(camera: Camera, offset: float) -> np.ndarray:
    rays = camera_rays(
        camera.model, camera.intrinsics, camera.distortion, camera.height, camera.width
    ).double()
    return (offset / np.einsum("c,chw->hw", N, rays.numpy())).astype(np.float64)


def test_crop_resize_of_a_plane_is_exact_on_the_new_pixels_rays() -> None:
    crop, size = (10, 6, 100, 75), (32, 40)  # 2.5 x 2.34 down, non-square: no nearest sample is on the ray
    out = resample_depth(_plane(SRC, -0.9), *resize_maps(crop, size), focal_px=F)
    expected = _plane(SRC.cropped_resized(crop, size), -0.9)
    # float32 output: relative 6e-8; the bilinear blend of 1/z is exact up to float64 rounding
    np.testing.assert_allclose(out, expected, rtol=1e-6)
    nearest = resample_depth(
        _plane(SRC, -0.9), *resize_maps(crop, size), focal_px=1e12
    )  # every tap pair "an edge"
    assert np.abs(nearest / expected - 1).max() > 1e-3  # the error this function exists to remove


def test_edges_are_never_blended() -> None:
    near, far = _plane(SRC, -0.5), _plane(SRC, -1.5)
    depth = np.where(np.arange(W) < W // 2 + 0.3, near, far)
    depth[40:44, 20:30] = 0.0  # a hole
    maps = resize_maps((0, 0, W, H), (37, 53))
    out = resample_depth(depth, *maps, focal_px=F)
    cam = SRC.cropped_resized(None, (37, 53))
    a, b = _plane(cam, -0.5), _plane(cam, -1.5)
    on_a = np.isclose(out, a, rtol=1e-5)
    on_b = np.isclose(out, b, rtol=1e-5)
    # every output pixel is exact on one plane, a source sample next to the edge, or invalid
    nearest = np.isin(out, depth.astype(np.float32))
    assert (on_a | on_b | nearest | (out == 0)).all()
    assert on_a.mean() > 0.4 and on_b.mean() > 0.4
    assert not ((out > 0.6) & (out < 1.3) & ~(on_a | on_b | nearest)).any()  # nothing floats between planes


def test_bad_input() -> None:
    maps = resize_maps((0, 0, W, H), (10, 10))
    with pytest.raises(ValueError, match=r"depth: expected \(H, W\)"):
        resample_depth(np.zeros((2, H, W)), *maps, focal_px=F)
    with pytest.raises(ValueError, match="focal_px"):
        resample_depth(np.zeros((H, W)), *maps, focal_px=0.0)
    assert torch.is_tensor(torch.from_numpy(resample_depth(np.zeros((H, W)), *maps, focal_px=F)))


def test_depth_resampler_is_bit_identical_to_resample_depth() -> None:
    """The fixed-map fast path (the sim's fisheye) against the straightforward function: same bytes."""
    from lerobot_normals.normals.resample import DepthResampler

    rng = np.random.default_rng(0)
    near, far = _plane(SRC, -0.5), _plane(SRC, -1.5)
    depth = np.where(np.arange(W) < W // 2 + 0.3, near, far).astype(np.float32)
    depth[40:44, 20:30] = 0.0  # a hole
    depth[10, 10], depth[11, 70], depth[50, 5] = np.nan, np.inf, -1.0  # invalid samples
    noisy = (depth * (1 + 1e-3 * rng.standard_normal(depth.shape))).astype(np.float32)
    for maps in (resize_maps((0, 0, W, H), (37, 53)), resize_maps((10, 6, 100, 75), (32, 40))):
        fast = DepthResampler(*maps, (H, W), F)
        for d in (depth, noisy, depth.astype(np.float64), noisy[..., None]):
            ref = resample_depth(d, *maps, focal_px=F)
            out = fast(d)
            assert out.dtype == ref.dtype == np.float32 and out.shape == ref.shape
            assert np.array_equal(out.view(np.uint32), ref.view(np.uint32))
    with pytest.raises(ValueError, match="source this resampler was built for"):
        fast(depth[:-1])
