"""fused_adamw: LeRobot's AdamW options with torch's fused kernel; same updates, same checkpoints."""

from __future__ import annotations

import torch
from lerobot.optim import OptimizerConfig

from lerobot_normals.optim import FusedAdamWConfig


def _model(seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(5, 7), torch.nn.GELU(), torch.nn.Linear(7, 3))


def _train(model: torch.nn.Module, opt: torch.optim.Optimizer, steps: int = 5) -> None:
    gen = torch.Generator().manual_seed(1)
    for _ in range(steps):
        loss = model(torch.randn(4, 5, generator=gen)).pow(2).mean()
        loss.backward()
        opt.step()
        opt.zero_grad()


def test_registered_for_the_cli():
    assert OptimizerConfig.get_choice_class("fused_adamw") is FusedAdamWConfig


def test_same_updates_as_lerobot_adamw():
    cfg = FusedAdamWConfig(lr=1e-2, weight_decay=1e-2)
    fused_model, loop_model = _model(), _model()
    fused = cfg.build(fused_model.parameters())  # a generator, as LeRobot may pass
    assert fused.defaults["fused"] is True
    loop = torch.optim.AdamW(loop_model.parameters(), lr=1e-2, weight_decay=1e-2)
    _train(fused_model, fused)
    _train(loop_model, loop)
    for a, b in zip(fused_model.parameters(), loop_model.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_state_dict_moves_between_fused_and_plain():
    model = _model()
    fused = FusedAdamWConfig(lr=1e-2).build([{"params": list(model.parameters())}])
    _train(model, fused)
    plain = torch.optim.AdamW(model.parameters(), lr=1e-2)
    plain.load_state_dict(fused.state_dict())
    again = FusedAdamWConfig(lr=1e-2).build(model.parameters())
    again.load_state_dict(plain.state_dict())
    assert torch.equal(
        again.state[next(iter(model.parameters()))]["exp_avg_sq"],
        fused.state[next(iter(model.parameters()))]["exp_avg_sq"],
    )


def test_falls_back_where_the_kernel_does_not_apply():
    cpu = torch.nn.Parameter(torch.zeros(3))
    meta = torch.nn.Parameter(torch.zeros(3, device="meta"))
    assert FusedAdamWConfig(lr=1e-3).build([cpu]).defaults["fused"] is True
    assert not FusedAdamWConfig(lr=1e-3).build([meta]).defaults["fused"]  # no fused kernel there
    assert not FusedAdamWConfig(lr=1e-3).build([cpu, meta]).defaults["fused"]  # mixed devices
    assert FusedAdamWConfig(lr=1e-3, fused=False).build([cpu]).defaults["fused"] is False
