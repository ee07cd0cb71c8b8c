"""Spatial augmentation that keeps surface normals valid: a horizontal flip negates n_x.

Mirroring an image left-right mirrors the camera's x axis, so a normal's x component changes sign
(flipping the pixels alone, as the paper's code does, leaves every normal pointing the wrong way in
x). Invalid pixels (0, 0, 0) stay invalid. One implementation for the policy, the SSL views and the
tests; the geometry core imports no consumer.
"""

from __future__ import annotations

from torch import Tensor

__all__ = ["hflip_normals", "hflip_visual"]


def hflip_normals(normals: Tensor) -> Tensor:
    """Mirror a normal map left-right: flip the width axis and negate n_x (channel 0 of ``(..., 3, H, W)``)."""
    if normals.ndim < 3 or normals.shape[-3] != 3:
        raise ValueError(f"normals: expected shape (..., 3, H, W), got {tuple(normals.shape)}")
    flipped = normals.flip(-1).clone()
    flipped[..., 0, :, :] = -flipped[..., 0, :, :]
    return flipped


def hflip_visual(rgb: Tensor | None, normals: Tensor | None) -> tuple[Tensor | None, Tensor | None]:
    """Mirror RGB and normals together (RGB: flip only; normals: flip and negate n_x)."""
    return (None if rgb is None else rgb.flip(-1)), (None if normals is None else hflip_normals(normals))
