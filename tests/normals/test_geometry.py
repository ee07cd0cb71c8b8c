"""depth_to_normals against exact geometry: analytic depth maps and MuJoCo renders.

Every test runs twice: on the fused native kernel and on the torch implementation.
"""

from __future__ import annotations

import math

import cv2
import kornia
import mujoco
import numpy as np
import pytest
import torch

from lerobot_normals.envs.reference_scene import ReferenceScene
from lerobot_normals.envs.rendering import CameraRenderer
from lerobot_normals.normals import (
    _native,
    angular_error_deg,
    depth_to_normals,
    intrinsics_from_assumed_fov,
    intrinsics_from_fovy,
    normal_error_stats,
)

H = W = 96


def _plane_depth(normal: np.ndarray, offset: float, K: np.ndarray, h: int, w: int) -> np.ndarray:
    """Exact z-depth of the plane n . P = offset (camera frame) at every pixel centre (float64)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)])
    return offset / np.tensordot(normal, rays, axes=1)


def _unit(*xyz: float) -> np.ndarray:
    n = np.asarray(xyz, dtype=np.float64)
    return n / np.linalg.norm(n)


@pytest.fixture(params=["native", "torch"], autouse=True)
def backend(request, monkeypatch):
    """Run each test on both implementations; 'auto' (the default) must then pick the one named."""
    if request.param == "torch":
        monkeypatch.setenv(_native.DISABLE_ENV, "0")
    else:
        monkeypatch.delenv(_native.DISABLE_ENV, raising=False)
        if _native._compiler() is None:
            pytest.skip("no C compiler: the native kernel cannot be built here")
        assert _native.available(), _native.unavailable_reason()
    return request.param


@pytest.fixture(scope="module")
def reference_scene():
    scene = ReferenceScene(128, 128)
    yield scene
    scene.close()


# ----------------------------------------------------------------------------- analytic depth
@pytest.mark.parametrize(
    "normal",
    [_unit(0, 0, -1), _unit(0.3, -0.4, -0.8), _unit(-0.6, 0.2, -0.5), _unit(0.1, -0.6, -0.8)],
)
def test_plane_normals_are_exact(normal):
    K = intrinsics_from_fovy(H, W, 60.0, dtype=torch.float64).numpy()
    depth = _plane_depth(normal, -1.0, K, H, W)  # n . P = -1 < 0: the plane faces the camera
    assert (depth > 0).all()
    n, valid = depth_to_normals(torch.from_numpy(depth)[None, None].float(), torch.from_numpy(K).float())
    assert valid.all()
    err = angular_error_deg(n, torch.from_numpy(normal).float().view(1, 3, 1, 1).expand_as(n))
    assert err.max() < 0.05, err.max()


def test_range_depth_is_converted_to_z():
    normal = _unit(0.2, -0.3, -0.9)
    K = intrinsics_from_fovy(H, W, 70.0, dtype=torch.float64).numpy()
    z = _plane_depth(normal, -0.8, K, H, W)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    ray_len = np.sqrt(((u - K[0, 2]) / K[0, 0]) ** 2 + ((v - K[1, 2]) / K[1, 1]) ** 2 + 1)
    rng = torch.from_numpy(z * ray_len)[None, None].float()
    n, valid = depth_to_normals(rng, torch.from_numpy(K).float(), depth_is_range=True)
    assert valid.all()
    assert angular_error_deg(n, torch.from_numpy(normal).float().view(1, 3, 1, 1).expand_as(n)).max() < 0.05
    n_wrong, _ = depth_to_normals(rng, torch.from_numpy(K).float())  # treating range as z is wrong
    assert angular_error_deg(n_wrong, n).mean() > 1.0


def test_step_edge_keeps_both_surfaces_exact():
    """Two fronto-parallel planes meeting at a depth step: every pixel, edge included, is (0,0,-1)."""
    depth = torch.ones(1, 1, H, W)
    depth[..., W // 2 :] = 2.0
    n, valid = depth_to_normals(depth, intrinsics_from_fovy(H, W, 60))
    assert valid.all()
    assert torch.equal(n[0, :, 5, 5], torch.tensor([0.0, 0.0, -1.0]))
    assert angular_error_deg(n, torch.tensor([0.0, 0.0, -1.0]).view(1, 3, 1, 1).expand_as(n)).max() < 1e-3


def test_one_pixel_sliver_is_invalid_not_garbage():
    depth = torch.full((1, 1, 32, 128), 2.0)
    depth[..., :, 16] = 1.0  # a one-pixel-wide pole in front of a wall: no surface to measure
    n, valid = depth_to_normals(depth, intrinsics_from_fovy(128, 128, 60)[None])
    assert not valid[0, 0, :, 16].any()
    assert (n[0, :, :, 16] == 0).all()
    assert valid[0, 0, :, 15].all() and valid[0, 0, :, 17].all()


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, 5.0])
def test_invalid_depth_gives_invalid_pixels(bad):
    depth = torch.ones(2, 1, 24, 24)
    depth[1, 0, 10:14, 10:14] = bad
    n, valid = depth_to_normals(depth, intrinsics_from_fovy(24, 24, 60), max_depth=4.0)
    assert torch.isfinite(n).all()
    assert not valid[1, 0, 10:14, 10:14].any()
    assert (n[1, :, 10:14, 10:14] == 0).all()
    # neighbours of the hole still see their surface from the other side
    assert valid[1, 0, 9, 10:14].all() and valid[1, 0, 14, 10:14].all()
    assert valid[0].all()


@pytest.mark.parametrize("angle_deg, valid_by_default", [(80.0, True), (88.5, False)])
def test_grazing_surfaces_are_rejected(angle_deg, valid_by_default):
    """A plane seen at ``angle_deg`` from the central ray: kept below the threshold, dropped above."""
    K = intrinsics_from_fovy(H, W, 60.0, dtype=torch.float64).numpy()
    a = math.radians(angle_deg)
    depth = torch.from_numpy(_plane_depth(_unit(-math.sin(a), 0, -math.cos(a)), -0.05, K, H, W))[None, None]
    centre = (slice(None), 0, slice(H // 2 - 2, H // 2 + 2), slice(W // 2 - 2, W // 2 + 2))
    depth = depth.float().clamp_min(0)
    _, valid = depth_to_normals(depth, torch.from_numpy(K).float())
    assert bool(valid[centre].all()) is valid_by_default
    _, valid_loose = depth_to_normals(depth, torch.from_numpy(K).float(), max_grazing_angle_deg=89.5)
    assert valid_loose[centre].all()


def test_batch_items_use_their_own_intrinsics():
    normal = _unit(0.3, -0.2, -0.9)
    Ks = [intrinsics_from_fovy(H, W, f, dtype=torch.float64).numpy() for f in (45.0, 90.0)]
    depth = torch.stack([torch.from_numpy(_plane_depth(normal, -1.0, K, H, W)).float()[None] for K in Ks])
    K_batch = torch.from_numpy(np.stack(Ks)).float()
    n, valid = depth_to_normals(depth, K_batch)
    for i in range(2):
        n_i, _ = depth_to_normals(depth[i : i + 1], K_batch[i])
        assert torch.allclose(n[i : i + 1], n_i)
    assert angular_error_deg(n, torch.from_numpy(normal).float().view(1, 3, 1, 1).expand_as(n)).max() < 0.05
    # the wrong intrinsics give a clearly different answer: the test above is not vacuous
    n_swapped, _ = depth_to_normals(depth, K_batch.flip(0))
    assert angular_error_deg(n_swapped, n).mean() > 2.0


def test_normals_are_unit_and_face_the_camera(reference_scene):
    view = reference_scene.render("oblique")
    K = torch.from_numpy(view.intrinsics).float()
    n, valid = depth_to_normals(torch.from_numpy(view.depth)[None, None], K)
    norms = n.norm(dim=1, keepdim=True)
    assert torch.allclose(norms[valid], torch.ones_like(norms[valid]), atol=1e-5)
    v, u = torch.meshgrid(torch.arange(128.0), torch.arange(128.0), indexing="ij")
    rays = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)])
    assert ((n[0] * rays).sum(0)[valid[0, 0]] < 0).all()


# ----------------------------------------------------------------------------- MuJoCo renders
ROOM_XML = """
<mujoco>
  <visual><global offwidth="128" offheight="128"/><map znear="0.01" zfar="20"/></visual>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="2 4 .1" pos="0 0 0" rgba=".5 .5 .5 1"/>
    <geom name="ceiling" type="plane" size="2 4 .1" pos="0 0 2" euler="180 0 0" rgba=".6 .6 .6 1"/>
    <geom name="left" type="plane" size="1 4 .1" pos="-1 0 1" euler="0 90 0" rgba=".7 .5 .5 1"/>
    <geom name="right" type="plane" size="1 4 .1" pos="1 0 1" euler="0 -90 0" rgba=".5 .7 .5 1"/>
    <geom name="back" type="plane" size="2 1 .1" pos="0 3 1" euler="90 0 0" rgba=".5 .5 .7 1"/>
    <camera name="cam" pos="0 0 1" xyaxes="1 0 0 0 0 1" fovy="90"/>
  </worldbody>
