"""visuo_normal takes the camera recorded with its dataset and carries it, saved, to evaluation."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch
from lerobot.policies.factory import make_policy, make_pre_post_processors

from lerobot_normals.normals.cameras import Camera, camera_rays
from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

N = 32
F = (N / 2) / math.radians(50)
K = [[F, 0.0, (N - 1) / 2], [0.0, F, (N - 1) / 2], [0.0, 0.0, 1.0]]
SMALL = {"dim_model": 32, "n_heads": 2, "n_layers": 1, "dim_feedforward": 64, "action_head_hidden_dim": 32}
PLANE = torch.tensor([0.2, -0.35, -1.0], dtype=torch.float64) / math.sqrt(0.2**2 + 0.35**2 + 1)


def _meta(camera: Camera | None):
    info = {"camera": camera.to_info()} if camera is not None else {}
    features = {
        "observation.images.wrist": {
            "dtype": "image",
            "shape": [N, N, 3],
            "names": ["height", "width", "channels"],
            "info": info,
        },
        "observation.images.wrist_depth": {
            "dtype": "image",
            "shape": [N, N, 1],
            "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True, **info},
        },
        "observation.state": {"dtype": "float32", "shape": [7], "names": None},
        "action": {"dtype": "float32", "shape": [7], "names": None},
    }
    return SimpleNamespace(features=features, stats=None)


def _config(**overrides) -> VisuoNormalConfig:
    kw = {"device": "cpu", "push_to_hub": False, "fusion": "normal", "normal_estimator": "depth", **SMALL}
    return VisuoNormalConfig(**{**kw, **overrides})


def _live_normals(cfg: VisuoNormalConfig) -> torch.Tensor:
    pre, _ = make_pre_post_processors(cfg, dataset_stats=None)
    step = next(s for s in pre.steps if type(s).__name__ == "NormalEstimationProcessorStep")
    rays = camera_rays("equidistant", K, None, N, N).double()
    depth = (-0.5 / (PLANE.view(3, 1, 1) * rays).sum(0)).float()[None, None]
    return step.observation({"observation.images.wrist_depth": depth})["observation.normal"]


def _max_error_deg(normals: torch.Tensor) -> float:
    valid = normals.abs().sum(1) > 0
    cos = (normals.double() * PLANE.view(1, 3, 1, 1)).sum(1).clamp(-1, 1)
    return float(torch.rad2deg(torch.acos(cos))[valid].max())


def test_recorded_fisheye_is_adopted_saved_and_reloaded(tmp_path) -> None:
    cfg = _config()
    make_policy(cfg, ds_meta=_meta(Camera("equidistant", K, (), N, N)))  # LeRobot calls the hook here
    assert cfg.normal_estimator_camera_model == "equidistant" and cfg.normal_estimator_intrinsics == K
    assert _max_error_deg(_live_normals(cfg)) < 0.1  # exact up to float32 (tests/normals/test_cameras.py)
    cfg.save_pretrained(tmp_path)
    reloaded = VisuoNormalConfig.from_pretrained(tmp_path)  # what lerobot-eval builds, with no dataset
    assert reloaded.normal_estimator_camera_model == "equidistant"
    assert torch.equal(_live_normals(reloaded), _live_normals(cfg))


def test_without_a_recorded_camera_or_with_explicit_settings_nothing_is_adopted() -> None:
    plain = _config()
    make_policy(plain, ds_meta=_meta(None))
    assert plain.normal_estimator_intrinsics is None and plain.normal_estimator_camera_model is None
    assert _max_error_deg(_live_normals(plain)) > 5.0  # a 60-degree pinhole guess on fisheye depth
    fov = _config(normal_estimator_fovy_deg=90.0)
    make_policy(fov, ds_meta=_meta(Camera("equidistant", K, (), N, N)))
    assert fov.normal_estimator_camera_model is None  # the user's FOV wins over the recording
    explicit = _config(normal_estimator_intrinsics=K, normal_estimator_camera_model="equidistant")
    make_policy(explicit, ds_meta=_meta(Camera("pinhole", K, (), N, N)))
    assert explicit.normal_estimator_camera_model == "equidistant"
    assert _max_error_deg(_live_normals(explicit)) < 0.1


def test_bad_camera_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown camera model 'fish'"):
        _config(normal_estimator_camera_model="fish", normal_estimator_intrinsics=K)
    with pytest.raises(ValueError, match="needs --policy.normal_estimator_intrinsics"):
        _config(normal_estimator_camera_model="opencv_fisheye", normal_estimator_distortion=[0, 0, 0, 0])
    with pytest.raises(ValueError, match="takes 4 .* got 1"):
        _config(
            normal_estimator_camera_model="opencv_fisheye",
            normal_estimator_distortion=[0.1],
            normal_estimator_intrinsics=K,
        )
    conflicting = _config(normal_estimator_camera_model="pinhole")
    with pytest.raises(ValueError, match="dataset records camera 'wrist' as 'equidistant'"):
        make_policy(conflicting, ds_meta=_meta(Camera("equidistant", K, (), N, N)))
