"""BYOL: its loss, its target update, where gradients go, and the method registry."""

from __future__ import annotations

import math

import pytest
import torch

from lerobot_normals.ssl.methods import BYOL, SSL_METHODS, make_ssl_method, register_ssl_method, target_ema

SMALL = {"hidden_dim": 32, "projection_dim": 16}


def test_regression_loss_is_two_minus_two_cosine():
    t = torch.tensor([[1.0, 0.0], [0.0, 2.0], [3.0, 4.0]])
    p = torch.tensor([[5.0, 0.0], [1.0, 0.0], [-3.0, -4.0]])
    assert torch.allclose(BYOL.regression_loss(p, t), torch.tensor([0.0, 2.0, 4.0]), atol=1e-6)


def test_target_ema_rises_from_base_to_one():
    assert target_ema(0, 100, 0.99) == pytest.approx(0.99)
    assert target_ema(50, 100, 0.99) == pytest.approx(0.995)
    assert target_ema(100, 100, 0.99) == pytest.approx(1.0)
    values = [target_ema(k, 100, 0.9) for k in range(101)]
    assert all(a <= b for a, b in zip(values, values[1:], strict=False))


def test_after_step_moves_the_target_by_the_ema_rule():
    torch.manual_seed(0)
    byol = BYOL("normal", **SMALL)
    with torch.no_grad():
        for p in byol.encoder.parameters():
            p.add_(1.0)
    before = byol.target_encoder.conv1.weight.clone()
    online = byol.encoder.conv1.weight.detach().clone()
    byol.after_step(25, 100)
    tau = 1 - 0.01 * (math.cos(math.pi / 4) + 1) / 2
    assert torch.allclose(byol.target_encoder.conv1.weight, tau * before + (1 - tau) * online, atol=1e-6)
    # batch-norm statistics are copied, not averaged
    assert torch.equal(byol.target_encoder.bn1.running_mean, byol.encoder.bn1.running_mean)


@pytest.mark.parametrize("modality, channels", [("rgb", 3), ("normal", 3), ("early", 6)])
def test_loss_trains_the_online_side_only(modality, channels):
    torch.manual_seed(0)
    byol = BYOL(modality, **SMALL)
    frames = torch.rand(4, channels, 32, 32)
    if modality != "rgb":
        n = frames[:, -3:] * 2 - 1
        frames[:, -3:] = n / n.norm(dim=1, keepdim=True)
    loss = byol.loss(frames)
    assert loss.ndim == 0 and torch.isfinite(loss) and 0 <= loss.item() <= 8
    loss.backward()
    assert byol.encoder.conv1.weight.grad is not None and byol.predictor[0].weight.grad is not None
    assert all(p.grad is None for p in byol.target_encoder.parameters())
    assert all(p.grad is None for p in byol.target_projector.parameters())
    trainable = {id(p) for p in byol.trainable_parameters()}
    assert not trainable & {id(p) for p in byol.target_encoder.parameters()}
    state = byol.encoder_state_dict()
    assert state["conv1.weight"].shape[1] == channels and not any(k.startswith("fc.") for k in state)


def test_bad_frames_and_options_are_refused():
    byol = BYOL("early", **SMALL)
    with pytest.raises(ValueError, match=r"expected frames \(B, 6, H, W\), got \(4, 3, 16, 16\)"):
        byol.loss(torch.rand(4, 3, 16, 16))
    with pytest.raises(ValueError, match="at least 2 frames"):
        byol.loss(torch.rand(1, 6, 16, 16))
    with pytest.raises(ValueError, match="ema_base"):
        BYOL("rgb", ema_base=1.0)


def test_registry():
    assert SSL_METHODS["byol"] is BYOL
    assert isinstance(make_ssl_method("byol", "rgb", **SMALL), BYOL)
    with pytest.raises(ValueError, match=r"unknown SSL method 'dynamo'; available: \['byol'\]"):
        make_ssl_method("dynamo", "rgb")
    with pytest.raises(ValueError, match="already registered"):
        register_ssl_method("byol")(BYOL)
