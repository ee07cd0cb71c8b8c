"""Random views of encoder inputs for self-supervised pretraining.

Inputs are laid out as the ``visuo_normal`` encoders see them: RGB float in [0, 1], normals float
in [-1, 1] (OpenCV camera frame, invalid = 0), and for early fusion the two stacked into 6 channels
(RGB first). Every view gets the same *spatial* change on all of its channels:

* a random resized crop back to the input size (kornia), with normals resampled as vectors: a pixel
  stays valid only where all its source pixels were valid, and is renormalised to unit length;
* a horizontal flip, which mirrors the camera's x axis, so n_x is negated (flipping the image alone
  would describe a surface that does not exist).

Photometric changes (colour jitter, grayscale, blur) touch RGB channels only, as does the optional
green-screen background replacement (for frames rendered or filmed in front of a green screen: each
view gets its own background, so the encoder learns to ignore it). Normals get spatial
changes only, by construction: their values are geometry, and a colour change of a normal map is no
longer a normal map.

Normals do get the paper's Gaussian blur (its BYOL on normal maps, ``train_surface_enc_byol.py``:
3x3 kernel, sigma drawn in [1, 2], p 0.2, after the flip and before the random resized crop, which is
where :class:`ViewAugmentation` applies it too), as :class:`NormalBlur`: kornia's ``gaussian_blur2d``
on each channel of the vectors, reflect padding like torchvision's. The paper blurs the (n + 1) / 2
encoding as an image; the blur is linear with weights summing to 1, so that is exactly the blur of the
vectors, re-encoded. It is then **renormalised** (the paper's is not): a blurred vector is shorter where
normals disagree (20% at a 90 degree crease, sigma 1), a length that only pretraining views would
carry, since the policy sees unit normals (and this module's crop renormalises for the same reason).
Renormalised, the blur is the normal map of a smoothed surface; its direction is the paper's blur
exactly. Invalid pixels stay 0, and their zeros only shorten a valid neighbour's sum, so after
renormalising they do not bend its direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import kornia.augmentation as K
import kornia.filters
import torch
from torch import Tensor

from lerobot_normals.normals.spatial import hflip_normals

__all__ = [
    "MODALITIES",
    "NormalBlur",
    "RGBGreenScreen",
    "ViewAugmentation",
    "flip_horizontal",
    "modality_channels",
]

#: modality -> (RGB channels, normal channels) of the encoder input
MODALITIES: dict[str, tuple[int, int]] = {"rgb": (3, 0), "normal": (0, 3), "early": (3, 3)}

#: a resampled pixel counts as valid only if (nearly) all of its source pixels were
_VALID_AFTER_RESAMPLE = 0.999


def modality_channels(modality: str) -> tuple[int, int]:
    """(RGB channels, normal channels) of ``modality``; raises a ValueError naming the valid ones."""
    if modality not in MODALITIES:
        raise ValueError(f"unknown modality {modality!r}; valid modalities are {list(MODALITIES)}")
    return MODALITIES[modality]


def flip_horizontal(x: Tensor, modality: str) -> Tensor:
    """Mirror (B, C, H, W) left-right; the normals' x component changes sign (invalid 0 stays 0).

    Channels past the modality's own (a mask, say) are mirrored and left otherwise unchanged.
    """
    n_rgb, n_normal = modality_channels(modality)
    if not n_normal:
        return x.flip(-1)
    # the normals' flip (n_x negated) is the one in lerobot_normals.normals.spatial, shared with the policy
    parts = [x[:, :n_rgb].flip(-1), hflip_normals(x[:, n_rgb : n_rgb + 3]), x[:, n_rgb + 3 :].flip(-1)]
    return torch.cat(parts, dim=1)


class RGBGreenScreen:
    """Green-screen background replacement of the RGB channels of a modality's input; other channels
    (normals) pass through untouched.

    Takes (B, C, H, W) frames or (B, T, C, H, W) windows, whose T frames share one decision and one
    background (so they still differ by the motion alone). Keying: :class:`GreenScreenAugmenter`.
    """

    def __init__(self, modality: str, p: float, backgrounds: str = "procedural") -> None:
        self.n_rgb = modality_channels(modality)[0]
        if not self.n_rgb:
            raise ValueError(
                f"greenscreen_p: modality {modality!r} has no RGB channels to replace the background of"
            )
        from lerobot_normals.augment.compose import GreenScreenAugmenter

        self.augmenter = GreenScreenAugmenter(p, backgrounds=backgrounds)

    def __call__(self, x: Tensor) -> Tensor:
        channel_dim = x.ndim - 3
        rgb = self.augmenter(x.narrow(channel_dim, 0, self.n_rgb).contiguous()).images
        rest = x.narrow(channel_dim, self.n_rgb, x.shape[channel_dim] - self.n_rgb)
        return torch.cat([rgb, rest], dim=channel_dim) if rest.shape[channel_dim] else rgb


@dataclass
class NormalBlur:
    """The paper's Gaussian blur of a normal map (3x3, sigma uniform in ``sigma``, probability ``p``),
    per channel, renormalised, invalid pixels kept 0 (the module docstring says why).

    ``draw`` makes the random choices (uses torch's global RNG: one ``rand`` for the decisions, one for
    the sigmas) and ``apply`` blurs with them, so a test can redraw them; calling it does both.
    """

    p: float = 0.2
    sigma: tuple[float, float] = (1.0, 2.0)
    kernel_size: int = 3

    def __post_init__(self) -> None:
        if not 0.0 <= self.p <= 1.0:
            raise ValueError(f"normal_blur_p: expected a probability in [0, 1], got {self.p}")
        lo, hi = self.sigma
        if not 0.0 < lo <= hi:
            raise ValueError(f"normal_blur_sigma: expected 0 < min <= max, got {self.sigma}")

    def draw(self, batch: int, device: torch.device | str = "cpu") -> tuple[Tensor, Tensor]:
        """(which samples are blurred (B,) bool, the sigma of each (B,))."""
        lo, hi = self.sigma
        blurred = torch.rand(batch, device=device) < self.p
        sigma = lo + (hi - lo) * torch.rand(batch, device=device)
        return blurred, sigma

    def apply(self, normals: Tensor, blurred: Tensor, sigma: Tensor) -> Tensor:
        """Blur the samples ``blurred`` of (B, 3, H, W) unit normals with their ``sigma``."""
        if not bool(blurred.any()):
            return normals
        picked = normals[blurred]
        s = sigma[blurred].to(picked.dtype)
        k = self.kernel_size
        out = kornia.filters.gaussian_blur2d(
            picked, (k, k), torch.stack([s, s], dim=-1), border_type="reflect"
        )
        length = out.norm(dim=1, keepdim=True)
        valid = (picked.abs().sum(1, keepdim=True) > 0) & (length > 1e-6)
        out = torch.where(valid, out / length.clamp_min(1e-6), torch.zeros_like(out))
        result = normals.clone()
        result[blurred] = out
        return result

    def __call__(self, normals: Tensor) -> Tensor:
        return self.apply(normals, *self.draw(normals.shape[0], normals.device))


@dataclass
class ViewAugmentation:
    """Draws one random view per sample of a batch (BYOL's two views are two calls).

    Args:
        modality: ``rgb``, ``normal`` or ``early`` (see :data:`MODALITIES`).
        crop_p: probability of the random resized crop (0: views keep the whole frame, as for RGB views
            meant to stay aware of where things are).
        crop_scale / crop_ratio: area fraction and aspect range of the random resized crop. Wrist
            images are small and the object fills much of them, so the default keeps at least 60%.
        flip_p: probability of a horizontal flip.
        color_jitter_p, brightness, contrast, saturation, hue: colour jitter of the RGB channels.
        grayscale_p: probability of turning the RGB channels gray.
        blur_p, blur_sigma: Gaussian blur of the RGB channels (3x3 kernel, as fits 64-128 px).
        normal_blur_p, normal_blur_sigma: the paper's Gaussian blur of the normal channels
            (:class:`NormalBlur`: 3x3, sigma in [1, 2], p 0.2), before the crop; 0 turns it off.
        greenscreen_p, greenscreen_backgrounds: probability of keying out a green background and
            replacing it (a :mod:`lerobot_normals.augment` background source), before the crop.
    Photometric probabilities are ignored for ``normal`` (there are no RGB channels), the normal blur
    for ``rgb``. The paper's crop is torchvision's default scale (0.08, 1): ``crop_scale=(0.08, 1.0)``.
    """

    modality: str = "normal"
    crop_p: float = 1.0
    crop_scale: tuple[float, float] = (0.6, 1.0)
    crop_ratio: tuple[float, float] = (3 / 4, 4 / 3)
    flip_p: float = 0.5
    color_jitter_p: float = 0.8
    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.2
    hue: float = 0.1
    grayscale_p: float = 0.2
    blur_p: float = 0.2
    blur_sigma: tuple[float, float] = (0.1, 2.0)
    normal_blur_p: float = 0.2
    normal_blur_sigma: tuple[float, float] = (1.0, 2.0)
    greenscreen_p: float = 0.0
    greenscreen_backgrounds: str = "procedural"

    def __post_init__(self) -> None:
        self.n_rgb, self.n_normal = modality_channels(self.modality)
        lo, hi = self.crop_scale
        if not 0.0 < lo <= hi <= 1.0:
            raise ValueError(f"crop_scale: expected 0 < min <= max <= 1, got {self.crop_scale}")
        for name in ("crop_p", "flip_p", "color_jitter_p", "grayscale_p", "blur_p", "greenscreen_p"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: expected a probability in [0, 1], got {getattr(self, name)}")
        self._photometric = self._greenscreen = self.normal_blur = None
        if self.n_normal and self.normal_blur_p > 0:
            self.normal_blur = NormalBlur(self.normal_blur_p, tuple(self.normal_blur_sigma))
        if self.greenscreen_p > 0:
            self._greenscreen = RGBGreenScreen(
                self.modality, self.greenscreen_p, self.greenscreen_backgrounds
            )
        if self.n_rgb:
            self._photometric = K.AugmentationSequential(
                K.ColorJitter(
                    self.brightness, self.contrast, self.saturation, self.hue, p=self.color_jitter_p
                ),
                K.RandomGrayscale(p=self.grayscale_p),
                K.RandomGaussianBlur((3, 3), self.blur_sigma, p=self.blur_p),
            )

    @property
    def channels(self) -> int:
        return self.n_rgb + self.n_normal

    def __call__(self, x: Tensor) -> Tensor:
        """(B, C, H, W) float -> a random view of the same shape (uses torch's global RNG)."""
        if x.ndim != 4 or x.shape[1] != self.channels:
            raise ValueError(
                f"ViewAugmentation({self.modality!r}): expected (B, {self.channels}, H, W), got {tuple(x.shape)}"
            )
        b, _, h, w = x.shape
        if self._greenscreen is not None:
            x = self._greenscreen(x)
        if self.normal_blur is not None:  # the paper's order: (flip,) blur, then the crop
            x = torch.cat([x[:, : self.n_rgb], self.normal_blur(x[:, self.n_rgb :])], dim=1)
        parts = [x]
        if self.n_normal:  # carry the validity mask through the resampling
            normals = x[:, self.n_rgb :]
            parts.append((normals.abs().sum(1, keepdim=True) > 0).to(x.dtype))
        stacked = torch.cat(parts, dim=1)
        if self.crop_p > 0:
            crop = K.RandomResizedCrop((h, w), scale=self.crop_scale, ratio=self.crop_ratio, p=self.crop_p)
            stacked = crop(stacked)
        if self.flip_p > 0:
            flip = torch.rand(b, device=x.device) < self.flip_p
            if bool(flip.any()):
                stacked = stacked.clone()
                stacked[flip] = flip_horizontal(stacked[flip], self.modality)
        out = stacked[:, : self.channels]
        if self.n_normal:
            valid = stacked[:, self.channels :] >= _VALID_AFTER_RESAMPLE
            normals = out[:, self.n_rgb :]
            length = normals.norm(dim=1, keepdim=True).clamp_min(1e-6)
            normals = torch.where(valid, normals / length, torch.zeros_like(normals))
            out = torch.cat([out[:, : self.n_rgb], normals], dim=1) if self.n_rgb else normals
        if self._photometric is not None:
            rgb = self._photometric(out[:, : self.n_rgb].clamp(0.0, 1.0))
            out = torch.cat([rgb, out[:, self.n_rgb :]], dim=1) if self.n_normal else rgb
        return out.contiguous()
