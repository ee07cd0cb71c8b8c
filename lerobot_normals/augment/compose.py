"""Mask sources and the compositor that replaces the background of RGB batches.

A mask source turns a batch into a background alpha (1 = replace): ``chroma`` keys real green-screen
footage, ``given`` takes a mask from elsewhere (a sim segmentation, a mask key stored in the dataset).
:class:`GreenScreenAugmenter` draws per-sample "apply?" decisions with probability ``p``, samples a
background, suppresses green spill and alpha-blends. Only the RGB it is handed changes; whatever
else is in the observation (normals, depth) never passes through it.

Bad frames never stop training: a frame in which no key colour is found is returned unchanged and
counted (with one warning). Malformed inputs (wrong dtype, shapes that disagree) raise at once,
because they are configuration errors that would repeat on every batch.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import torch

from lerobot_normals.augment.backgrounds import BackgroundSource, make_background_source
from lerobot_normals.augment.keying import ChromaKeyConfig, ChromaKeyer, check_image_batch
from lerobot_normals.registry import Registry

__all__ = [
    "MASK_SOURCES",
    "MaskSource",
    "ChromaMask",
    "GivenMask",
    "register_mask_source",
    "make_mask_source",
    "AugmentResult",
    "GreenScreenAugmenter",
    "as_background_mask",
]

logger = logging.getLogger(__name__)

MASK_SOURCES: Registry[MaskSource] = Registry("mask source")
register_mask_source = MASK_SOURCES.register


def make_mask_source(name: str, **kwargs) -> MaskSource:
    return MASK_SOURCES.build(name, **kwargs)


def as_background_mask(
    mask: torch.Tensor | np.ndarray, images: torch.Tensor, *, foreground: bool = False
) -> torch.Tensor:
    """Normalise a user mask to float (B, 1, H, W) in [0, 1], 1 = background, checking its size.

    Accepts bool, integer (0/1 or 0/255) or float masks shaped (B, H, W), (B, 1, H, W) or (B, C, H, W)
    (an image-encoded mask: the first channel is used).
    """
    m = torch.as_tensor(mask)
    b, _, h, w = images.shape
    if m.ndim == 3:
        m = m.unsqueeze(1)
    if m.ndim != 4:
        raise ValueError(f"mask: expected (B, H, W) or (B, C, H, W), got {tuple(m.shape)}")
    if m.shape[0] != b or tuple(m.shape[-2:]) != (h, w):
        raise ValueError(
            f"mask shape {tuple(m.shape)} does not match images {tuple(images.shape)} (B, H, W must agree)"
        )
    m = m[:, :1]
    if m.dtype == torch.bool:
        m = m.float()
    elif not m.is_floating_point():
        m = m.float() / (255.0 if int(m.max()) > 1 else 1.0)
    m = m.to(device=images.device, dtype=torch.float32).clamp(0.0, 1.0)
    return 1.0 - m if foreground else m


class MaskSource(ABC):
    name: str = ""

    @abstractmethod
    def __call__(
        self, images: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Background alpha (B, 1, H, W) in [0, 1] and found (B,) bool for float images (B, 3, H, W)."""


