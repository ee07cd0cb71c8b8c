"""Normal-map frame conventions and conversion to the canonical one.

Every estimator backend converts its output to the canonical frame on output, so the rest of the
project never has to think about this. The canonical frame is ``opencv``: camera axes x right,
y down, z forward, with normals facing the camera (n . ray < 0).

Known conventions, written as the per-axis sign that maps them to the canonical frame:

========  ==========================================  ====================================
name      axes of the stored vector                   used by
========  ==========================================  ====================================
opencv    x right, y down, z forward (camera-facing)  this project, Omnidata v2, MoGe-2,
                                                      Metric3D v2, Open3D
lub       x left, y up, z towards the viewer          DSINE, StableNormal, Lotus, GeoWizard
opengl    x right, y up, z towards the viewer         Marigold (diffusers), Hypersim, Blender
========  ==========================================  ====================================

All three are diagonal sign flips of one another, so converting is a multiplication.
"""

from __future__ import annotations

import torch

__all__ = ["CANONICAL_CONVENTION", "CONVENTION_SIGNS", "convert_normals", "to_canonical", "from_canonical"]

CANONICAL_CONVENTION = "opencv"

#: sign per axis that maps a vector stored in that convention to the canonical one (and back).
CONVENTION_SIGNS: dict[str, tuple[float, float, float]] = {
    "opencv": (1.0, 1.0, 1.0),
    "lub": (-1.0, -1.0, -1.0),
    "opengl": (1.0, -1.0, -1.0),
}
_ALIASES = {
    "rdf": "opencv",
    "canonical": "opencv",
    "dsine": "lub",
    "stablenormal": "lub",
    "lotus": "lub",
    "rub": "opengl",
    "marigold": "opengl",
    "blender": "opengl",
}


def _resolve(name: str) -> str:
    key = _ALIASES.get(name.lower(), name.lower())
    if key not in CONVENTION_SIGNS:
        known = sorted(set(CONVENTION_SIGNS) | set(_ALIASES))
        raise ValueError(f"unknown normal convention {name!r}; expected one of {known}")
    return key


def convert_normals(normals: torch.Tensor, src: str, dst: str, *, channel_dim: int = -3) -> torch.Tensor:
    """Convert a normal map between conventions (returns a new tensor; zeros stay zeros).

    ``channel_dim`` is the axis that holds (x, y, z): -3 for (..., 3, H, W), -1 for (..., H, W, 3).
    """
    if normals.shape[channel_dim] != 3:
        raise ValueError(
            f"normals: expected 3 components along dim {channel_dim}, got shape {tuple(normals.shape)}"
        )
    src_signs = CONVENTION_SIGNS[_resolve(src)]
    dst_signs = CONVENTION_SIGNS[_resolve(dst)]
    signs = torch.tensor([a * b for a, b in zip(src_signs, dst_signs, strict=True)], dtype=normals.dtype)
    shape = [1] * normals.ndim
    shape[channel_dim] = 3
    return normals * signs.to(normals.device).view(shape)


def to_canonical(normals: torch.Tensor, src: str, *, channel_dim: int = -3) -> torch.Tensor:
    """Convert from convention ``src`` to the canonical (OpenCV, camera-facing) frame."""
    return convert_normals(normals, src, CANONICAL_CONVENTION, channel_dim=channel_dim)


def from_canonical(normals: torch.Tensor, dst: str, *, channel_dim: int = -3) -> torch.Tensor:
    """Convert from the canonical frame to convention ``dst``."""
    return convert_normals(normals, CANONICAL_CONVENTION, dst, channel_dim=channel_dim)
