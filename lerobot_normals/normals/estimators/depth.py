"""Normals from a metric depth image (exact on rendered depth, no weights)."""

from __future__ import annotations

import torch

from lerobot_normals.normals.estimators.base import NormalEstimator, register_estimator
from lerobot_normals.normals.geometry import depth_to_normals

__all__ = ["DepthNormalEstimator"]


@register_estimator("depth")
class DepthNormalEstimator(NormalEstimator):
    """Wraps :func:`lerobot_normals.normals.depth_to_normals`; options are its keyword arguments."""

    requires_depth = True
    handles_camera_models = True

    def __init__(
        self,
        min_depth: float = 1e-6,
        max_depth: float | None = None,
        max_grazing_angle_deg: float = 87.0,
        depth_is_range: bool = False,
    ) -> None:
        self.options = {
            "min_depth": float(min_depth),
            "max_depth": None if max_depth is None else float(max_depth),
            "max_grazing_angle_deg": float(max_grazing_angle_deg),
            "depth_is_range": bool(depth_is_range),
        }

    def _estimate(
        self,
        rgb: torch.Tensor | None,
        depth: torch.Tensor | None,
        intrinsics: torch.Tensor,
        camera_model: str = "pinhole",
        distortion: tuple[float, ...] = (),
    ) -> tuple[torch.Tensor, torch.Tensor]:
        assert depth is not None
        return depth_to_normals(
            depth.float(),
            intrinsics.to(depth.device),
            camera_model=camera_model,
            distortion=distortion,
            **self.options,
        )
