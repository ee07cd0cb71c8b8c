"""--policy.pooling=spatial_softmax: keypoints on frozen feature maps, cached in float16, saved and reloaded."""

from __future__ import annotations

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

import lerobot_policy_normals  # noqa: F401  (registers visuo_normal like the CLIs do)
from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
from lerobot_normals.policies.visuo_normal.modeling_visuo_normal import VisuoNormalPolicy

SIZE = 64
HEAD = {"dim_model": 32, "n_heads": 2, "n_layers": 1, "dim_feedforward": 64, "action_head_hidden_dim": 32}


def _policy(**overrides) -> VisuoNormalPolicy:
    cfg = VisuoNormalConfig(device="cpu", push_to_hub=False, dropout=0.0, **{**HEAD, **overrides})
    cfg.input_features = {
        "observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE)),
        "observation.normal": PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE)),
        "observation.state": PolicyFeature(FeatureType.STATE, (7,)),
    }
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    torch.manual_seed(0)
    return VisuoNormalPolicy(cfg)


def _batch(n: int = 6, seed: int = 1) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    normals = torch.nn.functional.normalize(torch.randn(n, 3, SIZE, SIZE, generator=g), dim=1)
    return {
        "observation.images.wrist": torch.rand(n, 3, SIZE, SIZE, generator=g),
        "observation.normal": normals,
        "observation.state": torch.randn(n, 7, generator=g),
        "action": torch.randn(n, 10, 7, generator=g),
        "index": torch.arange(n),
    }


@pytest.mark.parametrize(
    ("fusion", "layer", "shape"),
    [
        ("late", 4, (1024, 2, 2)),
        ("rgb", 3, (256, 4, 4)),
        ("normal", 2, (128, 8, 8)),
        ("early", 1, (64, 16, 16)),
    ],
)
def test_feature_maps_are_cached_in_float16_and_predictions_use_exactly_them(fusion, layer, shape) -> None:
    policy = _policy(fusion=fusion, pooling="spatial_softmax", spatial_layer=layer)
    # stage k is stride 2^(k+1) (conv1 and the max pool halve twice, stages 2-4 once each): 64 px -> 16, 8, 4
    # and 2 px square maps of 64, 128, 256 and 512 channels (channels of both trunks for late)
    assert policy.encoder.raw_shape == shape
    policy.train()
    batch = _batch()
    policy.forward(batch)  # fills the cache
    cache = policy.feature_cache
    assert (
        len(cache) == 6
        and cache.store[0][0].dtype == torch.float16
        and cache.store[0][0].shape == shape  # one entry per dataset frame
    )
    assert cache.bytes_per_frame() == 2 * shape[0] * shape[1] * shape[2] + 16  # float16 map + 2 float64 sums
    # a cached step computes exactly what the head gives on the fresh maps rounded to float16
    with torch.no_grad():
        fresh_maps, _, _ = policy._encode(batch, use_cache=False)
        cached_maps, _, _ = policy._encode(batch, use_cache=True)
        assert torch.equal(cached_maps, fresh_maps.half().float())
        assert cache.hits >= 6
        # float16 moves the maps by at most 2^-11 relative, the 512-d features by 2-5e-5 here (measured,
        # on features up to 0.1-0.3): bound 1e-3, 20x that, and still 100x below the features themselves
        fused = policy.encoder.fuse(fresh_maps)
        diff = (policy.encoder.fuse(cached_maps) - fused).abs().max()
        assert diff < 1e-3 and fused.abs().max() > 0.05


def test_spatial_pooling_trains_and_the_trunk_stays_frozen() -> None:
    policy = _policy(fusion="late", pooling="spatial_softmax", spatial_keypoints=16)
    trunk_before = {k: v.clone() for k, v in policy.encoder.rgb_encoder.state_dict().items()}
    pool_before = [p.detach().clone() for p in policy.encoder.pools.parameters()]
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)
    policy.train()
    batch = _batch(8)
    losses = []
    for _ in range(30):
        loss, _ = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
    assert all(torch.equal(v, policy.encoder.rgb_encoder.state_dict()[k]) for k, v in trunk_before.items())
    assert any(
        not torch.equal(a, b) for a, b in zip(pool_before, policy.encoder.pools.parameters(), strict=True)
    )


def test_spatial_policy_saves_and_reloads(tmp_path) -> None:
    policy = _policy(fusion="early", pooling="spatial_softmax", spatial_layer=3, spatial_keypoints=8)
    policy.eval()
    batch = _batch(2)
    expected = policy.predict_action_chunk(batch)
    policy.save_pretrained(tmp_path)
    loaded = VisuoNormalPolicy.from_pretrained(tmp_path)
    assert loaded.config.pooling == "spatial_softmax" and loaded.config.spatial_layer == 3
    assert torch.equal(loaded.predict_action_chunk(batch), expected)


def test_average_pooling_is_unchanged() -> None:
    """The paper's default adds no parameters: checkpoints written before the option still load."""
    policy = _policy(fusion="late")
    assert policy.encoder.raw_shape == (1024,) and len(policy.encoder.pools) == 0
    assert not any(".pools." in k for k in policy.state_dict())
    assert policy.feature_cache.store_dtype == torch.float32


def test_bad_pooling_settings_are_refused() -> None:
    with pytest.raises(ValueError, match=r"pooling: expected one of \('avg', 'spatial_softmax'\), got 'max'"):
        VisuoNormalConfig(pooling="max")
    with pytest.raises(ValueError, match="spatial_layer: expected 1, 2, 3 or 4.*got 5"):
        VisuoNormalConfig(pooling="spatial_softmax", spatial_layer=5)
    with pytest.raises(ValueError, match="spatial_keypoints: expected >= 1"):
        VisuoNormalConfig(pooling="spatial_softmax", spatial_keypoints=0)
