"""``EquidistantFisheye`` (the sim's wrist camera) against analytic geometry, OpenCV and ``camera_rays``.

Contract of lerobot_normals/envs/xarm_insertion/fisheye.py, checked pixel by pixel and independently of
its own arithmetic:

* a fisheye pixel at radius r from the centre (in pixels, pixel centres at integer coordinates, the
  centre at (n - 1) / 2) sees the ray at theta = r / f off-axis, azimuth phi = atan2(dv, du), with
  f = (n / 2) / (fov / 2): the image edge (r = n / 2) is at fov / 2;
* its remap maps point at the pinhole render's pixel f_p tan(theta) (cos phi, sin phi) + c_p, and stay
  at least 1.5 px inside the render, so every bilinear tap exists;
* the published intrinsics are those of the ``equidistant`` model of lerobot_normals.normals.cameras and
  of OpenCV's ``cv2.fisheye`` with zero coefficients: projection and back-projection round-trip, and
  ``camera_rays("equidistant", K, None, n, n)`` gives the ray each map samples;
* ``remap_rgb`` is bilinear on the maps, ``remap_nearest`` the nearest render pixel, ``remap_depth`` exact
  z-depth on planes (inverse depth is affine in pinhole pixels).
Why: the sim's normals, depth and every fisheye-aware estimator rest on these maps; an off-by-half-pixel
centre or a wrong focal would bias all of them without any other test noticing.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from lerobot_normals.envs.xarm_insertion.fisheye import MAX_IMAGE_SIZE, MIN_IMAGE_SIZE, EquidistantFisheye
from lerobot_normals.normals.cameras import Camera, camera_rays

CASES = [(128, 100.0), (97, 60.0), (64, 110.0)]  # the sim's default, an odd size, near the fov limit
IDS = ["n128_fov100", "n97_fov60", "n64_fov110"]


def analytic(n: int, fov_deg: float, render_scale: float = 2.0):
    """Independent float64 geometry: (theta, phi, pinhole map x, map y, f, f_p, m) of every fisheye pixel."""
    f = (n / 2) / math.radians(fov_deg / 2)
    c = (n - 1) / 2
    v, u = np.meshgrid(np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64), indexing="ij")
    du, dv = u - c, v - c
    theta, phi = np.hypot(du, dv) / f, np.arctan2(dv, du)
    m = int(round(n * render_scale))
    # The render must hold the corners' rays with one pixel of margin: f_p tan(theta_max) cos/sin <= m/2 - 1.
    x, y = np.tan(theta) * np.cos(phi), np.tan(theta) * np.sin(phi)
    f_p = (m / 2 - 1) / max(np.abs(x).max(), np.abs(y).max())
    c_p = (m - 1) / 2
    return theta, phi, f_p * x + c_p, f_p * y + c_p, f, f_p, m


@pytest.mark.parametrize("n,fov", CASES, ids=IDS)
def test_theta_is_r_over_f_and_the_edge_is_at_half_the_fov(n, fov):
    fe = EquidistantFisheye(n, fov_deg=fov)
    theta, _, _, _, f, _, _ = analytic(n, fov)
    assert fe.focal == pytest.approx(f, rel=1e-12)
    assert fe.center == (n - 1) / 2
    np.testing.assert_allclose(fe.theta, theta, atol=1e-6)  # float32 storage
    # The image edge (r = n / 2, half a pixel beyond the last pixel centre) is at fov / 2.
    assert (n / 2) / fe.focal == pytest.approx(math.radians(fov / 2), rel=1e-12)
    assert fe.theta[:, -1].min() == pytest.approx(
        math.hypot((n - 1) / 2, 0.0 if n % 2 else 0.5) / f, abs=1e-6
    )
    np.testing.assert_allclose(fe.intrinsics, [[f, 0, (n - 1) / 2], [0, f, (n - 1) / 2], [0, 0, 1]])
    assert np.array_equal(fe.distortion, np.zeros(4))


@pytest.mark.parametrize("n,fov", CASES, ids=IDS)
def test_remap_maps_are_the_analytic_pinhole_pixels(n, fov):
    fe = EquidistantFisheye(n, fov_deg=fov)
    _, _, map_x, map_y, _, f_p, m = analytic(n, fov)
    assert fe.pinhole_size == m and fe.pinhole_focal == pytest.approx(f_p, rel=1e-12)
    np.testing.assert_allclose(fe.map_x, map_x, atol=2e-4)  # float32 maps of values up to ~250
    np.testing.assert_allclose(fe.map_y, map_y, atol=2e-4)
    # Bilinear taps stay inside the render: floor(map) >= 0 and floor(map) + 1 <= m - 1.
    for mp in (fe.map_x, fe.map_y):
        assert mp.min() >= 0.5 - 1e-4 and mp.max() <= m - 1.5 + 1e-4
    # The render's intrinsics and its MuJoCo fovy describe the same pinhole (fovy spans the pixel edges).
    Kp = fe.pinhole_intrinsics
    assert Kp[0, 0] == Kp[1, 1] == pytest.approx(f_p) and Kp[0, 2] == Kp[1, 2] == (m - 1) / 2
    assert math.tan(math.radians(fe.pinhole_fovy_deg) / 2) * f_p == pytest.approx(m / 2, rel=1e-12)


@pytest.mark.parametrize("n,fov", CASES, ids=IDS)
def test_maps_sample_the_rays_of_camera_rays_equidistant(n, fov):
    """Each map entry is where the pinhole render sees the ray camera_rays gives that fisheye pixel."""
    fe = EquidistantFisheye(n, fov_deg=fov)
    rays = camera_rays("equidistant", fe.intrinsics, None, n, n).double().numpy()  # (3, n, n), z = 1
    assert np.all(rays[2] == 1.0)
    f_p, c_p = fe.pinhole_focal, (fe.pinhole_size - 1) / 2
    np.testing.assert_allclose(f_p * rays[0] + c_p, fe.map_x, atol=2e-3)
    np.testing.assert_allclose(f_p * rays[1] + c_p, fe.map_y, atol=2e-3)
    unit = camera_rays("equidistant", fe.intrinsics, None, n, n, kind="unit").double().numpy()
    np.testing.assert_allclose(np.arccos(np.clip(unit[2], -1, 1)), fe.theta, atol=1e-5)


@pytest.mark.parametrize("n,fov", CASES, ids=IDS)
def test_projection_round_trip_with_opencv_and_the_camera_model(n, fov):
    fe = EquidistantFisheye(n, fov_deg=fov)
    K = fe.intrinsics
    v, u = np.meshgrid(np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64), indexing="ij")
    pixels = np.stack([u.ravel(), v.ravel()], axis=-1)
    # back-projection (cv2.fisheye.undistortPoints gives x/z, y/z) agrees with theta = r / f
    xy = cv2.fisheye.undistortPoints(pixels[None], K, fe.distortion)[0]
    tan_theta = np.tan(fe.theta.astype(np.float64).ravel())
    np.testing.assert_allclose(np.hypot(xy[:, 0], xy[:, 1]), tan_theta, rtol=1e-6, atol=1e-9)
    # projection of those rays lands back on the pixels: OpenCV and our Camera model alike
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    back, _ = cv2.fisheye.projectPoints(rays[None], np.zeros(3), np.zeros(3), K, fe.distortion)
    np.testing.assert_allclose(back[0], pixels, atol=1e-6)
    camera = Camera("equidistant", K.tolist(), (), n, n)
    np.testing.assert_allclose(camera.project(torch.from_numpy(rays)).numpy(), pixels, atol=1e-9)
    # and for an analytic ray: theta = 30 deg at azimuth 120 deg lands at r = f * theta
    phi, theta = math.radians(120), math.radians(30)
    ray = torch.tensor([[math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)]])
    uv = camera.project(ray)[0].numpy()
    np.testing.assert_allclose(uv, fe.center + fe.focal * theta * np.array([math.cos(phi), math.sin(phi)]))


def test_remap_rgb_is_bilinear_on_the_maps_and_nearest_picks_the_nearest_pixel():
    fe = EquidistantFisheye(128)
    m = fe.pinhole_size
    v, u = np.meshgrid(np.arange(m, dtype=np.float32), np.arange(m, dtype=np.float32), indexing="ij")
    coords = np.stack([u, v, u + v], axis=-1)  # each render pixel holds its own coordinates
    out = fe.remap_rgb(coords)
    # Bilinear interpolation of an affine image is the affine function at the sample point, up to
    # cv2.remap's fixed-point weights: sub-pixel positions are quantised to 1/32 px (INTER_BITS = 5),
    # so the bound is half a step, 1/64 px.
    np.testing.assert_allclose(out[..., 0], fe.map_x, atol=1 / 64 + 1e-4)
    np.testing.assert_allclose(out[..., 1], fe.map_y, atol=1 / 64 + 1e-4)
    near = fe.remap_nearest(coords)
    assert np.all(np.abs(near[..., 0] - fe.map_x) <= 0.5 + 1e-3)
    assert np.all(np.abs(near[..., 1] - fe.map_y) <= 0.5 + 1e-3)
    assert np.all(near == np.round(near))  # a render pixel's own values, never a blend
    ids = (np.arange(m * m, dtype=np.int32) % 7).reshape(m, m)
    assert set(np.unique(fe.remap_nearest(ids))) <= set(range(7))


def test_remap_depth_is_exact_z_depth_on_a_tilted_plane():
    """A plane n . X = d in front of the camera: each fisheye pixel's z-depth is d / (n . ray).

    Tilted 10 degrees, so even the corner rays (70 degrees off-axis) meet it at 80 degrees incidence, under
    resample_depth's 87-degree grazing limit (beyond it the taps count as an edge and the nearest is kept).
    """
    fe = EquidistantFisheye(128)
    m = fe.pinhole_size
    normal, d = np.array([0.15, -0.1, 1.0]), 0.8  # z = 0.8 on the axis
    c = (m - 1) / 2
    v, u = np.meshgrid(np.arange(m, dtype=np.float64), np.arange(m, dtype=np.float64), indexing="ij")
    x, y = (u - c) / fe.pinhole_focal, (v - c) / fe.pinhole_focal
    render_z = d / (normal[0] * x + normal[1] * y + normal[2])
    assert render_z.min() > 0
    depth = fe.remap_depth(render_z.astype(np.float32))
    rays = camera_rays("equidistant", fe.intrinsics, None, 128, 128).double().numpy()
    expected = d / np.einsum("k,khw->hw", normal, rays)
    np.testing.assert_allclose(depth, expected, rtol=2e-5)
    # nearest-neighbour depth, for comparison, is off by up to half a render pixel's worth of slope
    nearest = fe.remap_nearest(render_z.astype(np.float32))
    assert np.abs(nearest / expected - 1).max() > 10 * np.abs(depth / expected - 1).max()


def test_bad_arguments_name_the_argument_and_the_range():
    with pytest.raises(
        ValueError, match=rf"image_size must be an integer in \[{MIN_IMAGE_SIZE}, {MAX_IMAGE_SIZE}\]"
    ):
        EquidistantFisheye(MAX_IMAGE_SIZE + 1)
    with pytest.raises(ValueError, match="image_size must be an integer"):
        EquidistantFisheye(64.5)
    with pytest.raises(ValueError, match=r"fov_deg=120.*must be in \(0, 113\)"):
        EquidistantFisheye(64, fov_deg=120.0)
    fe = EquidistantFisheye(64)
    with pytest.raises(
        ValueError, match=rf"depth: expected the \({fe.pinhole_size}, {fe.pinhole_size}\) pinhole render"
    ):
        fe.remap_depth(np.ones((64, 64), np.float32))