@register_mask_source("chroma")
class ChromaMask(MaskSource):
    """Key the screen colour out of the RGB itself (real green-screen footage, sim green renders)."""

    def __init__(self, keyer: ChromaKeyer | None = None) -> None:
        self.keyer = keyer or ChromaKeyer()

    def __call__(
        self, images: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return self.keyer.matte(images)


@register_mask_source("given")
class GivenMask(MaskSource):
    """Use a mask supplied with the frame (segmentation, a stored mask key); ``foreground`` inverts it."""

    def __init__(self, foreground: bool = False, min_fraction: float = 0.002) -> None:
        self.foreground, self.min_fraction = bool(foreground), float(min_fraction)

    def __call__(
        self, images: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if mask is None:
            raise ValueError("mask source 'given' needs a mask for every frame (set mask_keys / pass masks=)")
        alpha = as_background_mask(mask, images, foreground=self.foreground)
        found = (alpha > 0.5).flatten(1).float().mean(1) >= self.min_fraction
        return alpha, found


@dataclass
class AugmentResult:
    images: torch.Tensor  # same shape as the input
    applied: torch.Tensor  # (B,) bool: background replaced in this sample
    alpha: torch.Tensor | None  # (N, 1, H, W) background alpha of the samples that were drawn, or None


class GreenScreenAugmenter:
    """Replace the background of RGB batches with probability ``p`` per sample.

    Batches are float (B, 3, H, W) in [0, 1] or (B, T, 3, H, W); the T frames of one sample share a
    decision and a background, so stacked observation history stays consistent.
    """

    def __init__(
        self,
        p: float = 0.5,
        *,
        mask_source: MaskSource | str = "chroma",
        backgrounds: BackgroundSource | str = "procedural",
        key_config: ChromaKeyConfig | None = None,
        spill: bool | None = None,
    ) -> None:
        if not 0.0 <= float(p) <= 1.0:
            raise ValueError(f"p must be in [0, 1], got {p!r}")
        self.p = float(p)
        self.keyer = ChromaKeyer(key_config)
        if isinstance(mask_source, str):
            mask_source = ChromaMask(self.keyer) if mask_source == "chroma" else make_mask_source(mask_source)
        self.mask_source = mask_source
        self.backgrounds = (
            make_background_source(backgrounds) if isinstance(backgrounds, str) else backgrounds
        )
        # Spill clamping is part of keying; with a given mask it is still useful on green-screen renders.
        self.spill = self.keyer.config.spill if spill is None else bool(spill)
        self.frames_seen = 0
        self.frames_augmented = 0
        self.frames_without_key = 0
        self._warned = False

    def __call__(
        self,
        images: torch.Tensor,
        masks: torch.Tensor | np.ndarray | None = None,
        *,
        generator: torch.Generator | None = None,
    ) -> AugmentResult:
        if not isinstance(images, torch.Tensor):
            raise TypeError(f"images: expected a torch.Tensor, got {type(images).__name__}")
        if images.ndim == 5:  # (B, T, 3, H, W): fold time into the batch after drawing per-sample choices
            b, t = images.shape[:2]
            flat_masks = None if masks is None else torch.as_tensor(masks).flatten(0, 1)
            res = self._run(images.flatten(0, 1), flat_masks, generator, group=t)
            return AugmentResult(res.images.view_as(images), res.applied.view(b, t)[:, 0], res.alpha)
        return self._run(images, masks, generator, group=1)

    def _run(
        self,
        images: torch.Tensor,
        masks: torch.Tensor | np.ndarray | None,
        generator: torch.Generator | None,
        group: int,
    ) -> AugmentResult:
        check_image_batch(images)
        n = images.shape[0]
        n_groups = n // group
        self.frames_seen += n
        draw = torch.rand(n_groups, generator=generator) < self.p
        applied = draw.repeat_interleave(group).to(images.device)
        if not bool(draw.any()):
            return AugmentResult(images, applied, None)
        idx = torch.nonzero(applied).flatten()
        sub = images[idx].float()
        sub_masks = None if masks is None else torch.as_tensor(masks)
        if sub_masks is not None:
            if sub_masks.shape[0] != n:
                raise ValueError(f"masks: batch size {sub_masks.shape[0]} does not match images ({n})")
            sub_masks = sub_masks[idx.cpu()]
        alpha, found = self.mask_source(sub, sub_masks)
        if group > 1:  # a sample counts as keyed only if all its frames are
            found = found.view(-1, group).all(1).repeat_interleave(group)
        missing = int((~found).sum())
        if missing:
            self.frames_without_key += missing
            if not self._warned:
                logger.warning(
                    "green-screen augmentation: %d frame(s) had no key colour / empty mask and were left "
                    "unchanged (counted in frames_without_key; this warning is shown once)",
                    missing,
                )
                self._warned = True
        bg = self.backgrounds.sample(len(idx) // group, images.shape[-2], images.shape[-1], generator)
        bg = bg.repeat_interleave(group, 0).to(device=images.device, dtype=torch.float32)
        fg = self.keyer.despill(sub, alpha) if self.spill else sub
        out = fg * (1.0 - alpha) + bg * alpha
        out = torch.where(found.view(-1, 1, 1, 1), out, sub)
        result = images.clone()
        result[idx] = out.to(images.dtype)
        applied = applied.clone()
        applied[idx] = found
        self.frames_augmented += int(found.sum())
        return AugmentResult(result, applied, alpha)

    def apply_np(
        self, frame: np.ndarray, mask: np.ndarray | None = None, *, generator: torch.Generator | None = None
    ) -> np.ndarray:
        """Convenience for one uint8 (H, W, 3) frame; returns uint8 (H, W, 3)."""
        from lerobot_normals.augment.keying import check_frame_np

        check_frame_np(frame)
        x = torch.from_numpy(np.ascontiguousarray(frame)).permute(2, 0, 1)[None].float() / 255.0
        m = None if mask is None else torch.as_tensor(mask)[None]
        out = self(x, m, generator=generator).images[0]
        return (out.permute(1, 2, 0) * 255.0).round().clamp(0, 255).to(torch.uint8).numpy()

    def stats(self) -> dict[str, int]:
        return {
            "frames_seen": self.frames_seen,
            "frames_augmented": self.frames_augmented,
            "frames_without_key": self.frames_without_key,
        }
