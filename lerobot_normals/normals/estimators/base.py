"""The estimator interface and its registry.

An estimator maps a batch of RGB frames (B, 3, H, W) float in [0, 1] -- plus depth (B, 1, H, W) in
metres and intrinsics (B, 3, 3) where it needs them -- to ``(normals, valid)``: normals (B, 3, H, W)
in the canonical frame (OpenCV axes, camera-facing, invalid = 0) and valid (B, 1, H, W) bool.
Every backend converts its own convention on output, so callers never see it.

Camera models (``camera_model``, ``distortion``; see :mod:`lerobot_normals.normals.cameras`): a backend
that back-projects through any lens itself (``depth``) sets ``handles_camera_models``; for the others
(learned estimators trained on perspective images) a non-pinhole frame is rectified to a virtual
pinhole, estimated there and mapped back (:mod:`lerobot_normals.normals.rectify`).

Backends register by name (diffusers/timm style) so configs can name them as a string, in
``ESTIMATOR_REGISTRY``, a :class:`lerobot_normals.registry.Registry` like every other registry here.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import ClassVar

import torch

from lerobot_normals.normals.cameras import Camera, check_camera_model
from lerobot_normals.normals.geometry import intrinsics_from_assumed_fov
from lerobot_normals.registry import Registry

__all__ = [
    "NormalEstimator",
    "register_estimator",
    "make_estimator",
    "available_estimators",
    "ESTIMATOR_REGISTRY",
]

logger = logging.getLogger(__name__)

#: ``name -> estimator class``: the project's one registry type (a dict). Idempotent, as
#: ``register_estimator`` always was: the same class registered again under its name is a no-op.
ESTIMATOR_REGISTRY: Registry[NormalEstimator] = Registry("normal estimator", idempotent=True)


def register_estimator(name: str) -> Callable[[type[NormalEstimator]], type[NormalEstimator]]:
    """Class decorator: make a backend constructible with ``make_estimator(name, ...)``.

    Sets the class's ``name``; another class under a taken name is refused, the same class again is a no-op.
    """
    return ESTIMATOR_REGISTRY.register(name)


def available_estimators() -> list[str]:
    """Names accepted by :func:`make_estimator`."""
    return sorted(ESTIMATOR_REGISTRY)


def make_estimator(name: str, **options: object) -> NormalEstimator:
    """Build the estimator registered as ``name`` with backend-specific ``options``.

    Learned backends load their weights lazily, on the first call, so building one is cheap and
    never touches the network.
    """
    cls = ESTIMATOR_REGISTRY.get_class(name)  # "unknown normal estimator 'x'; available: [...]"
    try:
        return cls(**options)
    except TypeError as err:
        raise ValueError(f"estimator {name!r}: bad options {sorted(options)}: {err}") from err


class NormalEstimator:
    """Base class: input checks, intrinsics fallback, canonical output. Subclasses implement ``_estimate``."""

    name: ClassVar[str] = ""
    #: whether ``depth`` must be given
    requires_depth: ClassVar[bool] = False
    #: whether ``_estimate`` takes ``camera_model``/``distortion`` itself (else fisheyes are rectified)
    handles_camera_models: ClassVar[bool] = False

    def __call__(
        self,
        rgb: torch.Tensor | None,
        depth: torch.Tensor | None = None,
        intrinsics: torch.Tensor | None = None,
        *,
        camera_model: str = "pinhole",
        distortion: Sequence[float] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Estimate normals for a batch; see the module docstring for shapes and conventions."""
        ref = self._check_inputs(rgb, depth)
        batch, _, height, width = ref.shape
        coeffs = check_camera_model(camera_model).check_coefficients(distortion)
        if camera_model != "pinhole" and intrinsics is None:
            raise ValueError(
                f"{self.name}: camera_model={camera_model!r} needs its intrinsics (the 3x3 matrix of that model); "
                "none were given"
            )
        intrinsics = self._resolve_intrinsics(intrinsics, batch, height, width)
        if batch == 0:
            empty = torch.zeros((0, 3, height, width), dtype=torch.float32)
            return empty, torch.zeros((0, 1, height, width), dtype=torch.bool)
        if self.handles_camera_models:
            return self._estimate(rgb, depth, intrinsics, camera_model=camera_model, distortion=coeffs)
        if camera_model == "pinhole":
            return self._estimate(rgb, depth, intrinsics)
        from lerobot_normals.normals.rectify import estimate_through_pinhole

        if not bool((intrinsics == intrinsics[:1]).all()):
            raise ValueError(
                f"{self.name}: a {camera_model!r} batch must share one camera (one 3x3 intrinsics)"
            )
        camera = Camera(camera_model, intrinsics[0], coeffs, height, width)
        assert rgb is not None  # learned backends read RGB
        return estimate_through_pinhole(lambda x, K: self._estimate(x, None, K), rgb, camera)

    def load(self) -> NormalEstimator:
        """Fetch and build the weights now rather than on the first call; returns ``self``.

        Learned backends override it (a missing download raises ``WeightsDownloadError`` here), so a
        batch job can fail before it writes anything; backends without weights have nothing to load.
        """
        return self

    def _estimate(
        self, rgb: torch.Tensor | None, depth: torch.Tensor | None, intrinsics: torch.Tensor, **camera: object
    ) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def _check_inputs(self, rgb: torch.Tensor | None, depth: torch.Tensor | None) -> torch.Tensor:
        if rgb is not None:
            if not isinstance(rgb, torch.Tensor) or rgb.ndim != 4 or rgb.shape[1] != 3:
                shape = tuple(rgb.shape) if isinstance(rgb, torch.Tensor) else type(rgb).__name__
                raise ValueError(f"{self.name}: rgb must be a (B, 3, H, W) tensor in [0, 1], got {shape}")
            if not rgb.is_floating_point():
                raise ValueError(
                    f"{self.name}: rgb must be float in [0, 1], got {rgb.dtype} (divide uint8 by 255)"
                )
        bad_depth = not isinstance(depth, torch.Tensor) or depth.ndim != 4 or depth.shape[1] != 1
        if depth is not None and bad_depth:
            shape = tuple(depth.shape) if isinstance(depth, torch.Tensor) else type(depth).__name__
            raise ValueError(f"{self.name}: depth must be a (B, 1, H, W) tensor in metres, got {shape}")
        if self.requires_depth and depth is None:
            raise ValueError(
                f"estimator {self.name!r} needs a depth image (B, 1, H, W) in metres; none was given"
            )
        if not self.requires_depth and rgb is None:
            raise ValueError(f"estimator {self.name!r} needs an rgb image (B, 3, H, W); none was given")
        if (
            rgb is not None
            and depth is not None
            and (rgb.shape[0] != depth.shape[0] or rgb.shape[-2:] != depth.shape[-2:])
        ):
            raise ValueError(
                f"{self.name}: rgb {tuple(rgb.shape)} and depth {tuple(depth.shape)} must share batch size and (H, W)"
            )
        return depth if self.requires_depth else rgb

    def _resolve_intrinsics(
        self, intrinsics: torch.Tensor | None, batch: int, height: int, width: int
    ) -> torch.Tensor:
        if intrinsics is None:
            if not getattr(self, "_warned_fov", False):
                logger.warning(
                    "%s: no intrinsics given; assuming a 60 degree field of view across the longer side",
                    self.name,
                )
                self._warned_fov = True
            return intrinsics_from_assumed_fov(height, width).expand(batch, 3, 3).clone()
        intrinsics = torch.as_tensor(intrinsics, dtype=torch.float32)
        if intrinsics.ndim == 2:
            intrinsics = intrinsics.unsqueeze(0)
        if intrinsics.ndim != 3 or intrinsics.shape[1:] != (3, 3) or intrinsics.shape[0] not in (1, batch):
            raise ValueError(
                f"{self.name}: intrinsics must be (3, 3) or ({batch}, 3, 3), got {tuple(intrinsics.shape)}"
            )
        cx, cy = intrinsics[:, 0, 2], intrinsics[:, 1, 2]
        if bool(((cx < -0.5) | (cx > width - 0.5) | (cy < -0.5) | (cy > height - 0.5)).any()):
            raise ValueError(
                f"{self.name}: the intrinsics' principal point {[(round(float(a), 2), round(float(b), 2)) for a, b in zip(cx, cy, strict=True)][:3]} "
                f"lies outside the {width}x{height} image: intrinsics must be given at the image resolution "
                "(rescale them after a crop or resize with lerobot_normals.normals.cameras.Camera.cropped_resized)"
            )
        return intrinsics.expand(batch, 3, 3).clone()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def chunks(batch: int, size: int) -> list[slice]:
    """Slices covering ``range(batch)`` in pieces of at most ``size`` (bounded memory for learned models)."""
    size = max(1, int(size))
    return [slice(i, min(i + size, batch)) for i in range(0, batch, size)]


def resolve_device(device: str | torch.device | None) -> torch.device:
    """``None``/"auto" -> LeRobot's pick (a GPU where torch sees one, else the CPU); any other name is
    checked to be a device that is here (:func:`lerobot_normals.devices.resolve_device`), so a
    ``device: cuda`` on a machine without one is refused when the estimator is built, naming the option."""
    from lerobot_normals.devices import resolve_device as resolve_name

    return torch.device(resolve_name("auto" if device is None else str(device), flag="device"))


def finalize_output(
    normals: torch.Tensor, extra_valid: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Renormalise a predicted map, mark non-finite or degenerate pixels invalid and zero them."""
    normals = normals.float()
    finite = torch.isfinite(normals).all(dim=1, keepdim=True)
    normals = torch.where(finite, normals, torch.zeros_like(normals))
    # (explicit sum of squares: torch.linalg.vector_norm over a strided channel dim is ~30x slower on CPU)
    norm = (normals * normals).sum(dim=1, keepdim=True).sqrt()
    valid = finite & (norm > 1e-6)
    if extra_valid is not None:
        valid &= extra_valid
    normals = normals / norm.clamp_min(1e-12) * valid
    return normals, valid
