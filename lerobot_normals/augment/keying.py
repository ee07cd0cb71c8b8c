"""Chroma keying: a soft background matte from the distance to the key colour in the CbCr plane.

Why CbCr: chroma separates the screen's hue from its brightness, so uneven lighting on the screen
moves pixels less than in RGB (GreenAug uses the same rule). Two tolerances turn the distance into
a soft alpha: fully background below ``tol_inner``, fully foreground above ``tol_outer``, linear in
between. A light opening+closing removes speckles and pinholes, a small Gaussian feathers the matte,
and green spill (the screen's light bleeding into object edges) is clamped in a band around it.

Two front ends share the same maths: :meth:`ChromaKeyer.matte_np` for uint8 HWC frames (OpenCV) and
:meth:`ChromaKeyer.matte` for float (B, 3, H, W) batches in [0, 1] (torch/kornia). All distances
and tolerances are on the 0-255 scale. Alpha is the *background* weight: 1 = replace.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import kornia
import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from lerobot_normals.constants import KEY_GREEN_RGB

__all__ = ["ChromaKeyConfig", "ChromaKeyer", "rgb_to_cbcr_np", "check_image_batch", "check_frame_np"]

# BT.601 full-range chroma of (R, G, B) in [0, 255], the convention of OpenCV and kornia.
_CB = np.array([-0.168736, -0.331264, 0.5])
_CR = np.array([0.5, -0.418688, -0.081312])


@dataclass
class ChromaKeyConfig:
    """Keyer settings. Defaults suit broadcast chroma green (``KEY_GREEN_RGB``) under even light."""

    key_rgb: tuple[int, int, int] | None = KEY_GREEN_RGB  # None: estimate the key per frame ("auto")
    tol_inner: float = 30.0  # CbCr distance below which a pixel is pure background
    tol_outer: float = 48.0  # CbCr distance above which a pixel is pure foreground
    morph_radius: int = 1  # opening + closing on the matte, in pixels; 0 disables
    feather_sigma: float = 0.7  # Gaussian feather of the matte, in pixels; 0 disables
    spill: bool = True  # clamp green excess (G > max(R, B)) near the matte
    spill_band: int = 2  # how far (pixels) from keyed pixels spill is suppressed
    min_key_fraction: float = 0.002  # fewer keyed pixels than this -> "no key colour in this frame"

    def __post_init__(self) -> None:
        if not 0.0 <= self.tol_inner < self.tol_outer:
            raise ValueError(f"need 0 <= tol_inner < tol_outer, got {self.tol_inner} and {self.tol_outer}")
        if self.morph_radius < 0 or self.spill_band < 0 or self.feather_sigma < 0:
            raise ValueError("morph_radius, spill_band and feather_sigma must be >= 0")
        if self.key_rgb is not None:
            if len(self.key_rgb) != 3 or not all(0 <= float(c) <= 255 for c in self.key_rgb):
                raise ValueError(f"key_rgb must be three values in [0, 255], got {self.key_rgb!r}")
            self.key_rgb = tuple(int(round(float(c))) for c in self.key_rgb)  # draccus/JSON give lists


def rgb_to_cbcr_np(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) RGB on the 0-255 scale -> (..., 2) (Cb, Cr) centred on 0."""
    rgb = np.asarray(rgb, dtype=np.float32)
    return np.stack([rgb @ _CB.astype(np.float32), rgb @ _CR.astype(np.float32)], -1)


def check_frame_np(frame: np.ndarray, name: str = "frame") -> None:
    if not isinstance(frame, np.ndarray):
        raise TypeError(f"{name}: expected a numpy array, got {type(frame).__name__}")
    if frame.dtype != np.uint8:
        raise TypeError(f"{name}: expected dtype uint8 (HWC, 0-255), got {frame.dtype}")
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"{name}: expected shape (H, W, 3), got {tuple(frame.shape)}")


def check_image_batch(images: torch.Tensor, name: str = "images") -> None:
    if not isinstance(images, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(images).__name__}")
    if not images.is_floating_point():
        raise TypeError(
            f"{name}: expected a float tensor in [0, 1], got {images.dtype} (divide uint8 by 255)"
        )
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (B, 3, H, W), got {tuple(images.shape)}")
    if images.numel() and float(images.amax()) > 1.0 + 1e-3:
        raise ValueError(
            f"{name}: values exceed 1 (max {float(images.amax()):.1f}); expected [0, 1], not 0-255"
        )


