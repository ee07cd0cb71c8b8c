"""Surface normals from depth, in the project's canonical frame.

Canonical frame: OpenCV camera axes (x right, y down, z forward); unit normals face the camera
(n . ray < 0). Invalid pixels are (0, 0, 0) and come with a boolean mask.

Why inverse depth: for a plane n . P = d seen through a pinhole, 1/Z is an *affine* function of
the pixel coordinates, 1/Z = (n_x (u-c_x)/f_x + n_y (v-c_y)/f_y + n_z) / d. Finite differences of
1/Z are therefore exact on planes even when they are one-sided, which lets every pixel take the
derivative from the side that stays on its own surface (the smaller jump). That removes the smeared
normals that central differences (or Sobel, as in kornia) produce along depth discontinuities,
at the cost of no extra passes. Solving the plane equation for n gives, up to scale,

    n ~ -(f_x w_u, f_y w_v, w - (u-c_x) w_u - (v-c_y) w_v),   w = 1/Z,

which satisfies n . ray = -w < 0 by construction: always camera-facing, no sign fix-up needed.

Other lenses (``camera_model="equidistant"`` or ``"opencv_fisheye"``, see :mod:`.cameras`): rays are
no longer affine in the pixel coordinates, so the derivative of w alone is not enough. With the
pixel's ray r (a cached ray map) and P = r / w, the tangent through the neighbour on the chosen side is
T = w dr - dw r, a positive multiple of the chord P_neighbour - P, so n ~ T_v x T_u is exact on planes
for any lens (same one-sided choice, same camera-facing guarantee). The grazing test there is the exact
per-axis tilt, (T . r)^2 <= sin^2(angle) |T|^2 |r|^2; for the pinhole it agrees with the form below at
the principal point. Measured on the sim's 100-degree equidistant wrist camera: mean interior error
far below 0.5 degrees, where the pinhole back-projection of the same depth costs about 10 degrees
(tests/normals/test_cameras.py, benchmarks/bench_depth_to_normals.py).
A pixel is invalid when its depth is invalid, or when both neighbours along an axis are missing or
jump away (a one-pixel sliver, or a surface seen at a grazing angle beyond ``max_grazing_angle_deg``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch

from lerobot_normals.normals import _native
from lerobot_normals.normals.cameras import camera_rays, check_camera_model

__all__ = [
    "depth_to_normals",
    "intrinsics_from_fovy",
    "intrinsics_from_assumed_fov",
    "DEFAULT_ASSUMED_FOV_DEG",
]

DEFAULT_ASSUMED_FOV_DEG = 60.0


def intrinsics_from_fovy(
    height: int, width: int, fovy_deg: float, *, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """3x3 pixel intrinsics of a pinhole camera given its *vertical* field of view (MuJoCo's ``fovy``).

    Square pixels; principal point at the image centre in 0-based pixel-centre coordinates,
    ((W-1)/2, (H-1)/2), which is where MuJoCo puts it.
    """
    _check_image_size(height, width)
    if not (0.0 < float(fovy_deg) < 180.0) or not math.isfinite(float(fovy_deg)):
        raise ValueError(f"fovy_deg must be in (0, 180) degrees, got {fovy_deg!r}")
    focal = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
    return _pinhole(focal, focal, (width - 1) / 2.0, (height - 1) / 2.0, dtype)


def intrinsics_from_assumed_fov(
    height: int,
    width: int,
    fov_deg: float = DEFAULT_ASSUMED_FOV_DEG,
    *,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Fallback intrinsics when the camera is unknown: ``fov_deg`` across the *longer* image side.

    This is the assumption DSINE makes for uncalibrated images (60 degrees by default).
    """
    _check_image_size(height, width)
    if not (0.0 < float(fov_deg) < 180.0) or not math.isfinite(float(fov_deg)):
        raise ValueError(f"fov_deg must be in (0, 180) degrees, got {fov_deg!r}")
    focal = 0.5 * max(height, width) / math.tan(math.radians(fov_deg) / 2.0)
    return _pinhole(focal, focal, (width - 1) / 2.0, (height - 1) / 2.0, dtype)


def depth_to_normals(
    depth: torch.Tensor,
    intrinsics: torch.Tensor,
    *,
    min_depth: float = 1e-6,
    max_depth: float | None = None,
    max_grazing_angle_deg: float = 87.0,
    depth_is_range: bool = False,
    backend: Literal["auto", "native", "torch"] = "auto",
    camera_model: str = "pinhole",
    distortion: Sequence[float] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit surface normals from metric depth.

    Args:
        depth: (B, 1, H, W) floating tensor of z-depth in metres (distance along the optical axis).
            Zero, negative, NaN, inf, below ``min_depth`` or at/after ``max_depth`` mark invalid pixels.
        intrinsics: (B, 3, 3) or (3, 3) pixel intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
            principal point in 0-based pixel centres.
        min_depth: smallest valid depth.
        max_depth: depths >= this are invalid (e.g. a renderer's far plane or a sensor's range).
        max_grazing_angle_deg: pixels whose surface is seen at a larger angle from the viewing ray
            (measured from both sides) are marked invalid; they carry no reliable orientation.
        depth_is_range: set when ``depth`` holds Euclidean distance to the camera centre instead of z.
        backend: ``"native"`` is a fused C kernel built on first use (CPU tensors; ~2.5x faster),
            ``"torch"`` the tensor version below (any device); ``"auto"`` takes the kernel for CPU
            tensors when it builds. Both give the same results; neither is differentiable.
        camera_model: lens model of the image (:mod:`lerobot_normals.normals.cameras`): ``"pinhole"``,
            ``"equidistant"`` (r = f theta) or ``"opencv_fisheye"`` (Kannala-Brandt, ``cv2.fisheye``).
            ``intrinsics`` is then the model's 3x3 matrix. Depth stays z-depth (or range with
            ``depth_is_range``); pixels 90 degrees or more off-axis have no z-depth and are invalid.
        distortion: the model's coefficients (``opencv_fisheye``: k1..k4; none for the others).

    Returns:
        ``(normals, valid)``: normals (B, 3, H, W) float32, unit length where valid and exactly 0
        elsewhere, in the canonical frame; valid (B, 1, H, W) bool.
    """
    _check_depth(depth)
    batch, _, height, width = depth.shape
    K = _check_intrinsics(intrinsics, batch)
    if not 0.0 < max_grazing_angle_deg < 90.0:
        raise ValueError(f"max_grazing_angle_deg must be in (0, 90), got {max_grazing_angle_deg!r}")
    if height < 2 or width < 2:
        raise ValueError(f"depth: need at least 2x2 pixels, got (H, W) = ({height}, {width})")
    if not (math.isfinite(min_depth) and min_depth >= 0.0):
        raise ValueError(
            f"min_depth must be finite and >= 0 (a zero depth is never valid), got {min_depth!r}"
        )
    if max_depth is not None and not max_depth > min_depth:
        raise ValueError(f"max_depth must be greater than min_depth={min_depth!r}, got {max_depth!r}")
    if backend not in ("auto", "native", "torch"):
        raise ValueError(f"backend must be 'auto', 'native' or 'torch', got {backend!r}")
    model = check_camera_model(camera_model)
    coeffs = model.check_coefficients(distortion)
    if camera_model != "pinhole":
        rays = _ray_maps(K, camera_model, coeffs, height, width, "unit" if depth_is_range else "z")
        s = depth.to(torch.float32)
        if _use_native(backend, depth):
            return _native.depth_to_normals_rays_native(s, rays, min_depth, max_depth, max_grazing_angle_deg)
        return _normals_from_rays(s, rays.to(depth.device), min_depth, max_depth, max_grazing_angle_deg)

    z = depth.to(torch.float32)
    K = K.to(device=depth.device, dtype=torch.float32)
    pixels = None  # the torch path's per-pixel terms; the kernel derives its own
    if depth_is_range:  # range r -> z = r / |((u-cx)/fx, (v-cy)/fy, 1)|
        fx, fy, u, v = pixels = _pixel_terms(K, height, width)
        z = z * torch.rsqrt((u / fx) ** 2 + (v / fy) ** 2 + 1.0)

    if _use_native(backend, depth):
        one_K = intrinsics.ndim == 2 or intrinsics.shape[0] == 1  # then K is an expanded view: pass it once
        return _native.depth_to_normals_native(
            z, K[:1] if one_K else K, min_depth, max_depth, max_grazing_angle_deg
        )
    fx, fy, u, v = pixels if pixels is not None else _pixel_terms(K, height, width)

    # This function is memory-bound on CPUs, so it is written as few passes as possible, in place.
    valid = z > min_depth  # False for NaN
    valid &= z < (math.inf if max_depth is None else max_depth)
    # Inverse depth; invalid pixels become 0 ("at infinity"), so a step to them is a full jump.
    w = torch.where(valid, z, math.inf).reciprocal_()
    w_u, jump_u = _one_sided_derivative(w, dim=3)
    w_v, jump_v = _one_sided_derivative(w, dim=2)

    normals = torch.empty((batch, 3, height, width), device=z.device, dtype=torch.float32)
    nx, ny, nz = normals[:, 0:1], normals[:, 1:2], normals[:, 2:3]
    torch.mul(w_u, -fx, out=nx)
    torch.mul(w_v, -fy, out=ny)
    torch.mul(w_u, u, out=nz).addcmul_(w_v, v).sub_(w)

    # Grazing test: tan(angle between normal and ray) ~ f |w'| / w. Using the smaller one-sided jump
    # per axis, a pixel fails only when both sides disagree with it (slivers land here too).
    tan_max = math.tan(math.radians(max_grazing_angle_deg))
    if bool((K[:, 0, 0] == K[:, 1, 1]).all()):  # square pixels: one multiply fewer
        valid &= torch.maximum(jump_u, jump_v) <= w.mul_(tan_max / fx)
    else:
        valid &= torch.maximum(jump_u.mul_(fx), jump_v.mul_(fy)) <= w.mul_(tan_max)
    scale = nx * nx
    scale.addcmul_(ny, ny).addcmul_(nz, nz).rsqrt_().masked_fill_(
        ~valid, 0.0
    )  # rsqrt(0) = inf: fill, not multiply
    normals.mul_(scale)
    return normals, valid


def _ray_maps(
    K: torch.Tensor, model: str, coeffs: tuple[float, ...], height: int, width: int, kind: str
) -> torch.Tensor:
    """(1, 3, H, W) when every item shares K, else (B, 3, H, W); each map comes from the camera cache."""
    K = K.detach().to(device="cpu", dtype=torch.float64)
    if bool((K[:1] == K).all()):
        return camera_rays(model, K[0], coeffs, height, width, kind).unsqueeze(0)
    return torch.stack([camera_rays(model, k, coeffs, height, width, kind) for k in K])


def _normals_from_rays(
    s: torch.Tensor,
    rays: torch.Tensor,
    min_depth: float,
    max_depth: float | None,
    max_grazing_angle_deg: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The tensor version of the ray-map kernel (see the module docstring); s is depth along the rays."""
    valid = (s > min_depth) & (s < (math.inf if max_depth is None else max_depth))
    valid &= (rays != 0).any(dim=1, keepdim=True)
    w = torch.where(valid, s, math.inf).reciprocal()
    t_u, t_v = _ray_tangent(w, rays, dim=3), _ray_tangent(w, rays, dim=2)
    normals = torch.linalg.cross(t_v, t_u, dim=1)
    sin2 = math.sin(math.radians(max_grazing_angle_deg)) ** 2
    rr = (rays * rays).sum(dim=1, keepdim=True)
    for t in (t_u, t_v):
        dot = (t * rays).sum(dim=1, keepdim=True)
        valid &= dot * dot <= sin2 * (t * t).sum(dim=1, keepdim=True) * rr
    nn = (normals * normals).sum(dim=1, keepdim=True)
    valid &= nn > 0
    normals = normals * torch.where(valid, nn, 1.0).rsqrt().masked_fill(~valid, 0.0)
    return normals, valid


def _ray_tangent(w: torch.Tensor, rays: torch.Tensor, dim: int) -> torch.Tensor:
    """T = w dr - dw r along ``dim``, from the side with the smaller |dw| (ties forward; borders: their side)."""
    n = w.shape[dim]
    rays = rays.expand(w.shape[0], 3, *w.shape[2:])

    def sides(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        d = x.narrow(dim, 1, n - 1) - x.narrow(dim, 0, n - 1)  # d[i] = x[i+1] - x[i]
        backward = torch.cat(
            [d.narrow(dim, 0, 1), d], dim=dim
        )  # x[i] - x[i-1]; the first pixel looks forward
        forward = torch.cat([d, d.narrow(dim, n - 2, 1)], dim=dim)  # the last pixel looks backward
        return backward, forward

    (wb, wf), (rb, rf) = sides(w), sides(rays)
    back = wb.abs() < wf.abs()
    dw, dr = torch.where(back, wb, wf), torch.where(back, rb, rf)
    return w * dr - dw * rays


def _pixel_terms(K: torch.Tensor, height: int, width: int) -> tuple[torch.Tensor, ...]:
    """Broadcastable fx, fy (B,1,1,1) and pixel offsets u = x - cx (B,1,1,W), v = y - cy (B,1,H,1)."""
    batch = K.shape[0]
    fx, fy = K[:, 0, 0].view(batch, 1, 1, 1), K[:, 1, 1].view(batch, 1, 1, 1)
    u = torch.arange(width, device=K.device, dtype=torch.float32).view(1, 1, 1, width) - K[:, 0, 2].view(
        -1, 1, 1, 1
    )
    v = torch.arange(height, device=K.device, dtype=torch.float32).view(1, 1, height, 1) - K[:, 1, 2].view(
        -1, 1, 1, 1
    )
    return fx, fy, u, v


def _use_native(backend: str, depth: torch.Tensor) -> bool:
    on_cpu = depth.device.type == "cpu"
    if backend == "torch":
        return False
    if backend == "native":
        if not on_cpu:
            raise ValueError(
                f"depth_to_normals(backend='native') needs a CPU tensor, got device={depth.device}"
                " (use backend='torch' or 'auto')"
            )
        reason = _native.unavailable_reason()
        if reason is not None:
            raise _native.NativeKernelUnavailable(reason)
        return True
    return on_cpu and _native.available()


def _one_sided_derivative(w: torch.Tensor, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per pixel, the backward or forward difference of ``w`` along ``dim``, whichever is smaller.

    Returns the signed derivative and its absolute value. Border pixels use the only side they have.
    """
    n = w.shape[dim]
    diff = w.narrow(dim, 1, n - 1) - w.narrow(dim, 0, n - 1)
    mag = diff.abs()
    deriv, jump = torch.empty_like(w), torch.empty_like(w)
    backward, forward = diff.narrow(dim, 0, n - 2), diff.narrow(dim, 1, n - 2)
    mag_b, mag_f = mag.narrow(dim, 0, n - 2), mag.narrow(dim, 1, n - 2)
    torch.where(mag_b < mag_f, backward, forward, out=deriv.narrow(dim, 1, n - 2))
    torch.minimum(mag_b, mag_f, out=jump.narrow(dim, 1, n - 2))
    for src, dst in ((0, 0), (n - 2, n - 1)):
        deriv.narrow(dim, dst, 1).copy_(diff.narrow(dim, src, 1))
        jump.narrow(dim, dst, 1).copy_(mag.narrow(dim, src, 1))
    return deriv, jump


def _pinhole(fx: float, fy: float, cx: float, cy: float, dtype: torch.dtype) -> torch.Tensor:
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=dtype)


def _check_image_size(height: int, width: int) -> None:
    if int(height) <= 0 or int(width) <= 0:
        raise ValueError(f"image size must be positive, got (height, width) = ({height}, {width})")


def _check_depth(depth: torch.Tensor) -> None:
    if not isinstance(depth, torch.Tensor):
        raise ValueError(f"depth: expected a torch.Tensor of shape (B, 1, H, W), got {type(depth).__name__}")
    if depth.ndim != 4 or depth.shape[1] != 1:
        raise ValueError(f"depth: expected shape (B, 1, H, W), got {tuple(depth.shape)}")
    if not depth.is_floating_point():
        raise ValueError(
            f"depth: expected a floating dtype holding metres, got {depth.dtype}"
            " (convert integer millimetres with depth.float() / 1000)"
        )


def _check_intrinsics(intrinsics: torch.Tensor, batch: int) -> torch.Tensor:
    if not isinstance(intrinsics, torch.Tensor):
        raise ValueError(
            f"intrinsics: expected a torch.Tensor of shape (B, 3, 3) or (3, 3), got {type(intrinsics).__name__}"
        )
    if intrinsics.shape[-2:] != (3, 3) or intrinsics.ndim not in (2, 3):
        raise ValueError(f"intrinsics: expected shape (B, 3, 3) or (3, 3), got {tuple(intrinsics.shape)}")
    if intrinsics.ndim == 2:
        intrinsics = intrinsics.unsqueeze(0)
    if intrinsics.shape[0] not in (1, batch):
        raise ValueError(
            f"intrinsics: batch size {intrinsics.shape[0]} does not match depth batch size {batch}"
            " (expected 1 or the same)"
        )
    if not torch.isfinite(intrinsics).all():
        raise ValueError("intrinsics: contains NaN or inf")
    if (intrinsics[:, 0, 0] <= 0).any() or (intrinsics[:, 1, 1] <= 0).any():
        raise ValueError("intrinsics: focal lengths fx = K[0,0] and fy = K[1,1] must be positive")
    return intrinsics.expand(batch, 3, 3)
