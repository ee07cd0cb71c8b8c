"""Green-screen augmentation inside LeRobot training: a ProcessorStep and a dataset image transform.

Two routes, because LeRobot 0.6.1 offers two hooks and each has a limit:

1. ``greenscreen_augment`` (:class:`GreenScreenAugmentStep`, the recommended route). A policy
   preprocessor step sees the whole observation dict, so it knows which key is RGB and which is
   ``observation.normal*`` or depth (never touched), and it can read a mask key stored in the
   dataset. It runs on the collated batch in the training process. Preprocessors are saved with
   the checkpoint and reused by ``lerobot-eval``/rollout, so the step acts only on *training*
   batches: gradients enabled and an ``action`` in the transition (inference observations carry
   none; evaluation runs under ``torch.no_grad``/``inference_mode``). Place it after any
   normal-estimation step (normals then come from the original RGB) and before the normalizer.
   A policy factory adds it (e.g. visuo_normal's processor); built-in policies cannot take extra
   steps from the command line.

2. ``GreenScreen`` (:class:`GreenScreenTransform`) for ``--dataset.image_transforms``. It works
   with any policy and runs in the DataLoader workers, but LeRobot gives a transform only the
   image tensor and applies it to *every* non-depth visual key. It can only key by colour, and it
   would also be applied to normals stored as image/video features, so use it only when the
   dataset holds no normal images (normals estimated on the fly by the preprocessor, or from
   depth). LeRobot has no public registry for transform types (``make_transform_from_config``
   looks in the private ``_CUSTOM_TRANSFORMS`` dict, then ``torchvision.transforms.v2``); this
   module adds its class to that dict when imported, which the plugin auto-import does.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.processor import TransitionKey
from lerobot.processor.pipeline import ObservationProcessorStep, ProcessorStepRegistry
from torchvision.transforms.v2 import Transform

from lerobot_normals.augment.compose import GreenScreenAugmenter
from lerobot_normals.augment.keying import ChromaKeyConfig
from lerobot_normals.constants import KEY_GREEN_RGB

__all__ = ["GreenScreenAugmentStep", "GreenScreenTransform", "is_protected_key", "build_augmenter"]

logger = logging.getLogger(__name__)

_IMAGE_PREFIXES = ("observation.image", "observation.images.")


def is_protected_key(key: str) -> bool:
    """Keys the augmentation must never change: normals and depth, however they are named."""
    k = key.lower()
    return k.startswith("observation.normal") or "normal" in k.rsplit(".", 1)[-1] or "depth" in k


def build_augmenter(
    *,
    p: float,
    backgrounds: str,
    background_dir: str | None,
    mask_source: str,
    key_rgb: list[int] | tuple[int, int, int] | None,
    tol_inner: float,
    tol_outer: float,
    morph_radius: int,
    feather_sigma: float,
    spill: bool,
    spill_band: int,
    min_key_fraction: float,
    chroma: str = ChromaKeyConfig.chroma,
    rel_inner: float = ChromaKeyConfig.rel_inner,
    rel_outer: float = ChromaKeyConfig.rel_outer,
    nominal_rgb: list[int] | tuple[int, int, int] = ChromaKeyConfig.nominal_rgb,
) -> GreenScreenAugmenter:
    """One place that turns flat, JSON-friendly options into an augmenter (step, transform, CLI).

    Keyer options are :class:`ChromaKeyConfig`'s; ``key_rgb=None`` (the default everywhere) estimates
    the key per frame, ``chroma="absolute"`` with ``key_rgb=[0, 177, 64]`` is the old studio keyer."""
    from lerobot_normals.augment.backgrounds import make_background_source

    key_cfg = ChromaKeyConfig(
        key_rgb=None if key_rgb is None else tuple(key_rgb),
        chroma=chroma,
        rel_inner=rel_inner,
        rel_outer=rel_outer,
        nominal_rgb=tuple(nominal_rgb),
        tol_inner=tol_inner,
        tol_outer=tol_outer,
        morph_radius=morph_radius,
        feather_sigma=feather_sigma,
        spill=spill,
        spill_band=spill_band,
        min_key_fraction=min_key_fraction,
    )
    if backgrounds == "folder":
        if not background_dir:
            raise ValueError("backgrounds='folder' needs background_dir")
        bg = make_background_source("folder", path=background_dir)
    else:
        bg = make_background_source(backgrounds)
    return GreenScreenAugmenter(p, mask_source=mask_source, backgrounds=bg, key_config=key_cfg)


@ProcessorStepRegistry.register("greenscreen_augment")
@dataclass
class GreenScreenAugmentStep(ObservationProcessorStep):
    """Replace the background of RGB camera keys with probability ``p`` on training batches.

    ``camera_keys``: full keys or camera names (``wrist`` -> ``observation.images.wrist``); empty =
    every 3-channel ``observation.image(s)*`` key that is not a normal/depth/mask key.
    ``mask_source``: ``chroma`` keys the RGB; ``given`` reads ``mask_keys[camera_key]`` from the batch
    (1 = background, or set ``mask_is_foreground``).
    Keying (``chroma``): the defaults estimate the key per frame in luminance-normalised chroma
    (``rel_inner``/``rel_outer``), for real, unevenly lit screens; ``key_rgb=[0, 177, 64]`` with
    ``chroma="absolute"`` (``tol_inner``/``tol_outer``) is the studio keyer (see ``augment/keying.py``).
    """

    camera_keys: list[str] = field(default_factory=list)
    p: float = 0.5
    backgrounds: str = "procedural"
    background_dir: str | None = None
    mask_source: str = "chroma"
    mask_keys: dict[str, str] = field(default_factory=dict)
    mask_is_foreground: bool = False
    key_rgb: list[int] | None = None  # None: estimated per frame; [r, g, b]: a fixed key
    chroma: str = ChromaKeyConfig.chroma
    rel_inner: float = ChromaKeyConfig.rel_inner
    rel_outer: float = ChromaKeyConfig.rel_outer
    nominal_rgb: list[int] = field(default_factory=lambda: list(KEY_GREEN_RGB))
    tol_inner: float = 30.0
    tol_outer: float = 48.0
    morph_radius: int = 1
    feather_sigma: float = 0.7
    spill: bool = True
    spill_band: int = 2
    min_key_fraction: float = 0.002
    seed: int | None = None
    enabled: bool = True
    training_only: bool = True

    def __post_init__(self) -> None:
        self.camera_keys = [
            k if k.startswith("observation.") else f"observation.images.{k}" for k in self.camera_keys
        ]
        bad = [k for k in self.camera_keys if is_protected_key(k)]
        if bad:
            raise ValueError(
                f"greenscreen_augment: {bad} are normal/depth keys; only RGB cameras can be augmented"
            )
        self.mask_keys = {
            (k if k.startswith("observation.") else f"observation.images.{k}"): v
            for k, v in self.mask_keys.items()
        }
        if self.mask_source == "given" and self.camera_keys:
            missing = [k for k in self.camera_keys if k not in self.mask_keys]
            if missing:
                raise ValueError(f"greenscreen_augment: mask_source='given' needs mask_keys for {missing}")
        self._augmenter = build_augmenter(
            p=self.p,
            backgrounds=self.backgrounds,
            background_dir=self.background_dir,
            mask_source=self.mask_source,
            key_rgb=self.key_rgb,
            tol_inner=self.tol_inner,
            tol_outer=self.tol_outer,
            morph_radius=self.morph_radius,
            feather_sigma=self.feather_sigma,
            spill=self.spill,
            spill_band=self.spill_band,
            min_key_fraction=self.min_key_fraction,
            chroma=self.chroma,
            rel_inner=self.rel_inner,
            rel_outer=self.rel_outer,
            nominal_rgb=self.nominal_rgb,
        )
        if self.mask_source == "given":
            self._augmenter.mask_source.foreground = self.mask_is_foreground
        self._generator = None if self.seed is None else torch.Generator().manual_seed(int(self.seed))

    # -------------------------------------------------------------------------------- behaviour
    def is_training_batch(self) -> bool:
        if not self.training_only:
            return True
        return torch.is_grad_enabled() and self.transition.get(TransitionKey.ACTION) is not None

    def _targets(self, observation: dict[str, Any]) -> list[str]:
        if self.camera_keys:
            missing = [k for k in self.camera_keys if k not in observation]
            if missing:
                raise KeyError(
                    f"greenscreen_augment: camera keys {missing} not in the batch; it has {sorted(observation)}"
                )
            return self.camera_keys
        mask_values = set(self.mask_keys.values())
        keys = []
        for k, v in observation.items():
            if not k.startswith(_IMAGE_PREFIXES) or is_protected_key(k) or k in mask_values or "mask" in k:
                continue
            if isinstance(v, torch.Tensor) and v.ndim >= 3 and v.shape[-3] == 3:
                keys.append(k)
        if self.mask_source == "given":
            keys = [k for k in keys if k in self.mask_keys]
        return keys

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        if not self.enabled or self.p <= 0.0 or not self.is_training_batch():
            return observation
        for key in self._targets(observation):
            images = observation[key]
            squeeze = images.ndim == 3  # an unbatched (3, H, W) frame
            x = images.unsqueeze(0) if squeeze else images
            masks = None
            if self.mask_source == "given":
                if self.mask_keys[key] not in observation:
                    raise KeyError(
                        f"greenscreen_augment: mask key {self.mask_keys[key]!r} for {key!r} not in the batch"
                    )
                masks = observation[self.mask_keys[key]]
                masks = masks.unsqueeze(0) if squeeze else masks
            with torch.no_grad():
                out = self._augmenter(x, masks, generator=self._generator).images
            observation[key] = out[0] if squeeze else out
        return observation

    def stats(self) -> dict[str, int]:
        """Counters: frames seen, augmented, and left unchanged because no key colour was found."""
        return self._augmenter.stats()

    # ------------------------------------------------------------------------- LeRobot plumbing
    def get_config(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if not k.startswith("_")}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features  # same keys, same shapes


class GreenScreenTransform(Transform):
    """``--dataset.image_transforms`` type ``GreenScreen``: colour keying only (see module docstring).

    Takes (3, H, W) or (T, 3, H, W), uint8 or float in [0, 1], and returns the same dtype and shape.
    Randomness: the process-global torch RNG (LeRobot seeds it, and DataLoader workers differ), or a
    private generator from ``seed`` offset by the worker id, so workers do not repeat each other.
    """

    def __init__(
        self,
        p: float = 0.5,
        backgrounds: str = "procedural",
        background_dir: str | None = None,
        key_rgb: list[int] | None = None,
        chroma: str = ChromaKeyConfig.chroma,
        rel_inner: float = ChromaKeyConfig.rel_inner,
        rel_outer: float = ChromaKeyConfig.rel_outer,
        nominal_rgb: list[int] | tuple[int, int, int] = KEY_GREEN_RGB,
        tol_inner: float = 30.0,
        tol_outer: float = 48.0,
        morph_radius: int = 1,
        feather_sigma: float = 0.7,
        spill: bool = True,
        spill_band: int = 2,
        min_key_fraction: float = 0.002,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        self.seed = seed
        self.augmenter = build_augmenter(
            p=p,
            backgrounds=backgrounds,
            background_dir=background_dir,
            mask_source="chroma",
            key_rgb=key_rgb,
            tol_inner=tol_inner,
            tol_outer=tol_outer,
            morph_radius=morph_radius,
            feather_sigma=feather_sigma,
            spill=spill,
            spill_band=spill_band,
            min_key_fraction=min_key_fraction,
            chroma=chroma,
            rel_inner=rel_inner,
            rel_outer=rel_outer,
            nominal_rgb=nominal_rgb,
        )
        self._generator: torch.Generator | None = None
        self._generator_worker: int | None = None

    def _gen(self) -> torch.Generator | None:
        if self.seed is None:
            return None
        info = torch.utils.data.get_worker_info()
        worker = 0 if info is None else info.id
        if self._generator is None or self._generator_worker != worker:
            self._generator = torch.Generator().manual_seed(int(self.seed) + 1_000_003 * worker)
            self._generator_worker = worker
        return self._generator

    def forward(self, *inputs: Any) -> Any:
        if len(inputs) != 1 or not isinstance(inputs[0], torch.Tensor):
            raise TypeError("GreenScreen transform takes one image tensor (3, H, W) or (T, 3, H, W)")
        img = inputs[0]
        if img.ndim not in (3, 4) or img.shape[-3] != 3:
            return img  # not an RGB image (e.g. a 1-channel mask): documented no-op
        as_uint8 = img.dtype == torch.uint8
        x = img.float() / 255.0 if as_uint8 else img
        x = x.unsqueeze(0)  # (1, 3, H, W) or (1, T, 3, H, W): one decision per item
        out = self.augmenter(x, generator=self._gen()).images[0]
        return (out * 255.0).round_().clamp_(0, 255).to(torch.uint8) if as_uint8 else out.to(img.dtype)


def _register_image_transform() -> None:
    try:
        from lerobot.transforms import transforms as lerobot_transforms
    except ImportError:  # pragma: no cover - older LeRobot layout
        return
    registry = getattr(lerobot_transforms, "_CUSTOM_TRANSFORMS", None)
    if isinstance(registry, dict):
        registry.setdefault("GreenScreen", GreenScreenTransform)
    else:  # pragma: no cover
        logger.warning(
            "lerobot.transforms has no _CUSTOM_TRANSFORMS dict; the GreenScreen image transform is unavailable"
        )


_register_image_transform()
