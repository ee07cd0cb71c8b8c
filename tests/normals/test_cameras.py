"""Camera models: rays against OpenCV's own fisheye, exact normals on fisheye depth, bad input."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from lerobot_normals.normals import _native, depth_to_normals
from lerobot_normals.normals.cameras import Camera, available_camera_models, camera_rays

H, W = 48, 64
F = (W / 2) / math.radians(50)  # 100 degrees across the width, as the sim's wrist camera
K = np.array([[F, 0.0, (W - 1) / 2 + 0.7], [0.0, F * 1.05, (H - 1) / 2 - 0.4], [0.0, 0.0, 1.0]])
KB = [0.08, -0.03, 0.006, -0.0005]  # mild, monotonic over the image, as calibrations give
BACKENDS = ["torch"] + (["native"] if _native._compiler() is not None else [])


def _pixels() -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W]
    return np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)


def _angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.rad2deg(torch.acos((a.double() * b.double()).sum(0).clamp(-1, 1)))


def test_models_are_registered() -> None:
    assert available_camera_models() == ["equidistant", "opencv_fisheye", "pinhole"]


def test_opencv_fisheye_rays_agree_with_cv2_fisheye() -> None:
    rays = camera_rays("opencv_fisheye", K, KB, H, W).double().permute(1, 2, 0).reshape(-1, 3).numpy()
    # cv2 projects our rays back onto the very pixels they came from ...
    projected, _ = cv2.fisheye.projectPoints(rays[None], np.zeros(3), np.zeros(3), K, np.array(KB))
    # float32 rays: relative rounding 6e-8 on |ray| <= 3 (70 deg off-axis), times ~F=37 px/rad -> ~1e-5 px
    assert np.abs(projected[0] - _pixels()).max() < 1e-4
    # ... and undistorts our pixels to the same normalised coordinates (its 10 Newton steps converge here)
    undistorted = cv2.fisheye.undistortPoints(_pixels()[None], K, np.array(KB))[0]
    assert np.abs(undistorted - rays[:, :2]).max() < 1e-5


def test_equidistant_is_opencv_fisheye_without_coefficients() -> None:
    a = camera_rays("equidistant", K, None, H, W)
    b = camera_rays("opencv_fisheye", K, [0, 0, 0, 0], H, W)
    assert torch.allclose(a, b, atol=1e-6)
    # r = f theta: the off-axis angle of a pixel on the horizontal through the centre is (u - cx) / fx
    unit = camera_rays("equidistant", K, None, H, W, kind="unit")
    row = round(K[1, 2])
    ray = unit[:, row, :].double()
    theta = torch.atan2(torch.hypot(ray[0], ray[1]), ray[2])  # not acos: it loses precision near the axis
    du = torch.arange(W, dtype=torch.float64) - K[0, 2]
    dv = row - K[1, 2]
    expected = torch.hypot(du / K[0, 0], torch.tensor(dv / K[1, 1]))
    assert torch.allclose(theta, expected, atol=1e-6)


@pytest.mark.parametrize("model,dist", [("pinhole", None), ("equidistant", None), ("opencv_fisheye", KB)])
def test_project_inverts_rays(model: str, dist) -> None:
    cam = Camera(model, K, dist or (), H, W)
    rays = cam.rays(H, W).permute(1, 2, 0).reshape(-1, 3)
    assert torch.allclose(cam.project(rays), torch.from_numpy(_pixels()), atol=1e-4)


def _plane_depth(model: str, dist, normal, offset: float, kind: str = "z") -> torch.Tensor:
    rays = camera_rays(model, K, dist, H, W, kind=kind).double()
    return (offset / (normal.view(3, 1, 1) * rays).sum(0)).float()[None, None]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("model,dist", [("equidistant", None), ("opencv_fisheye", KB)])
def test_fisheye_plane_normals_are_exact(model: str, dist, backend: str) -> None:
    n = torch.tensor([0.3, -0.2, -1.0], dtype=torch.float64)
    n /= n.norm()
    depth = _plane_depth(model, dist, n, -0.8)
    normals, valid = depth_to_normals(
        depth, torch.from_numpy(K), camera_model=model, distortion=dist, backend=backend
    )
    assert valid.float().mean() > 0.99
    err = _angle_deg(normals[0], n.view(3, 1, 1))[valid[0, 0]]
    # float32 depth and rays: measured 0.007 deg mean, 0.03 deg max (largest at grazing corners)
    assert err.mean() < 0.05 and err.max() < 0.1
    # the same depth read as a pinhole: the error this module exists to remove (about 8-10 degrees)
    pin, pin_valid = depth_to_normals(depth, torch.from_numpy(K))
    assert _angle_deg(pin[0], n.view(3, 1, 1))[pin_valid[0, 0]].mean() > 5.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_fisheye_range_depth(backend: str) -> None:
    n = torch.tensor([-0.1, 0.4, -1.0], dtype=torch.float64)
    n /= n.norm()
    depth = _plane_depth("equidistant", None, n, -1.1, kind="unit")
    normals, valid = depth_to_normals(
        depth, torch.from_numpy(K), camera_model="equidistant", depth_is_range=True, backend=backend
    )
    assert valid.float().mean() > 0.99
    assert _angle_deg(normals[0], n.view(3, 1, 1))[valid[0, 0]].max() < 0.1


def _scene() -> torch.Tensor:
    """Two planes and a step, with invalid pixels: edges, slivers and holes for both kernels."""
    n1 = torch.tensor([0.2, 0.1, -1.0], dtype=torch.float64)
    n2 = torch.tensor([-0.5, 0.0, -1.0], dtype=torch.float64)
    a = _plane_depth("opencv_fisheye", KB, n1 / n1.norm(), -0.9)
    b = _plane_depth("opencv_fisheye", KB, n2 / n2.norm(), -0.6)
    depth = torch.where(torch.arange(W) < W // 2, a, b).clone()
    depth[..., 10, :] = 0.0  # a row of holes
    depth[..., 20:30, 40] = 0.15  # a one-pixel sliver well in front (its chords tilt 88 deg)
    return torch.cat([depth, depth.flip(-1)])


@pytest.mark.skipif(len(BACKENDS) < 2, reason="no C compiler: the kernel cannot be built")
def test_native_and_torch_ray_paths_agree() -> None:
    depth = _scene()
    kw = dict(camera_model="opencv_fisheye", distortion=KB, max_depth=2.0)
    n_t, v_t = depth_to_normals(depth, torch.from_numpy(K), backend="torch", **kw)
    n_n, v_n = depth_to_normals(depth, torch.from_numpy(K), backend="native", **kw)
    assert torch.equal(v_t, v_n)
    assert (n_t - n_n).abs().max() <= 1e-5  # last-bit differences only (fused multiply-adds)
    assert (n_n[~v_n.expand_as(n_n)] == 0).all()
    assert not v_t[0, 0, 10].any() and not v_t[0, 0, 20:30, 40].any()  # holes and the sliver are invalid
    assert v_t.float().mean() > 0.8


def test_per_item_intrinsics_take_their_own_rays() -> None:
    n = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)
    K2 = K.copy()
    K2[0, 0] *= 0.8
    d1 = _plane_depth("equidistant", None, n, -0.5)
    rays2 = camera_rays("equidistant", K2, None, H, W).double()
    d2 = (-0.5 / (n.view(3, 1, 1) * rays2).sum(0)).float()[None, None]
    Ks = torch.from_numpy(np.stack([K, K2])).float()
    normals, valid = depth_to_normals(torch.cat([d1, d2]), Ks, camera_model="equidistant", backend="torch")
    for i in range(2):
        assert _angle_deg(normals[i], n.view(3, 1, 1))[valid[i, 0]].max() < 0.1


def test_rays_beyond_90_degrees_are_invalid_for_z_depth() -> None:
    wide = K.copy()
    wide[0, 0] = wide[1, 1] = (W / 2) / math.radians(120)  # 240 degrees across
    rays = camera_rays("equidistant", wide, None, H, W)
    assert (rays[:, H // 2, 0] == 0).all() and (rays[:, H // 2, W // 2] != 0).any()
    depth = torch.ones(1, 1, H, W)
    _, valid = depth_to_normals(depth, torch.from_numpy(wide), camera_model="equidistant")
    assert not valid[0, 0, H // 2, 0] and not valid[0, 0, H // 2, 1]


def test_opencv_fisheye_outside_its_monotonic_range_is_invalid() -> None:
    # k1 = -0.3: r_d(theta) peaks near theta = 1.05 rad, so radii beyond the peak have no ray
    rays = camera_rays("opencv_fisheye", K, [-0.3, 0, 0, 0], H, W, kind="unit")
    peak = 1.0541 * (1 - 0.3 * 1.0541**2)
    r_d = torch.from_numpy(
        np.hypot((_pixels()[:, 0] - K[0, 2]) / K[0, 0], (_pixels()[:, 1] - K[1, 2]) / K[1, 1])
    )
    zero = (rays == 0).all(dim=0).reshape(-1)
    assert zero[r_d > peak + 1e-3].all() and not zero[r_d < peak - 1e-3].any()


def test_bad_camera_input_is_refused_clearly() -> None:
    depth = torch.ones(1, 1, H, W)
    with pytest.raises(ValueError, match="unknown camera model 'fishey'.*available.*equidistant"):
        depth_to_normals(depth, torch.from_numpy(K), camera_model="fishey")
    with pytest.raises(ValueError, match=r"'opencv_fisheye' takes 4 \(k1..k4\).*got 2"):
        depth_to_normals(depth, torch.from_numpy(K), camera_model="opencv_fisheye", distortion=[0.1, 0.2])
    with pytest.raises(ValueError, match="'equidistant' takes none.*got 1"):
        depth_to_normals(depth, torch.from_numpy(K), camera_model="equidistant", distortion=[0.1])
    with pytest.raises(ValueError, match="'pinhole' takes none"):
        depth_to_normals(depth, torch.from_numpy(K), distortion=[0.1, 0, 0, 0])
    with pytest.raises(ValueError, match="principal point .* outside the 64x48 image"):
        Camera("pinhole", [[50, 0, 120], [0, 50, 90], [0, 0, 1]], (), H, W)
    cam = Camera("equidistant", K, (), H, W)
    with pytest.raises(ValueError, match="image is 128x96 .* intrinsics are for 64x48; rescale"):
        cam.rays(96, 128)
    with pytest.raises(ValueError, match="3x3"):
        Camera("pinhole", [[1, 0], [0, 1]])
    with pytest.raises(ValueError, match="unknown fields"):
        Camera.from_info({"model": "pinhole", "intrinsics": K.tolist(), "k1": 0.1})


def test_info_round_trip() -> None:
    cam = Camera("opencv_fisheye", K, KB, H, W)
    info = cam.to_info()
    assert info["model"] == "opencv_fisheye" and len(info["distortion"]) == 4
    assert Camera.from_info(info) == cam
    feature = {"dtype": "video", "shape": [H, W, 3], "info": {"video.codec": "av1", "camera": info}}
    assert Camera.from_feature(feature, "observation.images.wrist") == cam
    assert Camera.from_feature({"dtype": "video", "info": {}}, "x") is None


def test_cropped_resized_maps_points_to_the_resized_pixels() -> None:
    cam = Camera("opencv_fisheye", K, KB, H, W)
    crop, size = (8, 4, 48, 40), (30, 36)  # (left, top, w, h) -> (height, width): non-square pixels
    new = cam.cropped_resized(crop, size)
    assert (new.height, new.width) == size
    points = torch.tensor([[0.1, -0.05, 1.0], [-0.3, 0.2, 0.9], [0.0, 0.0, 1.0]], dtype=torch.float64)
    u, v = cam.project(points).unbind(-1)
    sx, sy = size[1] / crop[2], size[0] / crop[3]
    # pixel-centre resize convention (cv2.resize): u' + 0.5 = sx (u - left + 0.5)
    expected = torch.stack([sx * (u - crop[0] + 0.5) - 0.5, sy * (v - crop[1] + 0.5) - 0.5], dim=-1)
    assert torch.allclose(new.project(points), expected, atol=1e-9)
    with pytest.raises(ValueError, match="does not fit"):
        cam.cropped_resized((40, 0, 48, 40), size)
