"""Camera models for back-projection: which viewing ray each pixel sees.

``depth_to_normals`` and every estimator need to know the ray of each pixel. A pinhole ray is affine
in the pixel coordinates; a fisheye's is not, and treating a fisheye as a pinhole with its 3x3 matrix
costs about 10 degrees of normal error on average on the sim's 100-degree wrist camera, growing
off-axis. Three models, one small class each behind one registry (the diffusers/timm habit):

* ``pinhole``: x = (u - c_x) / f_x, y = (v - c_y) / f_y, ray (x, y, 1). No distortion coefficients.
* ``equidistant``: the ideal fisheye r = f * theta (the sim's wrist camera). No coefficients.
* ``opencv_fisheye``: OpenCV's ``cv2.fisheye`` model (Kannala-Brandt), what ``cv2.fisheye.calibrate``
  gives: theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8), four coefficients.

Pixel coordinates use 0-based pixel centres; the 3x3 matrix K maps the distorted normalised
coordinates (x_d, y_d, 1) to pixels (OpenCV's convention; a skew K[0, 1] is honoured, as OpenCV's
``alpha``). :func:`camera_rays` returns one ray map per camera and image size, cached (a fisheye's
Newton inversion runs once, not per frame), so ``depth_to_normals`` stays one fused pass.

:class:`Camera` bundles the model, K, the coefficients and the image size; it travels with the data as
``features[<camera key>]["info"]["camera"]`` (:meth:`Camera.to_info` / :meth:`Camera.from_info`), and
:meth:`Camera.cropped_resized` gives the camera of a cropped, resized image (non-square pixels
included), which a robot must publish for the image it actually emits.

This module imports torch only; it is part of the geometry core and imports no consumer.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import torch

from lerobot_normals.registry import Registry

__all__ = [
    "CAMERA_MODELS",
    "CAMERA_INFO_KEY",
    "Camera",
    "CameraModel",
    "PinholeModel",
    "EquidistantModel",
    "OpenCVFisheyeModel",
    "available_camera_models",
    "camera_rays",
    "check_camera_model",
]

#: Key of the camera description inside a LeRobot feature's ``info`` dict.
CAMERA_INFO_KEY = "camera"

CAMERA_MODELS: Registry[CameraModel] = Registry("camera model")


def available_camera_models() -> list[str]:
    return sorted(CAMERA_MODELS)


class CameraModel:
    """One lens model: maps distorted normalised coordinates to unit rays and back.

    Subclasses set ``num_coefficients`` and implement :meth:`unproject` and :meth:`project` on float64
    tensors. ``unproject`` also returns whether each point lies in the model's domain.
    """

    name: ClassVar[str] = ""
    num_coefficients: ClassVar[int] = 0

    @classmethod
    def check_coefficients(cls, distortion: Sequence[float] | None) -> tuple[float, ...]:
        coeffs = () if distortion is None else tuple(float(c) for c in distortion)
        if len(coeffs) != cls.num_coefficients:
            want = (
                "none"
                if cls.num_coefficients == 0
                else f"{cls.num_coefficients} (k1..k{cls.num_coefficients})"
            )
            raise ValueError(
                f"distortion: camera model {cls.name!r} takes {want} distortion coefficients, got {len(coeffs)} "
                f"({list(coeffs)})"
            )
        if not all(math.isfinite(c) for c in coeffs):
            raise ValueError(f"distortion: coefficients must be finite, got {list(coeffs)}")
        return coeffs

    @classmethod
    def unproject(
        cls, xd: torch.Tensor, yd: torch.Tensor, coeffs: tuple[float, ...]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Distorted normalised coordinates -> (unit rays (..., 3), in-domain mask)."""
        raise NotImplementedError

    @classmethod
    def project(cls, rays: torch.Tensor, coeffs: tuple[float, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        """Rays (..., 3) (any length) -> distorted normalised (x_d, y_d), each (...)."""
        raise NotImplementedError


@CAMERA_MODELS.register("pinhole")
class PinholeModel(CameraModel):
    """The ideal perspective camera; rays behind the camera are outside its domain."""

    @classmethod
    def unproject(cls, xd, yd, coeffs):
        rays = torch.stack([xd, yd, torch.ones_like(xd)], dim=-1)
        return rays / torch.linalg.vector_norm(rays, dim=-1, keepdim=True), torch.isfinite(
            xd
        ) & torch.isfinite(yd)

    @classmethod
    def project(cls, rays, coeffs):
        return rays[..., 0] / rays[..., 2], rays[..., 1] / rays[..., 2]


class _RadialFisheye(CameraModel):
    """Fisheyes whose distorted radius r_d is a function of the off-axis angle theta alone."""

    @classmethod
    def radius(cls, theta: torch.Tensor, coeffs: tuple[float, ...]) -> torch.Tensor:
        raise NotImplementedError

    @classmethod
    def theta_of_radius(
        cls, r_d: torch.Tensor, coeffs: tuple[float, ...]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    @classmethod
    def unproject(cls, xd, yd, coeffs):
        r_d = torch.hypot(xd, yd)
        theta, ok = cls.theta_of_radius(r_d, coeffs)
        # (x_d, y_d) / r_d is the azimuth; at the centre any azimuth does (sin(theta) = 0 there).
        safe = torch.where(r_d > 0, r_d, torch.ones_like(r_d))
        s = torch.where(r_d > 0, torch.sin(theta) / safe, torch.ones_like(r_d))
        rays = torch.stack([xd * s, yd * s, torch.cos(theta)], dim=-1)
        return rays, ok & (theta < math.pi)

    @classmethod
    def project(cls, rays, coeffs):
        rho = torch.hypot(rays[..., 0], rays[..., 1])
        theta = torch.atan2(rho, rays[..., 2])
        r_d = cls.radius(theta, coeffs)
        scale = torch.where(
            rho > 0, r_d / torch.where(rho > 0, rho, torch.ones_like(rho)), torch.zeros_like(rho)
        )
        return rays[..., 0] * scale, rays[..., 1] * scale


@CAMERA_MODELS.register("equidistant")
class EquidistantModel(_RadialFisheye):
    """r_d = theta: the ideal equidistant fisheye (OpenCV's fisheye model with k1..k4 = 0)."""

    @classmethod
    def radius(cls, theta, coeffs):
        return theta

    @classmethod
    def theta_of_radius(cls, r_d, coeffs):
        return r_d, torch.isfinite(r_d)


@CAMERA_MODELS.register("opencv_fisheye")
class OpenCVFisheyeModel(_RadialFisheye):
    """OpenCV's ``cv2.fisheye`` (Kannala-Brandt): r_d = theta (1 + k1 theta^2 + ... + k4 theta^8).

    The inverse is solved by Newton's method from theta = r_d, as ``cv2.fisheye.undistortPoints`` does,
    but to convergence (|residual| < 1e-12 rad) rather than a fixed 10 steps. Points where the
    polynomial stops increasing (its derivative <= 0 before reaching r_d) have no unique ray and are
    outside the domain.
    """

    num_coefficients = 4

    @classmethod
    def radius(cls, theta, coeffs):
        k1, k2, k3, k4 = coeffs
        t2 = theta * theta
        return theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    @classmethod
    def _slope(cls, theta, coeffs):
        k1, k2, k3, k4 = coeffs
        t2 = theta * theta
        return 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))

    @classmethod
    def theta_of_radius(cls, r_d, coeffs):
        theta = r_d.clone()
        for _ in range(50):
            step = (cls.radius(theta, coeffs) - r_d) / cls._slope(theta, coeffs)
            theta = theta - step
            if bool((step.abs() < 1e-12).all()):
                break
        ok = torch.isfinite(theta) & (theta >= 0) & ((cls.radius(theta, coeffs) - r_d).abs() < 1e-9)
        # Monotonic up to theta: the slope stays positive on [0, theta] (checked on a fine grid).
        grid = torch.linspace(0, 1, 65, dtype=theta.dtype).view(-1, *[1] * theta.ndim)
        ok &= (cls._slope(grid * torch.nan_to_num(theta).clamp_min(0), coeffs) > 0).all(dim=0)
        return torch.where(ok, theta, torch.zeros_like(theta)), ok


def check_camera_model(model: str) -> type[CameraModel]:
    """The model class registered as ``model``, or a ValueError naming the available ones."""
    if not isinstance(model, str):
        raise ValueError(f"camera_model: expected a name, one of {available_camera_models()}, got {model!r}")
    if model not in CAMERA_MODELS:
        raise ValueError(f"unknown camera model {model!r}; available: {available_camera_models()}")
    return CAMERA_MODELS[model]


def _matrix(intrinsics: Any) -> tuple[tuple[float, float, float], ...]:
    K = torch.as_tensor(intrinsics, dtype=torch.float64)
    if K.shape != (3, 3):
        raise ValueError(f"intrinsics: expected a 3x3 matrix, got shape {tuple(K.shape)}")
    if not bool(torch.isfinite(K).all()):
        raise ValueError("intrinsics: contains NaN or inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(
            f"intrinsics: focal lengths K[0,0] and K[1,1] must be positive, got {K[0, 0]}, {K[1, 1]}"
        )
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ValueError(f"intrinsics: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    return tuple(tuple(float(v) for v in row) for row in K.tolist())


@dataclass(frozen=True)
class Camera:
    """A camera: lens model, 3x3 intrinsics at the image resolution, coefficients and image size.

    ``height``/``width`` are the image size the intrinsics belong to; :meth:`check_image` refuses
    images of another size (intrinsics must be rescaled with :meth:`cropped_resized`, never reused).
    """

    model: str
    intrinsics: tuple[tuple[float, float, float], ...]
    distortion: tuple[float, ...] = ()
    height: int | None = None
    width: int | None = None

    def __post_init__(self) -> None:
        cls = check_camera_model(self.model)
        object.__setattr__(self, "intrinsics", _matrix(self.intrinsics))
        object.__setattr__(self, "distortion", cls.check_coefficients(self.distortion))
        if (self.height is None) != (self.width is None):
            raise ValueError(
                f"camera: give both height and width or neither, got {self.height}, {self.width}"
            )
        if self.height is not None:
            h, w = int(self.height), int(self.width)
            if h <= 0 or w <= 0:
                raise ValueError(f"camera: image size must be positive, got (height, width) = ({h}, {w})")
            object.__setattr__(self, "height", h)
            object.__setattr__(self, "width", w)
            cx, cy = self.intrinsics[0][2], self.intrinsics[1][2]
            if not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
                raise ValueError(
                    f"intrinsics: principal point ({cx:g}, {cy:g}) lies outside the {w}x{h} image; intrinsics "
                    "must be given at the image resolution (0-based pixel centres)"
                )

    @property
    def model_class(self) -> type[CameraModel]:
        return CAMERA_MODELS[self.model]

    def matrix(self, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """The 3x3 intrinsics as a tensor."""
        return torch.tensor(self.intrinsics, dtype=dtype)

    def check_image(self, height: int, width: int, what: str = "image") -> None:
        """ValueError when the camera's recorded size is not (height, width)."""
        if self.height is not None and (self.height, self.width) != (int(height), int(width)):
            raise ValueError(
                f"{what} is {int(width)}x{int(height)} (W x H) but its camera intrinsics are for "
                f"{self.width}x{self.height}; rescale them with Camera.cropped_resized or give intrinsics at the "
                "image resolution"
            )

    def with_size(self, height: int, width: int) -> Camera:
        return Camera(self.model, self.intrinsics, self.distortion, int(height), int(width))

    def rays(self, height: int, width: int, kind: Literal["z", "unit"] = "z") -> torch.Tensor:
        """(3, H, W) float32 ray map (see :func:`camera_rays`); checks the image size first."""
        self.check_image(height, width)
        return camera_rays(self.model, self.intrinsics, self.distortion, int(height), int(width), kind)

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """Camera-frame points or rays (..., 3) -> pixel coordinates (..., 2) (float64)."""
        p = torch.as_tensor(points, dtype=torch.float64)
        xd, yd = self.model_class.project(p, self.distortion)
        (fx, s, cx), (_, fy, cy), _ = self.intrinsics
        return torch.stack([fx * xd + s * yd + cx, fy * yd + cy], dim=-1)

    def cropped_resized(self, crop: tuple[int, int, int, int] | None, size: tuple[int, int]) -> Camera:
        """The camera of ``image[top:top+h, left:left+w]`` resized to ``size`` = (height, width).

        ``crop`` is (left, top, width, height) in pixels of this camera's image (None = whole image).
        A resize by (sx, sy) maps pixel centres u' + 0.5 = sx (u + 0.5), as ``cv2.resize`` and
        torchvision do, so fx' = sx fx, skew' = sx s, cx' = sx (cx - left + 0.5) - 0.5 (likewise y). Pixels
        stay square only if sx == sy; the model and coefficients are unchanged (they act on normalised
        coordinates).
        """
        if self.height is None:
            raise ValueError("cropped_resized needs the camera's image size (height, width)")
        left, top, cw, ch = crop if crop is not None else (0, 0, self.width, self.height)
        if cw <= 0 or ch <= 0 or left < 0 or top < 0 or left + cw > self.width or top + ch > self.height:
            raise ValueError(
                f"crop (left, top, width, height) = {crop} does not fit the {self.width}x{self.height} image"
            )
        out_h, out_w = (int(v) for v in size)
        if out_h <= 0 or out_w <= 0:
            raise ValueError(f"size must be positive (height, width), got {size}")
        sx, sy = out_w / cw, out_h / ch
        (fx, s, cx), (_, fy, cy), _ = self.intrinsics
        K = (
            (sx * fx, sx * s, sx * (cx - left + 0.5) - 0.5),
            (0.0, sy * fy, sy * (cy - top + 0.5) - 0.5),
            (0.0, 0.0, 1.0),
        )
        return Camera(self.model, K, self.distortion, out_h, out_w)

    # ---- travelling with the data ---------------------------------------------------------------------

    def to_info(self) -> dict[str, Any]:
        """JSON-ready description stored under ``features[key]["info"]["camera"]``."""
        info: dict[str, Any] = {
            "model": self.model,
            "intrinsics": [list(row) for row in self.intrinsics],
            "distortion": list(self.distortion),
        }
        if self.height is not None:
            info["height"], info["width"] = self.height, self.width
        return info

    @classmethod
    def from_info(cls, info: Mapping[str, Any], where: str = "camera info") -> Camera:
        if not isinstance(info, Mapping) or "intrinsics" not in info:
            raise ValueError(
                f"{where}: expected a mapping with 'model', 'intrinsics' (3x3) and optional 'distortion', "
                f"'height', 'width'; got {info!r}"
            )
        unknown = set(info) - {"model", "intrinsics", "distortion", "height", "width"}
        if unknown:
            raise ValueError(f"{where}: unknown fields {sorted(unknown)}")
        try:
            return cls(
                str(info.get("model", "pinhole")),
                info["intrinsics"],
                tuple(info.get("distortion") or ()),  # JSON null or [] alike
                info.get("height"),
                info.get("width"),
            )
        except ValueError as err:
            raise ValueError(f"{where}: {err}") from err

    @classmethod
    def from_feature(cls, feature: Mapping[str, Any], key: str) -> Camera | None:
        """The camera recorded in a LeRobot feature spec (``meta.features[key]``), or None."""
        info = (feature.get("info") or {}).get(CAMERA_INFO_KEY) if isinstance(feature, Mapping) else None
        return None if info is None else cls.from_info(info, where=f"{key} info.{CAMERA_INFO_KEY}")


@functools.lru_cache(maxsize=64)
def _rays_cpu(
    model: str,
    intrinsics: tuple[tuple[float, ...], ...],
    distortion: tuple[float, ...],
    height: int,
    width: int,
    kind: str,
) -> torch.Tensor:
    cls = check_camera_model(model)
    coeffs = cls.check_coefficients(distortion)
    K = torch.tensor(intrinsics, dtype=torch.float64)
    v, u = torch.meshgrid(
        torch.arange(height, dtype=torch.float64), torch.arange(width, dtype=torch.float64), indexing="ij"
    )
    (fx, s, cx), (_, fy, cy) = K[0].tolist(), K[1].tolist()
    yd = (v - cy) / fy
    xd = (u - cx - s * yd) / fx
    rays, ok = cls.unproject(xd, yd, coeffs)
    if kind == "z":  # scaled to z = 1, so z-depth times the ray is the point; z <= 0 has no z-depth
        ok &= rays[..., 2] > 1e-9
        rays = rays / torch.where(ok, rays[..., 2], torch.ones_like(xd)).unsqueeze(-1)
    rays = torch.where(ok.unsqueeze(-1), rays, torch.zeros_like(rays))
    out = rays.permute(2, 0, 1).to(torch.float32).contiguous()
    out.requires_grad_(False)
    return out


def camera_rays(
    model: str,
    intrinsics: Any,
    distortion: Sequence[float] | None,
    height: int,
    width: int,
    kind: Literal["z", "unit"] = "z",
) -> torch.Tensor:
    """The (3, H, W) float32 ray of every pixel, cached per camera and size (do not modify it).

    ``kind="z"``: rays scaled to z = 1, so ``z_depth * ray`` is the surface point; ``kind="unit"``:
    unit rays, so ``range * ray`` is. Pixels outside the model's domain (or, for ``"z"``, at or behind
    90 degrees off-axis, where no z-depth exists) get the zero ray; ``depth_to_normals`` marks them
    invalid.
    """
    if kind not in ("z", "unit"):
        raise ValueError(f"kind must be 'z' or 'unit', got {kind!r}")
    K = intrinsics if isinstance(intrinsics, tuple) else _matrix(intrinsics)
    coeffs = () if distortion is None else tuple(float(c) for c in distortion)
    return _rays_cpu(str(model), K, coeffs, int(height), int(width), kind)
