"""AdamW with torch's fused kernel, as a LeRobot optimizer config (``--optimizer.type=fused_adamw``).

Why: LeRobot's ``adamw`` builds ``torch.optim.AdamW`` with its defaults, which on the CPU is the
per-parameter loop. With frozen, cached encoders the optimizer step over the trainable head is
the largest part of a training step; the fused kernel does it ~4x faster (3 ms instead of 14 ms
for the 4.2M-parameter visuo_normal head on one CPU thread). Same update rule, same state-dict
layout, so checkpoints resume with either type.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from lerobot.optim import AdamWConfig, OptimizerConfig
from lerobot.optim.optimizers import OptimizerParams

FUSED_DEVICE_TYPES = ("cpu", "cuda")


@OptimizerConfig.register_subclass("fused_adamw")
@dataclass
class FusedAdamWConfig(AdamWConfig):
    """LeRobot's AdamW options plus ``fused``: None = fused when every parameter allows it."""

    fused: bool | None = None

    def build(self, params: OptimizerParams) -> torch.optim.Optimizer:
        if not isinstance(params, (list, tuple, dict)):
            params = list(params)  # e.g. policy.parameters(): inspected below, then handed to AdamW
        kwargs = asdict(self)
        kwargs.pop("grad_clip_norm")
        fused = kwargs.pop("fused")
        if fused is None:
            fused = _fused_supported(params)
        return torch.optim.AdamW(params, fused=fused, **kwargs)


def _fused_supported(params: OptimizerParams) -> bool:
    """torch's fused AdamW needs floating-point parameters on one device type that has the kernel."""
    tensors = list(_tensors(params))
    kinds = {t.device.type for t in tensors}
    return (
        bool(tensors)
        and len(kinds) == 1
        and kinds <= set(FUSED_DEVICE_TYPES)
        and all(t.is_floating_point() for t in tensors)
    )


def _tensors(item: object):
    """Every tensor in params, param groups, name -> param dicts or (name, param) pairs."""
    if isinstance(item, torch.Tensor):
        yield item
    elif isinstance(item, dict):
        yield from _tensors(item["params"] if "params" in item else list(item.values()))
    elif isinstance(item, (list, tuple)):
        for sub in item:
            yield from _tensors(sub)
