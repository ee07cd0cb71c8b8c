"""The registered `normal_estimation` ProcessorStep: layouts, features, save/reload in a pipeline."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor import PolicyProcessorPipeline, ProcessorStepRegistry

from lerobot_normals.envs.reference_scene import ReferenceScene
from lerobot_normals.normals import depth_to_normals, intrinsics_from_assumed_fov, intrinsics_from_fovy
from lerobot_normals.processor import NormalEstimationProcessorStep

H, W = 36, 48


@pytest.fixture(scope="module")
def view():
    scene = ReferenceScene(H, W)
    v = scene.render("front")  # fovy 60
    scene.close()
    return v


def obs(view, batch: int = 2) -> dict:
    rgb = torch.from_numpy(view.rgb).permute(2, 0, 1).float() / 255
    depth = torch.from_numpy(view.depth)[None]
    return {
        "observation.images.front": rgb.expand(batch, -1, -1, -1).clone(),
        "observation.images.front_depth": depth.expand(batch, -1, -1, -1).clone(),
        "observation.state": torch.zeros(batch, 4),
    }


def expected(view, K) -> torch.Tensor:
    return depth_to_normals(torch.from_numpy(view.depth)[None, None], K)[0][0]


def run(step, observation):
    return PolicyProcessorPipeline(steps=[step], name="p")(observation)


def test_registered_under_normal_estimation() -> None:
    assert ProcessorStepRegistry.get("normal_estimation") is NormalEstimationProcessorStep


def test_batched_policy_observation(view) -> None:
    out = run(NormalEstimationProcessorStep(fovy_deg=60.0), obs(view))
    n = out["observation.normal"]
    assert n.shape == (2, 3, H, W) and n.dtype == torch.float32
    torch.testing.assert_close(n[1], expected(view, intrinsics_from_fovy(H, W, 60.0)))
    assert "observation.normal.front" not in out and out["observation.state"].shape == (2, 4)


def test_intrinsics_fovy_and_assumed_fov_are_used(view) -> None:
    K = intrinsics_from_fovy(H, W, 45.0)
    a = run(NormalEstimationProcessorStep(intrinsics=K.tolist(), fovy_deg=60.0), obs(view))[
        "observation.normal"
    ][0]
    torch.testing.assert_close(a, expected(view, K))  # explicit intrinsics win over fovy
    b = run(NormalEstimationProcessorStep(), obs(view))["observation.normal"][0]
    torch.testing.assert_close(b, expected(view, intrinsics_from_assumed_fov(H, W)))
    assert not torch.allclose(a, b)


@pytest.mark.parametrize("layout", ["chw", "hwc"])
def test_unbatched_layouts_and_millimetre_depth(view, layout) -> None:
    rgb = torch.from_numpy(view.rgb)  # (H, W, 3) uint8
    depth_mm = torch.from_numpy((view.depth * 1000).round().astype("int32"))[..., None]  # (H, W, 1) mm
    if layout == "chw":
        rgb, depth_mm = rgb.permute(2, 0, 1), depth_mm.permute(2, 0, 1)
    out = NormalEstimationProcessorStep(fovy_deg=60.0).observation(
        {"observation.images.front": rgb, "observation.images.front_depth": depth_mm}
    )
    n = out["observation.normal"]
    assert n.shape == (3, H, W)
    ref = depth_to_normals(depth_mm.reshape(1, 1, H, W).float() / 1000, intrinsics_from_fovy(H, W, 60.0))[0][
        0
    ]
    torch.testing.assert_close(n, ref)


def test_float_depth_in_millimetres(view) -> None:
    o = obs(view)
    o["observation.images.front_depth"] = o["observation.images.front_depth"] * 1000
    n = NormalEstimationProcessorStep(fovy_deg=60.0, depth_unit="mm").observation(o)["observation.normal"]
    torch.testing.assert_close(n[0], expected(view, intrinsics_from_fovy(H, W, 60.0)), atol=1e-4, rtol=0)


def test_overwrite_flag(view) -> None:
    o = obs(view)
    o["observation.normal"] = torch.zeros(2, 3, H, W)
    kept = NormalEstimationProcessorStep(fovy_deg=60.0).observation(o)
    assert (kept["observation.normal"] == 0).all()
    redone = NormalEstimationProcessorStep(fovy_deg=60.0, overwrite=True).observation(o)
    assert (redone["observation.normal"] != 0).any()


def test_several_cameras(view) -> None:
    o = obs(view)
    o["observation.images.wrist"] = o["observation.images.front"].clone()
    o["observation.images.wrist_depth"] = o["observation.images.front_depth"] * 0.5
    out = NormalEstimationProcessorStep(fovy_deg=60.0).observation(o)
    assert {"observation.normal.front", "observation.normal.wrist"} <= set(out)
    # halving depth scales the scene: the normals do not change
    torch.testing.assert_close(out["observation.normal.wrist"], out["observation.normal.front"])


def test_missing_depth_key_is_a_clear_error(view) -> None:
    o = obs(view)
    del o["observation.images.front_depth"]
    with pytest.raises(
        ValueError,
        match=r"needs \['observation.images.front_depth'\].*it has \['observation.images.front', 'observation.state'\]",
    ):
        NormalEstimationProcessorStep().observation(o)
    o = obs(view)
    o["observation.images.front"] = o["observation.images.front"][..., :-4]
    with pytest.raises(
        ValueError, match=r"resolution \(36, 44\) but observation.images.front_depth has \(36, 48\)"
    ):
        NormalEstimationProcessorStep().observation(o)
    with pytest.raises(ValueError, match="unknown normal estimator 'nope'"):
        NormalEstimationProcessorStep(estimator="nope")
    with pytest.raises(ValueError, match=r"intrinsics: expected a 3x3 matrix"):
        NormalEstimationProcessorStep(intrinsics=[[1.0, 0.0], [0.0, 1.0]])


def test_transform_features_adds_visual_normal() -> None:
    features = {
        PipelineFeatureType.OBSERVATION: {
            "observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, H, W)),
            "observation.images.front_depth": PolicyFeature(FeatureType.VISUAL, (1, H, W)),
            "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
        },
        PipelineFeatureType.ACTION: {"action": PolicyFeature(FeatureType.ACTION, (2,))},
    }
    out = NormalEstimationProcessorStep().transform_features(features)
    assert out[PipelineFeatureType.OBSERVATION]["observation.normal"] == PolicyFeature(
        FeatureType.VISUAL, (3, H, W)
    )
    assert out[PipelineFeatureType.ACTION] == features[PipelineFeatureType.ACTION]
    assert "observation.normal" not in features[PipelineFeatureType.OBSERVATION]  # input not mutated
    with pytest.raises(ValueError, match=r"camera 'wrist' has no feature 'observation.images.wrist'"):
        NormalEstimationProcessorStep(cameras=["wrist"]).transform_features(features)


def test_transform_features_sizes_the_normals_from_the_key_the_estimator_reads() -> None:
    """RGB estimators size the normals like the RGB, ``depth`` like the depth (here at half resolution)."""
    features = {
        PipelineFeatureType.OBSERVATION: {
            "observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, H, W)),
            "observation.images.front_depth": PolicyFeature(FeatureType.VISUAL, (1, H // 2, W // 2)),
        }
    }
    for estimator, shape in (("marigold", (3, H, W)), ("dsine", (3, H, W)), ("depth", (3, H // 2, W // 2))):
        out = NormalEstimationProcessorStep(estimator=estimator, cameras=["front"]).transform_features(
            features
        )
        assert out[PipelineFeatureType.OBSERVATION]["observation.normal"].shape == shape, estimator


def test_save_and_reload_in_a_policy_pipeline(view, tmp_path: Path) -> None:
    step = NormalEstimationProcessorStep(
        estimator="depth",
        estimator_options={"max_grazing_angle_deg": 80.0},
        cameras=["front"],
        intrinsics=intrinsics_from_fovy(H, W, 50.0).tolist(),
    )
    pipe = PolicyProcessorPipeline(steps=[step], name="policy_preprocessor")
    before = pipe(obs(view))["observation.normal"]
    pipe.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "policy_preprocessor.json").read_text())
    assert saved["steps"][0]["registry_name"] == "normal_estimation"
    assert saved["steps"][0]["config"]["estimator_options"] == {"max_grazing_angle_deg": 80.0}
    assert list(tmp_path.glob("*.safetensors")) == []  # the estimator is not serialized
    loaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    assert loaded.steps[0] == step
    torch.testing.assert_close(loaded(obs(view))["observation.normal"], before)
