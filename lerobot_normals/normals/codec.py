"""Lossless-enough storage of unit normals as 8-bit RGB images.

Encoding: q = round((n + 1) / 2 * 255) per channel; invalid pixels are (0, 0, 0), which no unit
vector can produce. Decoding maps back and renormalises, so the worst-case angular error after a
round trip is below 0.4 degrees. Store the result as PNG (LeRobot ``image`` features), never through a
chroma-subsampled video codec: LeRobot's default AV1 yuv420p costs ~1.8 degrees mean and ~30 at p99.
"""

from __future__ import annotations

import torch

from lerobot_normals.normals._ops import channel_norm

__all__ = ["encode_normals", "decode_normals", "INVALID_DECODE_NORM"]

#: decoded vectors shorter than this (before renormalising) are treated as invalid.
INVALID_DECODE_NORM = 0.5


def encode_normals(
    normals: torch.Tensor, valid: torch.Tensor | None = None, *, channel_dim: int = -3
) -> torch.Tensor:
    """Encode normals in [-1, 1] as uint8 RGB; pixels outside ``valid`` (or all-zero) become (0, 0, 0).

    Accepts (..., 3, H, W) by default; pass ``channel_dim=-1`` for (..., H, W, 3).
    """
    _check_channels(normals, channel_dim, "normals")
    if not normals.is_floating_point():
        raise ValueError(f"normals: expected a floating dtype in [-1, 1], got {normals.dtype}")
    if not torch.isfinite(normals).all():
        raise ValueError("normals: contains NaN or inf; mark such pixels invalid (zero) before encoding")
    norm = channel_norm(normals.float(), channel_dim)
    keep = norm > INVALID_DECODE_NORM
    if valid is not None:
        keep = keep & _as_mask(valid, norm.shape, channel_dim)
    q = torch.round((normals.float().clamp(-1.0, 1.0) + 1.0) * 127.5).to(torch.uint8)
    return q * keep


def decode_normals(encoded: torch.Tensor, *, channel_dim: int = -3) -> tuple[torch.Tensor, torch.Tensor]:
    """Decode uint8 RGB (or LeRobot's float images in [0, 1], i.e. q / 255) back to unit normals.

    Returns ``(normals, valid)`` with invalid pixels exactly zero; ``valid`` keeps a size-1 channel axis.
    """
    _check_channels(encoded, channel_dim, "encoded")
    if encoded.dtype == torch.uint8:
        unit = encoded.float() / 255.0
    elif encoded.is_floating_point():
        unit = encoded.float()
        if unit.numel() and (unit.min() < 0.0 or unit.max() > 1.0):
            raise ValueError(
                "encoded: float input must be an image in [0, 1] (q / 255), got values in "
                f"[{unit.min().item():.3f}, {unit.max().item():.3f}]"
            )
    else:
        raise ValueError(f"encoded: expected uint8 or float in [0, 1], got {encoded.dtype}")
    stored = (unit > 0).any(dim=channel_dim, keepdim=True)
    vec = unit * 2.0 - 1.0
    norm = channel_norm(vec, channel_dim)
    valid = stored & (norm > INVALID_DECODE_NORM)
    return vec / norm.clamp_min(1e-12) * valid, valid


def _check_channels(tensor: torch.Tensor, channel_dim: int, name: str) -> None:
    if not isinstance(tensor, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(tensor).__name__}")
    if tensor.ndim < 3 or tensor.shape[channel_dim] != 3:
        layout = "(..., 3, H, W)" if channel_dim == -3 else "(..., H, W, 3)"
        raise ValueError(f"{name}: expected shape {layout}, got {tuple(tensor.shape)}")


def _as_mask(valid: torch.Tensor, shape: torch.Size, channel_dim: int) -> torch.Tensor:
    mask = valid.bool()
    if mask.ndim == len(shape) - 1:
        mask = mask.unsqueeze(channel_dim)
    try:
        return mask.expand(shape)
    except RuntimeError as err:
        raise ValueError(f"valid: shape {tuple(valid.shape)} does not match normals {tuple(shape)}") from err
