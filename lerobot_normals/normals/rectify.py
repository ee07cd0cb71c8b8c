"""Run a pinhole-only estimator on a fisheye image: rectify, estimate, map the normals back.

Learned estimators (DSINE, Marigold) were trained on perspective images; DSINE also turns its
intrinsics into pinhole rays. Feeding them a fisheye frame with its 3x3 matrix bends every straight
edge and mislabels each pixel's ray. Instead :func:`estimate_through_pinhole` resamples the frame to
a virtual pinhole camera with the same optical centre and axes (so normal *vectors* need no rotation),
runs the estimator there, and samples its normals back onto the fisheye's pixels (bilinear, then
renormalised; a pixel is valid only where all four pinhole taps were). Fisheye pixels beyond the
virtual pinhole's view (its half-angle is capped at ``max_half_fov_deg``, 60 degrees by default, as a
pinhole stretches the periphery by 1/cos^2) come back invalid: an honest hole, not a guess.

The two sampling grids depend only on the camera and the image size and are cached, so the cost per
frame is two ``grid_sample`` calls.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import torch
import torch.nn.functional as F

from lerobot_normals.normals.cameras import Camera, camera_rays

__all__ = ["estimate_through_pinhole", "virtual_pinhole"]

DEFAULT_MAX_HALF_FOV_DEG = 60.0


@functools.lru_cache(maxsize=16)
def virtual_pinhole(
    camera_model: str,
    intrinsics: tuple[tuple[float, ...], ...],
    distortion: tuple[float, ...],
    height: int,
    width: int,
    max_half_fov_deg: float = DEFAULT_MAX_HALF_FOV_DEG,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(K_pinhole (3, 3), grid fisheye<-pinhole (1, H, W, 2), grid pinhole<-fisheye (1, H, W, 2), inside (1, 1, H, W)).

    The pinhole has the image's size, square pixels, a centred principal point and the focal length
    that fits the fisheye's horizontal and vertical extent through the centre (each capped at
    ``max_half_fov_deg``) inside its frame: the tighter axis is covered whole, the other's rim may fall
    outside.
    """
    camera = Camera(camera_model, intrinsics, distortion, height, width)
    rays = camera_rays(camera_model, camera.intrinsics, distortion, height, width, "z").double()
    ok = (rays != 0).any(dim=0)
    cap = math.tan(math.radians(max_half_fov_deg))
    # the middle row(s) and column(s): one each for odd sizes, the two beside the centre line for even ones
    rows, cols = sorted({(height - 1) // 2, height // 2}), sorted({(width - 1) // 2, width // 2})
    row, col = rays[:, rows, :][:, ok[rows, :]], rays[:, :, cols][:, ok[:, cols]]
    tan_x = min(float(row[0].abs().max()), cap) if row.numel() else cap
    tan_y = min(float(col[1].abs().max()), cap) if col.numel() else cap
    focal = max(((width - 1) / 2) / tan_x, ((height - 1) / 2) / tan_y)  # pixel centres span (W-1)/2 each side
    cx, cy = (width - 1) / 2, (height - 1) / 2
    K = torch.tensor([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)

    def normalised(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:  # align_corners=True coordinates
        return torch.stack([2 * u / (width - 1) - 1, 2 * v / (height - 1) - 1], dim=-1).unsqueeze(0).float()

    v, u = torch.meshgrid(
        torch.arange(height, dtype=torch.float64), torch.arange(width, dtype=torch.float64), indexing="ij"
    )
    pin_rays = torch.stack([(u - cx) / focal, (v - cy) / focal, torch.ones_like(u)], dim=-1)
    fish_px = camera.project(pin_rays)
    from_pinhole = normalised(fish_px[..., 0], fish_px[..., 1])
    pu, pv = focal * rays[0] + cx, focal * rays[1] + cy
    inside = ok & (pu >= 0) & (pu <= width - 1) & (pv >= 0) & (pv <= height - 1)
    to_pinhole = normalised(torch.where(ok, pu, -2.0), torch.where(ok, pv, -2.0))
    return K.float(), from_pinhole, to_pinhole, inside.view(1, 1, height, width)


def estimate_through_pinhole(
    estimate: Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
    rgb: torch.Tensor,
    camera: Camera,
    max_half_fov_deg: float = DEFAULT_MAX_HALF_FOV_DEG,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``estimate(rgb_pinhole (B,3,H,W), K_pinhole (B,3,3)) -> (normals, valid)`` applied to a fisheye batch."""
    batch, _, height, width = rgb.shape
    K, from_pinhole, to_pinhole, inside = virtual_pinhole(
        camera.model, camera.intrinsics, camera.distortion, height, width, float(max_half_fov_deg)
    )
    device = rgb.device
    grid = from_pinhole.to(device).expand(batch, -1, -1, -1)
    pinhole_rgb = F.grid_sample(rgb.float(), grid, mode="bilinear", padding_mode="border", align_corners=True)
    normals, valid = estimate(pinhole_rgb, K.to(device).expand(batch, 3, 3).clone())
    back = to_pinhole.to(device).expand(batch, -1, -1, -1)
    sampled = F.grid_sample(normals.float(), back, mode="bilinear", padding_mode="zeros", align_corners=True)
    # valid only where all four taps were: their bilinear weight of "valid" is then exactly 1
    taps = F.grid_sample(valid.float(), back, mode="bilinear", padding_mode="zeros", align_corners=True)
    norm = (sampled * sampled).sum(dim=1, keepdim=True).sqrt()
    ok = (taps > 1 - 1e-4) & inside.to(device) & (norm > 1e-6)
    return sampled / norm.clamp_min(1e-12) * ok, ok
