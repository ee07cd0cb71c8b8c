"""Estimators and camera models: depth back-projects through the lens, learned ones see a rectified pinhole."""

from __future__ import annotations

import math

import pytest
import torch

from lerobot_normals.normals import make_estimator
from lerobot_normals.normals.cameras import camera_rays
from lerobot_normals.normals.estimators.base import ESTIMATOR_REGISTRY, NormalEstimator, register_estimator
from lerobot_normals.normals.rectify import virtual_pinhole

H, W = 40, 48
F = (W / 2) / math.radians(50)
K = torch.tensor([[F, 0.0, (W - 1) / 2], [0.0, F, (H - 1) / 2], [0.0, 0.0, 1.0]])


class RayEcho(NormalEstimator):
    """Answers each pixel's own negated pinhole ray: a learned model's output depends on where it looks."""

    calls: list[torch.Tensor] = []

    def _estimate(self, rgb, depth, intrinsics):
        assert rgb is not None and depth is None
        type(self).calls.append(intrinsics)
        k = intrinsics[0]
        v, u = torch.meshgrid(
            torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij"
        )
        ray = torch.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], torch.ones_like(u)])
        n = -ray / ray.norm(dim=0, keepdim=True)
        return n.expand(rgb.shape[0], 3, H, W).clone(), torch.ones(rgb.shape[0], 1, H, W, dtype=torch.bool)


@pytest.fixture(scope="module", autouse=True)
def _ray_echo():
    """Registered for this module only: the registry is global and other tests list it."""
    register_estimator("_test_ray_echo")(RayEcho)
    yield
    ESTIMATOR_REGISTRY.pop("_test_ray_echo", None)


def test_learned_estimator_on_a_fisheye_sees_a_pinhole_and_answers_for_fisheye_pixels() -> None:
    RayEcho.calls.clear()
    est = make_estimator("_test_ray_echo")
    rgb = torch.rand(2, 3, H, W)
    normals, valid = est(rgb, intrinsics=K, camera_model="opencv_fisheye", distortion=[0.05, 0, 0, 0])
    K_pin = RayEcho.calls[-1][0]
    assert (
        K_pin[0, 0] == K_pin[1, 1] and K_pin[0, 0] != K[0, 0]
    )  # a virtual pinhole, not the fisheye's matrix
    # mapped back, every valid fisheye pixel holds its own (fisheye) ray, negated
    fish = camera_rays("opencv_fisheye", K, [0.05, 0, 0, 0], H, W, kind="unit")
    err = torch.rad2deg(torch.acos((normals * -fish).sum(1).clamp(-1, 1)))[valid[:, 0]]
    # bilinear resampling of a smooth field: error ~ (pixel angle)^2 / 8 ~ 0.01 deg; measured < 0.05
    assert err.max() < 0.1
    # 100 degrees across and a 60-degree cap: the centre band is covered, the periphery is an honest hole
    assert valid[:, 0, H // 2, W // 2].all() and 0.5 < valid.float().mean() < 1.0


def test_pinhole_frames_reach_the_estimator_unchanged() -> None:
    RayEcho.calls.clear()
    normals, valid = make_estimator("_test_ray_echo")(torch.rand(1, 3, H, W), intrinsics=K)
    assert torch.equal(RayEcho.calls[-1][0], K) and valid.all()


def test_virtual_pinhole_covers_the_capped_field() -> None:
    K_pin, _, _, inside = virtual_pinhole("equidistant", tuple(map(tuple, K.tolist())), (), H, W, 60.0)
    # the outermost pixel centres through the centre are (W-1)/2F and (H-1)/2F rad off-axis (r = f theta);
    # the pinhole's focal length puts both inside its frame, the tighter axis deciding
    fit_x = ((W - 1) / 2) / math.tan((W - 1) / 2 / F)
    fit_y = ((H - 1) / 2) / math.tan((H - 1) / 2 / F)
    # (rel 1e-3: for even sizes the sampled rows and columns lie half a pixel off the centre lines)
    assert float(K_pin[0, 0]) == pytest.approx(max(fit_x, fit_y), rel=1e-3)
    assert fit_y > fit_x  # the image is wider than tall: the vertical extent decides ...
    assert inside[0, 0, :, W // 2 - 1 : W // 2 + 1].all()  # ... covered whole; the horizontal rim lies beyond
    assert not inside[0, 0, H // 2, 0] and inside[0, 0, H // 2, W // 4]


def test_depth_estimator_back_projects_through_the_lens() -> None:
    n = torch.tensor([0.2, -0.3, -1.0], dtype=torch.float64)
    n /= n.norm()
    rays = camera_rays("equidistant", K, None, H, W).double()
    depth = (-0.7 / (n.view(3, 1, 1) * rays).sum(0)).float()[None, None]
    normals, valid = make_estimator("depth")(None, depth, K, camera_model="equidistant")
    err = torch.rad2deg(torch.acos((normals[0].double() * n.view(3, 1, 1)).sum(0).clamp(-1, 1)))[valid[0, 0]]
    assert err.max() < 0.1


def test_bad_camera_arguments_are_refused() -> None:
    est = make_estimator("_test_ray_echo")
    rgb = torch.rand(1, 3, H, W)
    with pytest.raises(ValueError, match="unknown camera model 'kb'"):
        est(rgb, intrinsics=K, camera_model="kb")
    with pytest.raises(ValueError, match="takes 4 .* got 3"):
        est(rgb, intrinsics=K, camera_model="opencv_fisheye", distortion=[0.1, 0, 0])
    with pytest.raises(ValueError, match="needs its intrinsics"):
        est(rgb, camera_model="equidistant")
    big = K.clone()
    big[:2, 2] *= 4  # intrinsics of a 4x larger image
    with pytest.raises(ValueError, match="principal point .* outside the 48x40 image.*cropped_resized"):
        est(rgb, intrinsics=big)
