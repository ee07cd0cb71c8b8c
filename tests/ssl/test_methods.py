"""BYOL: its loss, its target update, where gradients go, and the method registry."""

from __future__ import annotations

import math

import pytest
import torch

from lerobot_normals.ssl.methods import (
    BYOL,
    SSL_METHODS,
    DynaMo,
    make_ssl_method,
    off_diagonal_covariance_mean,
    register_ssl_method,
    target_ema,
)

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
    with pytest.raises(ValueError, match=r"unknown SSL method 'simclr'; available: \['byol', 'dynamo'\]"):
        make_ssl_method("simclr", "rgb")
    with pytest.raises(ValueError, match="already registered"):
        register_ssl_method("byol")(BYOL)


def test_off_diagonal_covariance_is_dynamo_s_mean_over_the_off_diagonal_entries():
    a = torch.tensor([1.0, -1.0, 1.0, -1.0])
    b = torch.tensor([1.0, 1.0, -1.0, -1.0])  # uncorrelated with a
    # columns (a, b, a), N = 4: cov(a, a) = 4 / 3 (unbiased), cov(a, b) = cov(b, a) = 0, so the only
    # nonzero off-diagonal entries are (0, 2) and (2, 0), 4/3 each. DynaMo's off_diag(cov).square().mean()
    # averages the D (D - 1) = 6 off-diagonal entries: 2 (4/3)^2 / 6 = 16/27 (VICReg's sum / D gives
    # 32/27). float32 holds 4/3 to 6e-8 relative and the sum has 9 terms: rel 1e-6 covers it.
    x = torch.stack([a, b, a], 1)
    assert off_diagonal_covariance_mean(x).item() == pytest.approx(16 / 27, rel=1e-6)
    assert off_diagonal_covariance_mean(torch.stack([a, b], 1)).item() == pytest.approx(0.0, abs=1e-12)
    # against torch.cov and an explicit off-diagonal mask, on random features of DynaMo's width
    torch.manual_seed(0)
    e = torch.randn(16, 512, dtype=torch.float64)
    cov = torch.cov(e.T)
    off = cov[~torch.eye(512, dtype=torch.bool)]
    assert off.numel() == 512 * 511
    # float64: both sum the same 261,632 squares in another order, ~1e-16 relative each: rel 1e-12
    assert off_diagonal_covariance_mean(e).item() == pytest.approx(off.square().mean().item(), rel=1e-12)
    with pytest.raises(ValueError, match=r"x: the covariance term needs features of >= 2 dimensions"):
        off_diagonal_covariance_mean(torch.randn(4, 1))


def test_dynamo_loss_adds_0_04_times_dynamo_s_covariance_mean():
    torch.manual_seed(0)
    dynamo = make_ssl_method("dynamo", "rgb", **TINY_DYNAMO)
    assert dynamo.covariance_weight == 0.04
    frames = torch.rand(4, 2, 3, 32, 32)
    with torch.no_grad():  # train mode: batch statistics, so the encoder's output is the same each call
        with_term = dynamo.loss(frames)
        dynamo.covariance_weight = 0.0
        without = dynamo.loss(frames)
        embedding = dynamo.encoder(frames.flatten(0, 1))
    expected = 0.04 * off_diagonal_covariance_mean(embedding)
    # the two losses differ by the term alone; float32 losses near 1 are exact to ~1e-7, so atol 1e-6
    # (VICReg's form, 511x larger at D = 512, misses by orders of magnitude more)
    assert (with_term - without).item() == pytest.approx(expected.item(), abs=1e-6)
    assert expected.item() > 1e-5  # the term is not vanishing, so the check above has teeth


TINY_DYNAMO = {"dim": 24, "n_layers": 2, "n_heads": 2, "latent_action_dim": 8}