</mujoco>
"""


def test_every_axis_sign_of_the_convention():
    """A camera looking down a corridor: floor (0,-1,0), ceiling (0,1,0), walls (+-1,0,0), end (0,0,-1)."""
    model = mujoco.MjModel.from_xml_string(ROOM_XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with CameraRenderer(model, "cam", 128, 128) as renderer:
        frame = renderer.render(data, segmentation=True)
    n, valid = depth_to_normals(
        torch.from_numpy(frame.depth)[None, None], torch.from_numpy(frame.intrinsics).float()
    )
    expected = {
        "floor": (0.0, -1.0, 0.0),
        "ceiling": (0.0, 1.0, 0.0),
        "left": (1.0, 0.0, 0.0),
        "right": (-1.0, 0.0, 0.0),
        "back": (0.0, 0.0, -1.0),
    }
    for name, direction in expected.items():
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        region = cv2.erode((frame.segmentation == gid).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        sel = torch.from_numpy(region) & valid[0, 0]  # away from creases, where the normal is ambiguous
        assert sel.sum() > 100, name
        cos = (n[0][:, sel] * torch.tensor(direction)[:, None]).sum(0)
        worst = math.degrees(math.acos(min(1.0, cos.min().item())))
        assert worst < 0.5, (name, worst)


@pytest.mark.parametrize("camera", ["front", "top", "oblique"])
def test_rendered_scene_accuracy_and_edges_beat_central_differences(reference_scene, camera):
    view = reference_scene.render(camera)
    depth = torch.from_numpy(view.depth)[None, None]
    K = torch.from_numpy(view.intrinsics).float()
    gt = torch.from_numpy(view.normals)[None]
    n, valid = depth_to_normals(depth, K)
    edges = torch.from_numpy(view.edge_mask(radius=2))
    truth = torch.from_numpy(view.valid)
    interior = truth & ~edges
    # nearly every pixel with geometry gets a normal
    assert (valid[0, 0] & truth).sum() >= 0.99 * truth.sum()
    stats = normal_error_stats(n, gt, (valid[0, 0] & interior)[None])
    assert stats["mean"] < 1.0, stats
    assert stats["pct_under_11.25"] > 99.5, stats
    # near depth edges and creases: clearly better than central differences (kornia's Sobel version)
    central = -kornia.geometry.depth.depth_to_normals(depth, K[None])  # kornia's normals face away
    near = truth & edges
    ours = angular_error_deg(n, gt)[0][near & valid[0, 0]].mean()
    theirs = angular_error_deg(central, gt)[0][near].mean()
    assert ours < 0.5 * theirs, (ours, theirs)


# ----------------------------------------------------------------------------- intrinsics helpers
def test_intrinsics_from_fovy_matches_mujoco_convention():
    K = intrinsics_from_fovy(120, 160, 60.0)
    f = 0.5 * 120 / math.tan(math.radians(30))
    assert torch.allclose(K, torch.tensor([[f, 0, 79.5], [0, f, 59.5], [0, 0, 1.0]]))


def test_assumed_fov_spans_the_longer_side():
    K = intrinsics_from_assumed_fov(100, 200)
    assert math.isclose(K[0, 0].item(), 100 / math.tan(math.radians(30)), rel_tol=1e-6)
    assert K[0, 2].item() == 99.5 and K[1, 2].item() == 49.5


def test_unprojected_mujoco_floor_is_flat():
    """Checks the intrinsics convention (principal point at (W-1)/2): the floor unprojects to z = 0."""
    scene = ReferenceScene(64, 96)
    try:
        view = scene.render("top")
    finally:
        scene.close()
    floor = view.geom_ids == mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert floor.sum() > 500
    # the top camera looks straight down from z = 2.4: floor depth is exactly 2.4 everywhere
    assert np.abs(view.depth[floor] - 2.4).max() < 1e-4


@pytest.mark.parametrize(
    "args, match",
    [
        ((0, 10, 60.0), "image size"),
        ((10, 10, 0.0), "fovy_deg"),
        ((10, 10, 180.0), "fovy_deg"),
    ],
)
def test_intrinsics_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        intrinsics_from_fovy(*args)


# ----------------------------------------------------------------------------- bad input
K0 = intrinsics_from_fovy(8, 8, 60)


@pytest.mark.parametrize(
    "depth, K, match",
    [
        (np.ones((1, 1, 8, 8), np.float32), K0, r"depth: expected a torch.Tensor of shape \(B, 1, H, W\)"),
        (torch.ones(8, 8), K0, r"depth: expected shape \(B, 1, H, W\), got \(8, 8\)"),
        (torch.ones(1, 3, 8, 8), K0, r"depth: expected shape \(B, 1, H, W\), got \(1, 3, 8, 8\)"),
        (torch.ones(1, 1, 8, 8, dtype=torch.int32), K0, "depth: expected a floating dtype"),
        (torch.ones(2, 1, 8, 8), K0.expand(3, 3, 3), "batch size 3 does not match depth batch size 2"),
        (
            torch.ones(1, 1, 8, 8),
            torch.eye(4),
            r"intrinsics: expected shape \(B, 3, 3\) or \(3, 3\), got \(4, 4\)",
        ),
        (torch.ones(1, 1, 8, 8), torch.full((3, 3), math.nan), "intrinsics: contains NaN or inf"),
        (torch.ones(1, 1, 8, 8), -K0, "focal lengths"),
        (torch.ones(1, 1, 1, 8), K0, "at least 2x2"),
    ],
)
def test_bad_input_raises_clear_errors(depth, K, match):
    with pytest.raises(ValueError, match=match):
        depth_to_normals(depth, K)


def test_non_square_pixels():
    """fx != fy: the plane's normal is still exact, and the grazing gate uses each axis' focal length."""
    normal = _unit(0.3, -0.4, -0.8)
    K = np.array([[90.0, 0, 47.5], [0, 140.0, 47.5], [0, 0, 1]])
    depth = torch.from_numpy(_plane_depth(normal, -1.0, K, H, W))[None, None].float()
    n, valid = depth_to_normals(depth, torch.from_numpy(K).float())
    assert valid.all()
    assert angular_error_deg(n, torch.from_numpy(normal).float().view(1, 3, 1, 1).expand_as(n)).max() < 0.05
