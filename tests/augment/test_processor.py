"""The training-time hooks: the greenscreen_augment ProcessorStep and the GreenScreen image transform."""

from __future__ import annotations

import pytest
import torch

from lerobot_normals.augment.processor import GreenScreenAugmentStep, GreenScreenTransform, is_protected_key
from tests.augment.gs_helpers import to_batch


@pytest.fixture()
def batch(sim_views):
    rgb = torch.cat([to_batch(v.rgb) for v in sim_views[:4]])
    return {
        "observation.images.front": rgb.clone(),
        "observation.images.wrist": rgb.flip(0).clone(),
        "observation.images.front_depth": torch.rand(4, 1, 128, 128),
        "observation.normal.front": torch.rand(4, 3, 128, 128) * 2 - 1,
        "observation.images.front_normal": torch.rand(4, 3, 128, 128),
        "observation.state": torch.zeros(4, 6),
        "action": torch.zeros(4, 10, 7),
        "task": ["insert"] * 4,
    }


def _pipeline(step):
    from lerobot.processor import PolicyProcessorPipeline

    return PolicyProcessorPipeline(steps=[step], name="policy_preprocessor")


def test_rgb_replaced_normals_and_depth_bit_identical(batch):
    ref = {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
    step = GreenScreenAugmentStep(p=1.0, seed=0)
    out = _pipeline(step)(batch)
    for key in (
        "observation.images.front_depth",
        "observation.normal.front",
        "observation.images.front_normal",
        "observation.state",
    ):
        assert torch.equal(out[key], ref[key]), key
    for key in ("observation.images.front", "observation.images.wrist"):
        assert not torch.equal(out[key], ref[key]), key
        assert out[key].shape == ref[key].shape and out[key].dtype == ref[key].dtype
    assert step.stats()["frames_augmented"] == 8


def test_acts_only_on_training_batches(batch):
    ref = batch["observation.images.front"].clone()
    step = GreenScreenAugmentStep(p=1.0, seed=0)
    pipe = _pipeline(step)
    inference = {k: v for k, v in batch.items() if k != "action"}  # rollout observations carry no action
    assert torch.equal(pipe(inference)["observation.images.front"], ref)
    with torch.no_grad():  # evaluation on a held-out split
        assert torch.equal(pipe(dict(batch))["observation.images.front"], ref)
    with torch.inference_mode():
        assert torch.equal(pipe(dict(batch))["observation.images.front"], ref)
    assert step.stats()["frames_seen"] == 0
    always = _pipeline(GreenScreenAugmentStep(p=1.0, seed=0, training_only=False))
    assert not torch.equal(always(inference)["observation.images.front"], ref)
    off = _pipeline(GreenScreenAugmentStep(p=1.0, enabled=False))
    assert torch.equal(off(dict(batch))["observation.images.front"], ref)


def test_seeded_step_is_deterministic_and_camera_selection(batch):
    outs = []
    for seed in (5, 5, 6):
        b = {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
        outs.append(_pipeline(GreenScreenAugmentStep(camera_keys=["wrist"], p=1.0, seed=seed))(b))
    assert torch.equal(outs[0]["observation.images.wrist"], outs[1]["observation.images.wrist"])
    assert not torch.equal(outs[0]["observation.images.wrist"], outs[2]["observation.images.wrist"])
    assert torch.equal(outs[0]["observation.images.front"], batch["observation.images.front"])  # not selected


def test_given_mask_key(batch, sim_views):
    masks = torch.stack([torch.from_numpy(v.background) for v in sim_views[:4]]).float()[:, None]
    batch["observation.mask.front"] = masks.clone()
    step = GreenScreenAugmentStep(
        camera_keys=["front"],
        mask_source="given",
        mask_keys={"front": "observation.mask.front"},
        p=1.0,
        seed=0,
        spill=False,
    )
    ref = batch["observation.images.front"].clone()
    out = _pipeline(step)(batch)
    fg = masks[:, 0] < 0.5
    assert torch.equal(
        out["observation.images.front"].permute(1, 0, 2, 3)[:, fg], ref.permute(1, 0, 2, 3)[:, fg]
    )
    assert torch.equal(out["observation.mask.front"], masks)
    with pytest.raises(ValueError, match="needs mask_keys"):
        GreenScreenAugmentStep(camera_keys=["front"], mask_source="given")
    del batch["observation.mask.front"]
    with pytest.raises(KeyError, match="observation.mask.front"):
        _pipeline(step)(batch)


def test_config_errors_and_protected_keys(batch):
    with pytest.raises(ValueError, match="normal/depth"):
        GreenScreenAugmentStep(camera_keys=["observation.normal.front"])
    with pytest.raises(ValueError, match="normal/depth"):
        GreenScreenAugmentStep(camera_keys=["front_depth"])
    with pytest.raises(ValueError, match="unknown background"):
        GreenScreenAugmentStep(backgrounds="plaid")
    with pytest.raises(ValueError, match="background_dir"):
        GreenScreenAugmentStep(backgrounds="folder")
    with pytest.raises(KeyError, match="not in the batch"):
        _pipeline(GreenScreenAugmentStep(camera_keys=["top"], p=1.0))(batch)
    assert is_protected_key("observation.normal") and is_protected_key("observation.images.wrist_depth")
    assert not is_protected_key("observation.images.wrist")


def test_keyer_settings_reach_the_keyer():
    from lerobot_normals.augment.keying import ChromaKeyConfig

    assert GreenScreenAugmentStep()._augmenter.keyer.config == ChromaKeyConfig()  # same default
    assert GreenScreenTransform().augmenter.keyer.config == ChromaKeyConfig()
    studio = GreenScreenAugmentStep(key_rgb=[0, 177, 64], chroma="absolute")
    assert studio._augmenter.keyer.config == ChromaKeyConfig.studio()
    step = GreenScreenAugmentStep(rel_inner=0.2, rel_outer=0.5, nominal_rgb=[0, 71, 187])
    cfg = step._augmenter.keyer.config
    assert (cfg.rel_inner, cfg.rel_outer, cfg.nominal_rgb) == (0.2, 0.5, (0, 71, 187))
    with pytest.raises(ValueError, match="ChromaKeyConfig.chroma: expected one of"):
        GreenScreenAugmentStep(chroma="hsv")


def test_save_and_reload_round_trip(tmp_path, batch):
    from lerobot.processor import PolicyProcessorPipeline

    step = GreenScreenAugmentStep(
        camera_keys=["front"], p=0.25, backgrounds="stripes", seed=3, key_rgb=[10, 200, 60]
    )
    _pipeline(step).save_pretrained(tmp_path)
    loaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    (step2,) = loaded.steps
    assert isinstance(step2, GreenScreenAugmentStep)
    assert step2.get_config() == step.get_config()
    # overrides the CLIs use work on this step's registry name
    off = PolicyProcessorPipeline.from_pretrained(
        tmp_path,
        config_filename="policy_preprocessor.json",
        overrides={"greenscreen_augment": {"enabled": False}},
    )
    assert off.steps[0].enabled is False


def test_image_transform_via_lerobot_config(sim_views):
    from lerobot.transforms.transforms import ImageTransformConfig, ImageTransforms, ImageTransformsConfig

    cfg = ImageTransformsConfig(
        enable=True,
        max_num_transforms=1,
        tfs={
            "greenscreen": ImageTransformConfig(weight=1.0, type="GreenScreen", kwargs={"p": 1.0, "seed": 0})
        },
    )
    tf = ImageTransforms(cfg)
    frame_u8 = torch.from_numpy(sim_views[0].rgb).permute(2, 0, 1).contiguous()
    out = tf(frame_u8)
    assert out.dtype == torch.uint8 and out.shape == frame_u8.shape and not torch.equal(out, frame_u8)
    frame_f = frame_u8.float() / 255
    out_f = GreenScreenTransform(p=1.0, seed=0)(frame_f)
    assert out_f.dtype == torch.float32 and torch.allclose(out_f * 255, out.float(), atol=0.51)
    stacked = GreenScreenTransform(p=1.0, seed=0)(torch.stack([frame_f, frame_f]))
    assert torch.equal(stacked[0], stacked[1])
    depth_like = torch.rand(1, 16, 16)
    assert GreenScreenTransform(p=1.0)(depth_like) is depth_like  # not RGB: documented no-op
    with pytest.raises(TypeError):
        GreenScreenTransform()(frame_f, frame_f)