def test_dynamo_inverse_model_is_causal_and_the_target_is_not_trained_through():
    torch.manual_seed(0)
    dynamo = make_ssl_method("dynamo", "rgb", window=3, **TINY_DYNAMO)
    assert isinstance(dynamo, DynaMo) and dynamo.window == 3 and dynamo.grad_clip_norm == 0.1
    e = torch.randn(2, 3, 512)
    z = dynamo.inverse_dynamics(e)
    later = e.clone()
    later[:, 2] += 1.0
    z_later = dynamo.inverse_dynamics(later)
    assert torch.allclose(z[:, :2], z_later[:, :2], atol=1e-6) and not torch.allclose(z[:, 2], z_later[:, 2])

    frames = torch.rand(4, 3, 3, 32, 32)
    loss = dynamo.loss(frames)
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    assert dynamo.encoder.conv1.weight.grad is not None
    assert (
        dynamo.forward_dynamics.out.weight.grad is not None
        and dynamo.inverse_dynamics.inp.weight.grad is not None
    )


def test_dynamo_refuses_single_frames_and_a_window_of_one():
    dynamo = make_ssl_method("dynamo", "normal", **TINY_DYNAMO)
    with pytest.raises(ValueError, match=r"expected windows \(B, 2, 3, H, W\), got \(4, 3, 16, 16\)"):
        dynamo.loss(torch.rand(4, 3, 16, 16))
    with pytest.raises(ValueError, match="needs >= 2 frames"):
        make_ssl_method("dynamo", "rgb", window=1)


def test_dynamo_green_screen_gives_one_background_per_window():
    torch.manual_seed(0)
    dynamo = make_ssl_method("dynamo", "early", greenscreen_p=1.0, **TINY_DYNAMO)
    frames = torch.zeros(3, 2, 6, 16, 16)
    frames[:, :, :3] = torch.tensor([0.1, 0.8, 0.1])[:, None, None]  # all key green
    frames[:, :, 5] = -1.0  # normals facing the camera
    seen = {}
    dynamo.encoder.register_forward_pre_hook(
        lambda module, args: seen.setdefault("x", args[0].detach().clone())
    )
    dynamo.loss(frames)
    x = seen["x"].view(3, 2, 6, 16, 16)
    assert torch.allclose(x[:, 0, :3], x[:, 1, :3]) and not torch.allclose(x[0, 0, :3], x[1, 0, :3])
    assert torch.equal(x[:, :, 3:], frames[:, :, 3:])
    with pytest.raises(ValueError, match="has no RGB channels"):
        make_ssl_method("dynamo", "normal", greenscreen_p=0.5, **TINY_DYNAMO)


@pytest.mark.parametrize("name, options", [("byol", SMALL), ("dynamo", TINY_DYNAMO)])
def test_paper_input_normalization_is_the_policy_s_inside_the_method(name, options):
    """The trunk sees the policy's (x - mean) / std (RGB ImageNet, normals on (n + 1) / 2), as the policy's
    encoders give it; ``none`` feeds it the frames as they are."""
    from lerobot_normals.policies.visuo_normal.encoders import InputNormalization

    torch.manual_seed(0)
    method = make_ssl_method(name, "early", input_normalization="paper", **options).eval()
    assert method.input_normalization == "paper"
    x = torch.cat(
        [torch.rand(2, 3, 32, 32), torch.nn.functional.normalize(torch.randn(2, 3, 32, 32), dim=1)], 1
    )
    mean = torch.tensor([0.485, 0.456, 0.406, 0.4583, 0.5643, 0.8529]).view(6, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225, 0.1479, 0.3041, 0.07]).view(6, 1, 1)
    by_hand = (torch.cat([x[:, :3], (x[:, 3:] + 1.0) / 2.0], 1) - mean) / std
    with torch.no_grad():
        # same float32 operations as InputNormalization, same trunk: bit for bit
        assert torch.equal(method.embed(x), method.encoder(by_hand))
        assert torch.equal(method.embed(x), method.encoder(InputNormalization("early", "paper")(x)))
        plain = make_ssl_method(name, "early", **options).eval()
        assert plain.input_normalization == "none"
        plain.encoder.load_state_dict(method.encoder.state_dict())
        assert torch.equal(plain.embed(x), method.encoder(x))
    assert "input_norm.mean" not in method.state_dict()  # no state: resumable checkpoints keep their keys
