"""Angular-error metrics for normal maps (the DSINE / Marigold definitions).

Pooling: errors of all valid pixels of the whole batch are pooled before the statistics are taken
(DSINE's convention), not averaged per image.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from lerobot_normals.normals._ops import channel_norm

__all__ = ["angular_error_deg", "normal_error_stats", "THRESHOLDS_DEG"]

THRESHOLDS_DEG = (11.25, 22.5, 30.0)


def angular_error_deg(pred: torch.Tensor, target: torch.Tensor, *, channel_dim: int = -3) -> torch.Tensor:
    """Per-pixel angle in degrees between two normal maps (any length; compared as directions)."""
    if pred.shape != target.shape:
        raise ValueError(
            f"pred {tuple(pred.shape)} and target {tuple(target.shape)} must have the same shape"
        )
    if pred.shape[channel_dim] != 3:
        raise ValueError(f"pred: expected 3 components along dim {channel_dim}, got {tuple(pred.shape)}")
    pred, target = pred.double(), target.double()
    cos = (pred * target).sum(channel_dim) / (
        channel_norm(pred, channel_dim, keepdim=False) * channel_norm(target, channel_dim, keepdim=False)
    ).clamp_min(1e-12)
    return torch.rad2deg(torch.arccos(cos.clamp(-1.0, 1.0))).float()


def normal_error_stats(
    pred: torch.Tensor,
    target: torch.Tensor,
    valid: torch.Tensor | None = None,
    *,
    channel_dim: int = -3,
) -> dict[str, float]:
    """Mean, median, RMSE (degrees) and % of pixels under 11.25 / 22.5 / 30 degrees, over valid pixels.

    ``valid`` defaults to pixels where both maps are non-zero. Raises if no pixel is valid, rather
    than returning NaN.
    """
    err = angular_error_deg(pred, target, channel_dim=channel_dim)
    both_nonzero = (pred != 0).any(channel_dim) & (target != 0).any(channel_dim)
    if valid is not None:
        mask = valid.bool()
        if mask.ndim == err.ndim + 1:
            mask = mask.squeeze(channel_dim)
        if mask.shape != err.shape:
            raise ValueError(
                f"valid: shape {tuple(valid.shape)} does not match the error map {tuple(err.shape)}"
            )
        mask = mask & both_nonzero
    else:
        mask = both_nonzero
    e = err[mask].double()
    if e.numel() == 0:
        raise ValueError("normal_error_stats: no valid pixel to evaluate")
    stats = {
        "mean": e.mean().item(),
        "median": float(np.median(e.cpu().numpy())),  # the midpoint average, as numpy/DSINE define it
        "rmse": math.sqrt((e**2).mean().item()),
        "n_valid": int(e.numel()),
    }
    for t in THRESHOLDS_DEG:
        stats[f"pct_under_{t:g}"] = 100.0 * (e < t).double().mean().item()
    return stats
