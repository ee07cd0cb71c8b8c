"""The camera model travels: recorded in feature info, read by the transform and the processor step."""

from __future__ import annotations

import math

import pytest
import torch
from lerobot.processor import PolicyProcessorPipeline

from lerobot_normals.normals.cameras import Camera, camera_rays
from lerobot_normals.processor import NormalEstimationProcessorStep
from lerobot_normals.transforms import NormalAnnotator, recorded_cameras

N = 48
F = (N / 2) / math.radians(50)
K = [[F, 0.0, (N - 1) / 2], [0.0, F, (N - 1) / 2], [0.0, 0.0, 1.0]]
PLANE = torch.tensor([0.25, -0.3, -1.0], dtype=torch.float64) / math.sqrt(0.25**2 + 0.3**2 + 1)


def _fisheye_plane_depth() -> torch.Tensor:
    rays = camera_rays("equidistant", K, None, N, N).double()
    return (-0.6 / (PLANE.view(3, 1, 1) * rays).sum(0)).float()[None, None]


def _max_error_deg(normals: torch.Tensor) -> float:
    valid = normals.abs().sum(1) > 0
    cos = (normals.double() * PLANE.view(1, 3, 1, 1)).sum(1).clamp(-1, 1)
    return float(torch.rad2deg(torch.acos(cos))[valid].max())


def _features(camera: Camera | None) -> dict:
    info = {"camera": camera.to_info()} if camera is not None else {}
    return {
        "observation.images.wrist": {
            "dtype": "video",
            "shape": [N, N, 3],
            "info": {"video.codec": "av1", **info},
        },
        "observation.images.wrist_depth": {
            "dtype": "image",
            "shape": [N, N, 1],
            "info": {"is_depth_map": True},
        },
        "observation.images.wrist_normal": {"dtype": "image", "shape": [N, N, 3], "info": info},
        "observation.state": {"dtype": "float32", "shape": [7]},
    }


def test_recorded_camera_is_found_on_the_rgb_or_the_depth_key() -> None:
    cam = Camera("equidistant", K, (), N, N)
    assert recorded_cameras(_features(cam)) == {"wrist": cam}
    depth_only = _features(None)
    depth_only["observation.images.wrist_depth"]["info"]["camera"] = cam.to_info()
    assert recorded_cameras(depth_only) == {"wrist": cam}
    assert recorded_cameras(_features(None)) == {}


def test_annotator_uses_the_recorded_fisheye() -> None:
    obs = {"observation.images.wrist_depth": _fisheye_plane_depth()}
    recorded = recorded_cameras(_features(Camera("equidistant", K, (), N, N)))
    exact = NormalAnnotator("depth", cameras=["wrist"], camera_info=recorded).add_normals(obs)
    assert (
        _max_error_deg(exact["observation.normal"]) < 0.1
    )  # float32 rounding, as in tests/normals/test_cameras.py
    # the same depth with the same matrix read as a pinhole: what the study did before camera models
    pinhole = NormalAnnotator("depth", cameras=["wrist"], intrinsics=K).add_normals(obs)
    assert _max_error_deg(pinhole["observation.normal"]) > 5.0
    # explicit settings win over the recorded camera
    explicit = NormalAnnotator(
        "depth",
        cameras=["wrist"],
        intrinsics=K,
        camera_model="equidistant",
        camera_info={"wrist": Camera("pinhole", K, (), N, N)},
    ).add_normals(obs)
    assert torch.equal(explicit["observation.normal"], exact["observation.normal"])


def test_processor_step_with_a_fisheye_saves_and_reloads(tmp_path) -> None:
    step = NormalEstimationProcessorStep(
        estimator="depth", cameras=["wrist"], intrinsics=K, camera_model="equidistant"
    )
    pipe = PolicyProcessorPipeline(steps=[step], name="policy_preprocessor")
    pipe.save_pretrained(tmp_path)
    loaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    assert loaded.steps[0].camera_model == "equidistant" and loaded.steps[0].distortion is None
    out = loaded({"observation.images.wrist_depth": _fisheye_plane_depth()})
    assert _max_error_deg(out["observation.normal"]) < 0.1


def test_bad_camera_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown camera model 'fisheye'.*available"):
        NormalEstimationProcessorStep(intrinsics=K, camera_model="fisheye")
    with pytest.raises(ValueError, match="'opencv_fisheye' takes 4 .* got 2"):
        NormalAnnotator("depth", intrinsics=K, camera_model="opencv_fisheye", distortion=[0.1, 0.0])
    with pytest.raises(ValueError, match="camera_model='equidistant' needs intrinsics"):
        NormalAnnotator("depth", camera_model="equidistant")
    half = NormalAnnotator(
        "depth", cameras=["wrist"], camera_info={"wrist": Camera("equidistant", K, (), N, N)}
    )
    small = torch.ones(1, 1, N // 2, N // 2)
    with pytest.raises(ValueError, match=r"observation.images.wrist is 24x24 .* intrinsics are for 48x48"):
        half.add_normals({"observation.images.wrist_depth": small})
    off = NormalAnnotator("depth", cameras=["wrist"], intrinsics=[[50, 0, 100], [0, 50, 100], [0, 0, 1]])
    with pytest.raises(ValueError, match="principal point .* outside observation.images.wrist's 48x48 image"):
        off.add_normals({"observation.images.wrist_depth": torch.ones(1, 1, N, N)})


def test_annotator_estimates_a_batch_of_observation_windows_frame_by_frame() -> None:
    """(B, T, 1, H, W) depth, as a policy reading T frames gets in training (the vqbet head's window of 10)."""
    torch.manual_seed(0)
    depth = 0.5 + torch.rand(2, 3, 1, N, N)
    rgb = torch.rand(2, 3, 3, N, N)
    annotator = NormalAnnotator("depth", cameras=["wrist"], intrinsics=K, overwrite=True)
    stored = torch.zeros(2, 3, 3, N, N)  # recomputed, as the study's training overwrites stored normals
    windows = annotator.add_normals(
        {
            "observation.images.wrist_depth": depth,
            "observation.images.wrist": rgb,
            "observation.normal": stored,
        }
    )
    frames = annotator.add_normals({"observation.images.wrist_depth": depth.reshape(6, 1, N, N)})
    assert windows["observation.normal"].shape == (2, 3, 3, N, N)
    assert torch.equal(windows["observation.normal"].reshape(6, 3, N, N), frames["observation.normal"])
    assert windows["observation.images.wrist"] is rgb and windows["observation.images.wrist_depth"] is depth
