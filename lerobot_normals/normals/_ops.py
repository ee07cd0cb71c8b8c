"""Small tensor helpers shared by the normals code."""

from __future__ import annotations

import torch


def channel_norm(t: torch.Tensor, dim: int, keepdim: bool = True) -> torch.Tensor:
    """Euclidean norm along ``dim``.

    Why not ``torch.linalg.vector_norm``: on CPU (torch 2.11) it reduces a strided channel axis of a
    (B, 3, H, W) tensor ~30x slower than this sum of squares, which dominated annotation time.
    """
    return (t * t).sum(dim=dim, keepdim=keepdim).sqrt_()
