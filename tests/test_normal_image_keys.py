"""``observation.images.<cam>_normal``: normals as a LeRobot camera image, and nothing taking it for RGB.

The option (``image_keys``) of ``NormalAnnotator`` / ``NormalEstimationTransform`` /
``normal_estimation``; the key convention in every place that lists RGB cameras.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor import PolicyProcessorPipeline

from lerobot_normals import NormalEstimationTransform
from lerobot_normals.envs.reference_scene import ReferenceScene
from lerobot_normals.normals import decode_normals, encode_normals
from lerobot_normals.normals.metrics import angular_error_deg
from lerobot_normals.processor import NormalEstimationProcessorStep
from lerobot_normals.transforms import (
    NormalAnnotator,
    camera_names,
    is_normal_image_key,
    normal_image_key,
    normal_key,
    normals_as_image,
)

H, W = 36, 48
IMG = "observation.images.front_normal"
# encode_normals rounds (n + 1) / 2 * 255 to the nearest integer: at most half a level, 0.5 / 255, from
# (n + 1) / 2; 1e-6 covers float32 rounding of values in [0, 1] (ulp 6e-8) through the few ops.
QUANT_TOL = 0.5 / 255 + 1e-6
# 8-bit storage after renormalising: worst case below 0.4 degrees (codec docstring, test_codec).
PNG_BOUND_DEG = 0.4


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


def test_image_key_is_the_storage_encoding_of_the_normal_key(view) -> None:
    o = obs(view)
    o["observation.images.front_depth"][:, :, :5, :7] = 0.0  # no depth there: invalid normals
    out = NormalEstimationProcessorStep(fovy_deg=60.0, image_keys=True).observation(o)
    n, img = out["observation.normal"], out[IMG]
    assert img.shape == (2, 3, H, W) and img.dtype == torch.float32 and img.device == n.device
    assert img.min() >= 0.0 and img.max() <= 1.0
    # exactly what LeRobot reads back from the annotated PNG (uint8 / 255)
    assert torch.equal(img, encode_normals(n).float() / 255.0)
    invalid = (n == 0).all(dim=1, keepdim=True).expand_as(n)
    assert 0 < invalid[:, 0].sum() < invalid[:, 0].numel(), "the view must hold valid and invalid pixels"
    assert (img[invalid] == 0).all()
    assert ((img != 0).any(dim=1) == ~invalid[:, 0]).all()  # no valid pixel encodes to (0, 0, 0)
    assert (img - (n + 1) / 2)[~invalid].abs().max() <= QUANT_TOL
    # round trip through the project's decoder
    decoded, valid = decode_normals(img)
    assert torch.equal(valid[:, 0], ~invalid[:, 0])
    assert angular_error_deg(decoded, n)[valid[:, 0]].max() < PNG_BOUND_DEG
    # the normal key is unchanged by the option
    ref = NormalEstimationProcessorStep(fovy_deg=60.0).observation({k: v.clone() for k, v in o.items()})
    assert torch.equal(ref["observation.normal"], n) and IMG not in ref


def test_unbatched_layout_and_several_cameras(view) -> None:
    o = obs(view, batch=1)
    single = {k: v[0] for k, v in o.items() if k != "observation.state"}  # (3, H, W) and (1, H, W)
    step = NormalEstimationProcessorStep(fovy_deg=60.0, image_keys=True)
    img = step.observation(single)[IMG]
    assert img.shape == (3, H, W)
    assert torch.equal(img, step.observation(o)[IMG][0])
    o["observation.images.wrist"] = o["observation.images.front"].clone()
    o["observation.images.wrist_depth"] = o["observation.images.front_depth"] * 0.5
    out = step.observation(o)
    # several cameras: suffixed normal keys, one image key per camera, each its own camera's encoding
    for cam in ("front", "wrist"):
        assert torch.equal(out[normal_image_key(cam)], normals_as_image(out[f"observation.normal.{cam}"]))
    assert "observation.normal" not in out


def test_existing_keys_are_kept_and_the_image_never_comes_from_a_normal_key(view) -> None:
    o = obs(view)
    expected = NormalEstimationProcessorStep(fovy_deg=60.0, image_keys=True).observation(obs(view))[IMG]
    # a stale normal key (here: zeros) is kept, and the image is estimated, not derived from it
    o["observation.normal"] = torch.zeros(2, 3, H, W)
    out = NormalEstimationProcessorStep(fovy_deg=60.0, image_keys=True).observation(o)
    assert (out["observation.normal"] == 0).all() and torch.equal(out[IMG], expected)
    # an image key already there is kept too, unless overwrite
    o[IMG] = torch.full((2, 3, H, W), 0.25)
    kept = NormalEstimationProcessorStep(fovy_deg=60.0, image_keys=True).observation(o)
    assert (kept[IMG] == 0.25).all()
    redone = NormalEstimationProcessorStep(fovy_deg=60.0, image_keys=True, overwrite=True).observation(o)
    assert torch.equal(redone[IMG], expected)
    # camera discovery skips the normal image: no observation.images.front_normal_normal, no error
    # about its missing depth, and one camera keeps the unsuffixed observation.normal
    assert sorted(k for k in redone if k.startswith("observation.images.")) == sorted(
        ["observation.images.front", "observation.images.front_depth", IMG]
    )


def test_transform_features_declares_the_visual_image_key() -> None:
    features = {
        PipelineFeatureType.OBSERVATION: {
            "observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, H, W)),
            "observation.images.front_depth": PolicyFeature(FeatureType.VISUAL, (1, H, W)),
            "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
        },
        PipelineFeatureType.ACTION: {"action": PolicyFeature(FeatureType.ACTION, (2,))},
    }
    out = NormalEstimationProcessorStep(image_keys=True).transform_features(features)[
        PipelineFeatureType.OBSERVATION
    ]
    assert out[IMG] == PolicyFeature(FeatureType.VISUAL, (3, H, W))
    assert out["observation.normal"] == PolicyFeature(FeatureType.VISUAL, (3, H, W))
    assert IMG not in features[PipelineFeatureType.OBSERVATION]  # input not mutated
    plain = NormalEstimationProcessorStep().transform_features(features)[PipelineFeatureType.OBSERVATION]
    assert IMG not in plain
    # a pipeline that already declares the image key (a second run of the step) does not treat it as a camera
    again = NormalEstimationProcessorStep(image_keys=True).transform_features(
        {**features, PipelineFeatureType.OBSERVATION: out}
    )[PipelineFeatureType.OBSERVATION]
    assert set(again) == set(out)


def test_config_save_and_reload_keep_the_option(view, tmp_path: Path) -> None:
    step = NormalEstimationProcessorStep(estimator="depth", cameras=["front"], fovy_deg=60.0, image_keys=True)
    assert step.get_config()["image_keys"] is True
    assert NormalEstimationProcessorStep().get_config()["image_keys"] is False
    pipe = PolicyProcessorPipeline(steps=[step], name="policy_preprocessor")
    before = pipe(obs(view))[IMG]
    pipe.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "policy_preprocessor.json").read_text())
    assert saved["steps"][0]["config"]["image_keys"] is True
    loaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    assert loaded.steps[0] == step and loaded.steps[0].image_keys is True
    assert torch.equal(loaded(obs(view))[IMG], before)
    # a pipeline saved before the option existed (no image_keys in its JSON) loads with it off
    del saved["steps"][0]["config"]["image_keys"]
    (tmp_path / "policy_preprocessor.json").write_text(json.dumps(saved))
    old = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    assert old.steps[0].image_keys is False and IMG not in old(obs(view))


@pytest.mark.parametrize("bad", ["true", 1, None])
def test_option_of_the_wrong_type_is_refused(bad) -> None:
    message = rf"image_keys: expected True or False, got {bad!r} \({type(bad).__name__}\)"
    with pytest.raises(ValueError, match=message):
        NormalEstimationProcessorStep(image_keys=bad)
    with pytest.raises(ValueError, match=message):
        NormalEstimationTransform(estimator="depth", image_keys=bad)
    with pytest.raises(ValueError, match=message):
        NormalAnnotator(image_keys=bad)


def test_a_normal_image_is_not_a_camera_to_estimate_from() -> None:
    with pytest.raises(
        ValueError, match=r"'front_normal' names the normal image .* give the camera .*'front'"
    ):
        NormalEstimationProcessorStep(cameras=["front_normal"])


def test_item_transform_adds_the_image_key() -> None:
    tf = NormalEstimationTransform(estimator="depth", fovy_deg=60.0, cameras=["cam"], image_keys=True)
    depth = torch.full((1, 8, 10), 2.0)  # fronto-parallel wall, metres
    depth[:, :, :3] = 0.0  # no depth: invalid
    out = tf({"observation.images.cam": torch.rand(3, 8, 10), "observation.images.cam_depth": depth})
    img = out["observation.images.cam_normal"]
    # the wall's normal (0, 0, -1) -> round((0 + 1) / 2 * 255) = 128 (half to even), round(0) = 0
    wall = torch.tensor([128.0, 128.0, 0.0]).view(3, 1) / 255.0
    assert img.shape == (3, 8, 10)
    assert torch.equal(img[:, :, 4:].reshape(3, -1), wall.expand(3, 8 * 6))
    assert (img[:, :, :3] == 0).all()


def test_key_conventions() -> None:
    keys = [
        "observation.images.front",
        "observation.images.front_depth",
        "observation.images.front_normal",
        "observation.images.top",
        "observation.normal",
        "observation.normal.front",
        "observation.state",
    ]
    assert camera_names(keys) == ["front", "top"]
    assert normal_image_key("front") == IMG and is_normal_image_key(IMG)
    assert not is_normal_image_key("observation.normal.front") and not is_normal_image_key(
        "observation.images.front"
    )
    # observation.normal* keeps its meaning: the image key is not a normal key, and normal_key is unchanged
    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import (
        is_normal_key,
        rgb_camera_keys,
    )

    assert (
        not is_normal_key(IMG)
        and is_normal_key("observation.normal.front")
        and is_normal_key("observation.normal")
    )
    assert normal_key("front", multi=False) == "observation.normal"
    assert normal_key("front", multi=True) == "observation.normal.front"
    visual = {k: PolicyFeature(FeatureType.VISUAL, (3, H, W)) for k in keys if k != "observation.state"}
    visual["observation.images.front_depth"] = PolicyFeature(FeatureType.VISUAL, (1, H, W))
    assert rgb_camera_keys(visual) == ["observation.images.front", "observation.images.top"]


def test_visuo_normal_finds_its_one_rgb_camera_beside_a_normal_image() -> None:
    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

    cfg = VisuoNormalConfig(camera="wrist", device="cpu")  # a camera name the dataset does not have
    cfg.input_features = {
        "observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, H, W)),
        IMG: PolicyFeature(FeatureType.VISUAL, (3, H, W)),
        "observation.normal": PolicyFeature(FeatureType.VISUAL, (3, H, W)),
        "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
    }
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (2,))}
    # the only RGB camera is front: the normal image is not a second one
    assert cfg.rgb_key == "observation.images.front" and cfg.normal_key == "observation.normal"
    cfg.validate_features()


def test_augment_cli_and_ssl_reader_never_take_a_normal_image_for_rgb() -> None:
    from lerobot_normals.datasets.derived import select_cameras  # augment's (and annotate's) camera lookup
    from lerobot_normals.ssl.frames import resolve_camera

    image = {"dtype": "image", "shape": (H, W, 3), "names": ["height", "width", "channels"]}
    features = {
        "observation.images.front": image,
        "observation.images.front_depth": {**image, "shape": (H, W, 1), "info": {"is_depth_map": True}},
        "observation.normal": image,
        IMG: image,
    }
    assert select_cameras(features, None) == ["observation.images.front"]
    with pytest.raises(ValueError, match=r"'observation.images.front_normal' holds normals as an image"):
        select_cameras(features, "front_normal")
    depth_keys = ["observation.images.front_depth"]
    assert resolve_camera(features, None, depth_keys) == "front"  # one RGB camera, not two
    with pytest.raises(
        ValueError, match=r"'observation.images.front_normal' holds normals as an image.*\['front'\]"
    ):
        resolve_camera(features, "front_normal", depth_keys)
