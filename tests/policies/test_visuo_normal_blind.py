"""--policy.fusion=none: the state-only (blind) baseline has no image path at all."""

from __future__ import annotations

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

import lerobot_policy_normals  # noqa: F401  (registers visuo_normal like the CLIs do)
from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
from lerobot_normals.policies.visuo_normal.modeling_visuo_normal import VisuoNormalPolicy

SIZE = 32
HEAD = {"dim_model": 32, "n_heads": 2, "n_layers": 1, "dim_feedforward": 64, "action_head_hidden_dim": 32}


def _config(**overrides) -> VisuoNormalConfig:
    cfg = VisuoNormalConfig(
        device="cpu", push_to_hub=False, dropout=0.0, fusion="none", **{**HEAD, **overrides}
    )
    cfg.input_features = {
        "observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE)),
        "observation.state": PolicyFeature(FeatureType.STATE, (7,)),
    }
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    return cfg


def _policy(**overrides) -> VisuoNormalPolicy:
    torch.manual_seed(0)
    return VisuoNormalPolicy(_config(**overrides))


def _batch(n: int = 4, seed: int = 1) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "observation.images.wrist": torch.rand(n, 3, SIZE, SIZE, generator=g),
        "observation.state": torch.randn(n, 7, generator=g),
        "action": torch.randn(n, 10, 7, generator=g),
        "index": torch.arange(n),
    }


def test_blind_policy_has_no_encoder_and_ignores_the_image() -> None:
    policy = _policy()
    assert policy.encoder.trunks() == [] and policy.obs_proj is None
    assert not any(k.startswith("encoder.") for k in policy.state_dict())
    policy.eval()
    batch = _batch()
    expected = policy.predict_action_chunk(batch)
    # a different image, or none, gives exactly the same actions: the image never enters
    other = dict(batch, **{"observation.images.wrist": torch.rand(4, 3, SIZE, SIZE)})
    assert torch.equal(policy.predict_action_chunk(other), expected)
    no_image = {k: v for k, v in batch.items() if k != "observation.images.wrist"}
    assert torch.equal(policy.predict_action_chunk(no_image), expected)
    # ... while the state does
    moved = dict(batch, **{"observation.state": batch["observation.state"] + 1.0})
    assert not torch.allclose(policy.predict_action_chunk(moved), expected)


def test_blind_policy_trains_and_reloads(tmp_path) -> None:
    policy = _policy()
    policy.train()
    batch = _batch(8)
    opt = torch.optim.Adam([p for g in policy.get_optim_params() for p in g["params"]], lr=1e-3)
    first = None
    for _ in range(150):
        loss, _ = policy.forward(batch)
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    # random targets of unit variance: the untrained head starts near 1; 150 Adam steps on 8 samples
    # must at least halve it (a head that cannot learn from the state alone would stay near 1)
    assert float(loss) < 0.5 * first
    policy.eval()
    expected = policy.predict_action_chunk(batch)
    policy.save_pretrained(tmp_path)
    loaded = VisuoNormalPolicy.from_pretrained(tmp_path)
    assert loaded.config.fusion == "none"
    assert torch.equal(loaded.predict_action_chunk(batch), expected)


def test_blind_policy_needs_the_state() -> None:
    with pytest.raises(ValueError, match="fusion='none' is the state-only"):
        VisuoNormalConfig(fusion="none", use_state=False)
    cfg = _config()
    cfg.input_features = {"observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE))}
    with pytest.raises(ValueError, match="needs an 'observation.state' input"):
        VisuoNormalPolicy(cfg)