class ChromaKeyer:
    """Soft chroma-key matte plus spill suppression, for numpy frames and torch batches."""

    def __init__(self, config: ChromaKeyConfig | None = None, *, backend: str = "auto") -> None:
        """``backend``: ``auto`` uses OpenCV for CPU tensors and torch/kornia on accelerators;
        ``torch`` forces the torch path (same maths; tests compare the two)."""
        if backend not in ("auto", "torch"):
            raise ValueError(f"backend must be 'auto' or 'torch', got {backend!r}")
        self.backend = backend
        self.config = config or ChromaKeyConfig()
        c = self.config
        self._key_cbcr = None if c.key_rgb is None else rgb_to_cbcr_np(np.array(c.key_rgb, np.float32))

    # ----------------------------------------------------------------------------------- numpy
    def matte_np(self, frame: np.ndarray) -> tuple[np.ndarray, bool]:
        """Background alpha (H, W) float32 in [0, 1] of a uint8 RGB frame, and whether the key was found."""
        check_frame_np(frame)
        return self._matte_cv2(frame.astype(np.float32) * (1.0 / 255.0))

    def _matte_cv2(self, rgb: np.ndarray) -> tuple[np.ndarray, bool]:
        """The matte of one float32 (H, W, 3) frame in [0, 1], with OpenCV (fast on CPU)."""
        c = self.config
        ycrcb = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb)  # float input: chroma offset 0.5
        cbcr = (np.stack([ycrcb[..., 2], ycrcb[..., 1]], -1) - 0.5) * 255.0
        key = self._key_cbcr if self._key_cbcr is not None else self._estimate_key_np(rgb * 255.0, cbcr)
        if key is None:
            return np.zeros(rgb.shape[:2], np.float32), False
        dist = cv2.magnitude(cbcr[..., 0] - key[0], cbcr[..., 1] - key[1])
        alpha = np.clip((c.tol_outer - dist) * (1.0 / (c.tol_outer - c.tol_inner)), 0.0, 1.0).astype(
            np.float32
        )
        if c.morph_radius > 0:
            kernel = np.ones((2 * c.morph_radius + 1,) * 2, np.uint8)
            alpha = cv2.morphologyEx(alpha, cv2.MORPH_OPEN, kernel, borderType=cv2.BORDER_REPLICATE)
            alpha = cv2.morphologyEx(alpha, cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_REPLICATE)
        if c.feather_sigma > 0:
            k = 2 * int(np.ceil(3 * c.feather_sigma)) + 1
            alpha = cv2.GaussianBlur(alpha, (k, k), c.feather_sigma, borderType=cv2.BORDER_REPLICATE)
        found = float((alpha > 0.5).mean()) >= c.min_key_fraction
        return alpha, found

    def despill_np(self, frame: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """Clamp G to max(R, B) near keyed pixels, weighted by the dilated matte (uint8 in, uint8 out)."""
        c = self.config
        if not c.spill or c.spill_band == 0:
            return frame
        kernel = np.ones((2 * c.spill_band + 1,) * 2, np.uint8)
        weight = cv2.dilate(alpha, kernel, borderType=cv2.BORDER_REPLICATE)
        f = frame.astype(np.float32)
        excess = np.maximum(f[..., 1] - np.maximum(f[..., 0], f[..., 2]), 0.0)
        f[..., 1] -= weight * excess
        return np.clip(np.rint(f), 0, 255).astype(np.uint8)

    def _despill_cv2(self, rgb: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """Float (H, W, 3) in [0, 1] twin of :meth:`despill_np`, used for CPU tensors."""
        kernel = np.ones((2 * self.config.spill_band + 1,) * 2, np.uint8)
        weight = cv2.dilate(alpha, kernel, borderType=cv2.BORDER_REPLICATE)
        out = rgb.copy()
        excess = np.maximum(rgb[..., 1] - np.maximum(rgb[..., 0], rgb[..., 2]), 0.0)
        out[..., 1] -= weight * excess
        return out

    def _estimate_key_np(self, frame: np.ndarray, cbcr: np.ndarray) -> np.ndarray | None:
        f = frame.astype(np.float32)
        screen = f[..., 1] > 1.15 * np.maximum(f[..., 0], f[..., 2]) + 10.0
        if screen.mean() < self.config.min_key_fraction:
            return None
        return np.median(cbcr[screen], axis=0)

    # ----------------------------------------------------------------------------------- torch
    def matte(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Background alpha (B, 1, H, W) in [0, 1] of float RGB (B, 3, H, W), and found (B,) bool."""
        check_image_batch(images)
        if (
            self.backend == "auto" and images.device.type == "cpu"
        ):  # OpenCV is ~10x faster than torch for these small filters on CPU
            hwc = images.detach().float().permute(0, 2, 3, 1).contiguous().numpy()
            res = [self._matte_cv2(f) for f in hwc]
            alpha = torch.from_numpy(np.stack([a for a, _ in res]))[:, None]
            return alpha, torch.tensor([f for _, f in res], dtype=torch.bool)
        c = self.config
        ycbcr = kornia.color.rgb_to_ycbcr(images.float())
        cbcr = (ycbcr[:, 1:3] - 0.5) * 255.0  # (B, 2, H, W), centred
        if self._key_cbcr is not None:
            key = torch.as_tensor(self._key_cbcr, dtype=cbcr.dtype, device=cbcr.device).view(1, 2, 1, 1)
            has_key = torch.ones(images.shape[0], dtype=torch.bool, device=images.device)
        else:
            key, has_key = self._estimate_key(images, cbcr)
        dist = torch.linalg.vector_norm(cbcr - key, dim=1, keepdim=True)
        alpha = ((c.tol_outer - dist) / (c.tol_outer - c.tol_inner)).clamp_(0.0, 1.0)
        if c.morph_radius > 0:
            alpha = _closing(_opening(alpha, c.morph_radius), c.morph_radius)
        if c.feather_sigma > 0:
            k = 2 * int(np.ceil(3 * c.feather_sigma)) + 1
            alpha = kornia.filters.gaussian_blur2d(
                alpha, (k, k), (c.feather_sigma, c.feather_sigma), border_type="replicate"
            )
        alpha = alpha * has_key.view(-1, 1, 1, 1)
        found = (alpha > 0.5).flatten(1).float().mean(1) >= c.min_key_fraction
        return alpha, found

    def despill(self, images: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
        """Torch twin of :meth:`despill_np` on float (B, 3, H, W)."""
        c = self.config
        if not c.spill or c.spill_band == 0:
            return images
        if self.backend == "auto" and images.device.type == "cpu":
            hwc = images.detach().float().permute(0, 2, 3, 1).contiguous().numpy()
            a = alpha.detach().float()[:, 0].contiguous().numpy()
            out = np.stack([self._despill_cv2(f, m) for f, m in zip(hwc, a, strict=True)])
            return torch.from_numpy(out).permute(0, 3, 1, 2)
        weight = _dilate(alpha, c.spill_band)
        r, g, b = images.unbind(1)
        excess = (g - torch.maximum(r, b)).clamp_min(0.0)
        g = g - weight[:, 0] * excess
        return torch.stack([r, g, b], 1)

    def _estimate_key(self, images: torch.Tensor, cbcr: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r, g, b = (images.float() * 255.0).unbind(1)
        screen = g > 1.15 * torch.maximum(r, b) + 10.0  # (B, H, W)
        keys = torch.zeros(images.shape[0], 2, 1, 1, dtype=cbcr.dtype, device=cbcr.device)
        has_key = screen.flatten(1).float().mean(1) >= self.config.min_key_fraction
        for i in torch.nonzero(has_key).flatten().tolist():
            keys[i, :, 0, 0] = cbcr[i][:, screen[i]].median(dim=1).values
        return keys, has_key


def _dilate(x: torch.Tensor, radius: int) -> torch.Tensor:
    k = 2 * radius + 1
    return F.max_pool2d(F.pad(x, (radius,) * 4, mode="replicate"), k, stride=1)


def _erode(x: torch.Tensor, radius: int) -> torch.Tensor:
    return -_dilate(-x, radius)


def _opening(x: torch.Tensor, radius: int) -> torch.Tensor:
    return _dilate(_erode(x, radius), radius)


def _closing(x: torch.Tensor, radius: int) -> torch.Tensor:
    return _erode(_dilate(x, radius), radius)
