"""Chroma keying: a soft background matte from the distance to the key colour in the CbCr plane.

Default (``chroma="normalized"``, ``key_rgb=None``): the screen of a lab, unevenly lit. Two things
break a fixed key with an absolute CbCr distance (the default before issue 22, still there as
``ChromaKeyConfig.studio()``) on such a screen: CbCr is linear in RGB, so where the light on the
screen halves, its chroma halves too and the shadowed screen leaves the tolerance; and real paints
and cloths are not broadcast green ((40, 151, 86) is 32 CbCr units from (0, 177, 64) at full light,
58 at half light, against tolerances of 30/48). Measured on 24 procedural frames of a physical screen
(:mod:`.realscreen`: gradients to 45-60 % light, arm shadows, six greens, noise, blur, JPEG), the
fixed key's mean background IoU is 0.203 and 7 frames are "no key colour"; the default's is 0.973,
min 0.953 (on 240 such frames: 0.974, min 0.939), and it keeps the sim renders' 0.996
(``benchmarks/bench_greenscreen.py``).

So the default keys in *luminance-normalised* chroma, n = (Cb, Cr) / max(Y, ``y_floor``), which a
change of light level leaves unchanged, and estimates the key per frame: the lower median of n over
the frame's screen-like pixels (hue within ``hue_window`` degrees of ``nominal_rgb``'s, saturation
|n| >= ``min_saturation``). The distance is relative to the key's own saturation, d = |n - k| / |k|,
so 0 is the key, 1 is grey whatever the green, and the tolerances ``rel_inner``/``rel_outer`` mean
the same for a vivid and a dull screen. ``y_floor`` keeps dark pixels (black objects, sensor noise
in shadows) from being scaled up into colours: below it, chroma shrinks towards grey, i.e. foreground.

Temporal stability: the median over thousands of screen pixels hardly moves with sensor noise (the
estimates of one episode's frames lie within 1.6 % of each other), so per-frame keys do not flicker:
between consecutive frames >= 99.4 % of the static pixels' mattes agree, the rest being pixels on
object edges (>= 99.9 % off them); one key per episode changes neither figure measurably.

Where it loses IoU: the pixel-wide boundary. A blend of a dark object and the screen looks exactly
like shadowed screen (keyed), a blend with a white object like a paler one (partly kept).

Fallback: a frame with fewer screen-like pixels than ``min_key_fraction`` is keyed to
``nominal_rgb``; it is reported found only if ``min_key_fraction`` of its pixels then key (a frame
with no green at all: alpha 0, found False, and the compositor leaves it unchanged).

A fixed ``key_rgb`` skips the estimate (a studio screen of known colour, or one key for a whole
episode: ``keyer.with_key(keyer.estimate_key_rgb(episode_frames))``). ``chroma="absolute"`` uses the
plain CbCr distance on the 0-255 scale with ``tol_inner``/``tol_outer``; with ``key_rgb=KEY_GREEN_RGB``
that is the old default exactly.

Known limit: colour keying cannot tell a green object from a green screen. An object whose hue is
within the tolerance of the screen's (e.g. the screen's own paint, at any brightness) is keyed as
background; yellow-greens and olive greens further than ``rel_outer`` are kept (tests/augment).

After the distance: soft alpha (1 below the inner tolerance, 0 above the outer, linear between),
a light opening+closing against speckles and pinholes, a small Gaussian feather, and green spill
(the screen's light on object edges) clamped in a band around the matte.

Two front ends share the same maths: :meth:`ChromaKeyer.matte_np` for uint8 HWC frames (OpenCV) and
:meth:`ChromaKeyer.matte` for float (B, 3, H, W) batches in [0, 1] (torch/kornia). Alpha is the
*background* weight: 1 = replace.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import kornia
import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from lerobot_normals.constants import KEY_GREEN_RGB

__all__ = [
    "CHROMA_MODES",
    "ChromaKeyConfig",
    "ChromaKeyer",
    "rgb_to_cbcr_np",
    "check_image_batch",
    "check_frame_np",
]

CHROMA_MODES = ("normalized", "absolute")

# BT.601 full-range (Y, Cb, Cr) of (R, G, B) in [0, 255], the convention of OpenCV and kornia.
_Y = np.array([0.299, 0.587, 0.114])
_CB = np.array([-0.168736, -0.331264, 0.5])
_CR = np.array([0.5, -0.418688, -0.081312])


def _rgb_triplet(field: str, value) -> tuple[int, int, int]:
    if value is None or len(value) != 3 or not all(0 <= float(c) <= 255 for c in value):
        raise ValueError(
            f"ChromaKeyConfig.{field}: expected three values in [0, 255] (R, G, B), got {value!r}"
        )
    return tuple(int(round(float(c))) for c in value)  # draccus/JSON give lists


@dataclass
class ChromaKeyConfig:
    """Keyer settings; the defaults key a real, unevenly lit green screen (module docstring)."""

    key_rgb: tuple[int, int, int] | None = None  # None: estimate the key from each frame; a colour: key to it
    chroma: str = "normalized"  # "normalized": (Cb, Cr) / max(Y, y_floor), rel_*; "absolute": CbCr, tol_*
    rel_inner: float = 0.35  # normalized: d = |n - k| / |k| below which a pixel is pure background
    rel_outer: float = 0.6  # normalized: d above which a pixel is pure foreground (grey is d = 1)
    tol_inner: float = 30.0  # absolute: CbCr distance (0-255) below which a pixel is pure background
    tol_outer: float = 48.0  # absolute: CbCr distance above which a pixel is pure foreground
    y_floor: float = 24.0  # normalized: luminance (0-255) below which chroma is not scaled up
    nominal_rgb: tuple[int, int, int] = KEY_GREEN_RGB  # the screen's nominal colour: estimate + fallback
    hue_window: float = 40.0  # estimate: screen-like pixels are within this many degrees of its hue
    min_saturation: float = 0.2  # estimate: ... and have |n| >= this (grey 0, broadcast green 0.75)
    morph_radius: int = 1  # opening + closing on the matte, in pixels; 0 disables
    feather_sigma: float = 0.7  # Gaussian feather of the matte, in pixels; 0 disables
    spill: bool = True  # clamp green excess (G > max(R, B)) near the matte
    spill_band: int = 2  # how far (pixels) from keyed pixels spill is suppressed
    min_key_fraction: float = 0.002  # fewer keyed pixels than this -> "no key colour in this frame"

    @classmethod
    def studio(cls, **overrides) -> ChromaKeyConfig:
        """The pre-issue-22 default: fixed broadcast green, absolute CbCr distance, tolerances 30/48.

        Right for an evenly lit screen of known colour (and the simulator's renders); misses shadowed
        or off-colour screens."""
        return cls(**{"key_rgb": KEY_GREEN_RGB, "chroma": "absolute", **overrides})

    def __post_init__(self) -> None:
        if self.chroma not in CHROMA_MODES:
            raise ValueError(f"ChromaKeyConfig.chroma: expected one of {CHROMA_MODES}, got {self.chroma!r}")
        if not 0.0 <= self.tol_inner < self.tol_outer:
            raise ValueError(
                f"ChromaKeyConfig.tol_inner/tol_outer: need 0 <= tol_inner < tol_outer (CbCr, 0-255), "
                f"got {self.tol_inner} and {self.tol_outer}"
            )
        if not 0.0 <= self.rel_inner < self.rel_outer < 1.0:
            raise ValueError(
                f"ChromaKeyConfig.rel_inner/rel_outer: need 0 <= rel_inner < rel_outer < 1 (fractions of the "
                f"key's saturation; grey is at 1), got {self.rel_inner} and {self.rel_outer}"
            )
        for name in ("morph_radius", "spill_band"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 0:
                raise ValueError(f"ChromaKeyConfig.{name}: expected an integer >= 0 (pixels), got {v!r}")
            setattr(self, name, int(v))
        if not self.feather_sigma >= 0:
            raise ValueError(
                f"ChromaKeyConfig.feather_sigma: expected >= 0 (pixels), got {self.feather_sigma!r}"
            )
        if not self.y_floor > 0:
            raise ValueError(
                f"ChromaKeyConfig.y_floor: expected > 0 (luminance, 0-255), got {self.y_floor!r}"
            )
        if not 0 < self.hue_window <= 90:
            raise ValueError(
                f"ChromaKeyConfig.hue_window: expected degrees in (0, 90], got {self.hue_window!r}"
            )
        if not 0 < self.min_saturation < 1:
            raise ValueError(
                f"ChromaKeyConfig.min_saturation: expected a value in (0, 1) (|CbCr| / Y), got {self.min_saturation!r}"
            )
        if not 0 <= self.min_key_fraction <= 1:
            raise ValueError(
                f"ChromaKeyConfig.min_key_fraction: expected a fraction in [0, 1], got {self.min_key_fraction!r}"
            )
        self.nominal_rgb = _rgb_triplet("nominal_rgb", self.nominal_rgb)
        if _saturation(self.nominal_rgb, self.y_floor) < self.min_saturation:
            raise ValueError(
                f"ChromaKeyConfig.nominal_rgb: {self.nominal_rgb} is nearly grey (|CbCr| / Y = "
                f"{_saturation(self.nominal_rgb, self.y_floor):.2f}); expected a screen colour with "
                f"saturation >= min_saturation ({self.min_saturation})"
            )
        if self.key_rgb is not None:
            self.key_rgb = _rgb_triplet("key_rgb", self.key_rgb)
            if self.chroma == "normalized" and _saturation(self.key_rgb, self.y_floor) < 0.05:
                raise ValueError(
                    f"ChromaKeyConfig.key_rgb: {self.key_rgb} is grey or too dark to key in normalized chroma "
                    f"(|CbCr| / max(Y, y_floor) = {_saturation(self.key_rgb, self.y_floor):.3f}, expected >= 0.05)"
                )


def _saturation(rgb, y_floor: float) -> float:
    c = rgb_to_cbcr_np(np.asarray(rgb, np.float32))
    return float(np.hypot(*c) / max(float(np.asarray(rgb, np.float32) @ _Y), y_floor))


def rgb_to_cbcr_np(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) RGB on the 0-255 scale -> (..., 2) (Cb, Cr) centred on 0."""
    rgb = np.asarray(rgb, dtype=np.float32)
    return np.stack([rgb @ _CB.astype(np.float32), rgb @ _CR.astype(np.float32)], -1)


def _ycbcr_to_rgb(y: float, cb: float, cr: float) -> tuple[int, int, int]:
    rgb = np.array([y + 1.402 * cr, y - 0.344136 * cb - 0.714136 * cr, y + 1.772 * cb])
    return tuple(int(v) for v in np.clip(np.rint(rgb), 0, 255))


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


def _hypot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """sqrt(x^2 + y^2) with numpy: ``cv2.magnitude`` rounds differently (1 ulp) with the arrays'
    alignment in memory, which made one frame's matte differ between two identical calls."""
    return np.sqrt(x * x + y * y)


def _lower_median(x: np.ndarray) -> float:
    """Lower median of a 1-D array, the definition ``torch.median`` uses (so both paths agree)."""
    k = (len(x) - 1) // 2
    return float(np.partition(x, k)[k])


def _median_key(chroma: tuple[np.ndarray, np.ndarray], mask: np.ndarray) -> np.ndarray:
    """(2,) per-channel lower median of the masked pixels. Channels are separate 2-D arrays because
    boolean indexing an (H, W, 2) array is ~20x slower (0.45 ms vs 0.02 ms at 128x128)."""
    return np.array([_lower_median(chroma[0][mask]), _lower_median(chroma[1][mask])], np.float32)


class ChromaKeyer:
    """Soft chroma-key matte plus spill suppression, for numpy frames and torch batches."""

    def __init__(self, config: ChromaKeyConfig | None = None, *, backend: str = "auto") -> None:
        """``backend``: ``auto`` uses OpenCV for CPU tensors and torch/kornia on accelerators;
        ``torch`` forces the torch path (same maths; tests compare the two)."""
        if backend not in ("auto", "torch"):
            raise ValueError(f"ChromaKeyer backend: expected 'auto' or 'torch', got {backend!r}")
        self.backend = backend
        self.config = config or ChromaKeyConfig()
        c = self.config
        self._normalized = c.chroma == "normalized"
        if self._normalized:
            self._inner, self._outer = c.rel_inner, c.rel_outer
        else:
            self._inner, self._outer = c.tol_inner, c.tol_outer
        self._key = None if c.key_rgb is None else self._key_of(c.key_rgb)
        self._fallback = self._key_of(c.nominal_rgb)
        nominal = rgb_to_cbcr_np(np.array(c.nominal_rgb, np.float32))
        self._hue_dir = (nominal / np.linalg.norm(nominal)).astype(np.float32)
        self._cos_window = float(math.cos(math.radians(c.hue_window)))

    def _key_of(self, rgb) -> np.ndarray:
        """The key of an RGB colour in this keyer's chroma space: (Cb, Cr), normalised or not."""
        rgb = np.asarray(rgb, np.float32)
        cbcr = rgb_to_cbcr_np(rgb)
        if self._normalized:
            cbcr = cbcr / max(float(rgb @ _Y.astype(np.float32)), self.config.y_floor)
        return cbcr.astype(np.float32)

    def with_key(self, key_rgb: tuple[int, int, int] | None) -> ChromaKeyer:
        """The same keyer with a fixed key (e.g. one estimated over an episode), or estimating (None)."""
        return ChromaKeyer(dataclasses.replace(self.config, key_rgb=key_rgb), backend=self.backend)

    # ----------------------------------------------------------------------------------- numpy
    def matte_np(self, frame: np.ndarray) -> tuple[np.ndarray, bool]:
        """Background alpha (H, W) float32 in [0, 1] of a uint8 RGB frame, and whether the key was found."""
        check_frame_np(frame)
        return self._matte_cv2(frame.astype(np.float32) * (1.0 / 255.0))

    def _chroma_cv2(self, rgb: np.ndarray) -> tuple[np.ndarray, tuple, tuple]:
        """Y (H, W) on 0-255; (Cb, Cr) in this keyer's space; (Cb, Cr) normalised (pairs of (H, W))."""
        y, cr, cb = cv2.split(cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb))  # float input: chroma offset 0.5
        y = y * 255.0
        cb, cr = (cb - 0.5) * 255.0, (cr - 0.5) * 255.0
        y_safe = np.maximum(y, self.config.y_floor)
        norm = (cb / y_safe, cr / y_safe)
        return y, (norm if self._normalized else (cb, cr)), norm

    def _screen_like_np(self, norm: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """(H, W) bool: hue within ``hue_window`` of the nominal colour's and saturation >= min."""
        sat = _hypot(norm[0], norm[1])
        along = norm[0] * self._hue_dir[0] + norm[1] * self._hue_dir[1]
        return (sat >= self.config.min_saturation) & (along >= sat * self._cos_window)

    def _matte_cv2(self, rgb: np.ndarray) -> tuple[np.ndarray, bool]:
        """The matte of one float32 (H, W, 3) frame in [0, 1], with OpenCV (fast on CPU)."""
        c = self.config
        _, chroma, norm = self._chroma_cv2(rgb)
        key = self._key
        if key is None:
            screen = self._screen_like_np(norm)
            key = _median_key(chroma, screen) if screen.mean() >= c.min_key_fraction else self._fallback
        dist = _hypot(chroma[0] - key[0], chroma[1] - key[1])
        if self._normalized:
            dist = dist * (1.0 / float(np.hypot(key[0], key[1])))
        alpha = np.clip((self._outer - dist) * (1.0 / (self._outer - self._inner)), 0.0, 1.0).astype(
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

    def estimate_key_rgb(self, frames: np.ndarray) -> tuple[int, int, int] | None:
        """The key the estimate finds in one uint8 (H, W, 3) frame or pooled over (T, H, W, 3) frames,
        as an RGB colour (at the median luminance of the screen pixels), or None if too few pixels
        look like the screen. Pass it to :meth:`with_key` for one key per episode."""
        frames = np.asarray(frames)
        stack = frames[None] if frames.ndim == 3 else frames
        ys, c0, c1 = [], [], []
        for i, f in enumerate(stack):
            check_frame_np(f, f"frames[{i}]")
            y, chroma, norm = self._chroma_cv2(f.astype(np.float32) * (1.0 / 255.0))
            screen = self._screen_like_np(norm)
            ys.append(y[screen])
            c0.append(chroma[0][screen])
            c1.append(chroma[1][screen])
        n = sum(len(y) for y in ys)
        if n == 0 or n < self.config.min_key_fraction * stack.shape[0] * stack.shape[1] * stack.shape[2]:
            return None
        y_med = _lower_median(np.concatenate(ys))
        key = (_lower_median(np.concatenate(c0)), _lower_median(np.concatenate(c1)))
        scale = max(y_med, self.config.y_floor) if self._normalized else 1.0
        return _ycbcr_to_rgb(y_med, float(key[0]) * scale, float(key[1]) * scale)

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
        y = ycbcr[:, :1] * 255.0
        cbcr = (ycbcr[:, 1:3] - 0.5) * 255.0  # (B, 2, H, W), centred
        norm = cbcr / y.clamp_min(c.y_floor)
        chroma = norm if self._normalized else cbcr
        if self._key is not None:
            key = torch.as_tensor(self._key, dtype=chroma.dtype, device=chroma.device).view(1, 2, 1, 1)
        else:
            key = self._estimate_key(chroma, norm)
        dist = torch.linalg.vector_norm(chroma - key, dim=1, keepdim=True)
        if self._normalized:
            dist = dist / torch.linalg.vector_norm(key, dim=1, keepdim=True)
        alpha = ((self._outer - dist) / (self._outer - self._inner)).clamp_(0.0, 1.0)
        if c.morph_radius > 0:
            alpha = _closing(_opening(alpha, c.morph_radius), c.morph_radius)
        if c.feather_sigma > 0:
            k = 2 * int(np.ceil(3 * c.feather_sigma)) + 1
            alpha = kornia.filters.gaussian_blur2d(
                alpha, (k, k), (c.feather_sigma, c.feather_sigma), border_type="replicate"
            )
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

    def _estimate_key(self, chroma: torch.Tensor, norm: torch.Tensor) -> torch.Tensor:
        """(B, 2, 1, 1) per-frame keys: the lower median of the screen-like pixels, else the fallback."""
        hue_dir = torch.as_tensor(self._hue_dir, dtype=norm.dtype, device=norm.device).view(1, 2, 1, 1)
        sat = torch.linalg.vector_norm(norm, dim=1)
        along = (norm * hue_dir).sum(1)
        screen = (sat >= self.config.min_saturation) & (along >= sat * self._cos_window)  # (B, H, W)
        keys = torch.as_tensor(self._fallback, dtype=chroma.dtype, device=chroma.device)
        keys = keys.view(1, 2, 1, 1).repeat(chroma.shape[0], 1, 1, 1)
        enough = screen.flatten(1).float().mean(1) >= self.config.min_key_fraction
        for i in torch.nonzero(enough).flatten().tolist():
            keys[i, :, 0, 0] = chroma[i][:, screen[i]].median(dim=1).values
        return keys


def _dilate(x: torch.Tensor, radius: int) -> torch.Tensor:
    k = 2 * radius + 1
    return F.max_pool2d(F.pad(x, (radius,) * 4, mode="replicate"), k, stride=1)


def _erode(x: torch.Tensor, radius: int) -> torch.Tensor:
    return -_dilate(-x, radius)


def _opening(x: torch.Tensor, radius: int) -> torch.Tensor:
    return _dilate(_erode(x, radius), radius)


def _closing(x: torch.Tensor, radius: int) -> torch.Tensor:
    return _erode(_dilate(x, radius), radius)
