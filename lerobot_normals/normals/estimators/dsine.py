"""DSINE (Bae & Davison, CVPR 2024), loaded at run time through torch.hub.

Licence: DSINE's code and weights are under Imperial College's non-commercial, no-redistribution
licence. This module contains none of it: ``torch.hub.load("hugoycj/DSINE-hub", "DSINE")`` fetches
both into the user's own cache (``torch.hub.get_dir()``) on first use.

What this wrapper adds around the hub model (``predictor.model``):
  * zero-padding (centred) to multiples of 32 and cropping back, with the principal point shifted;
  * ImageNet normalisation;
  * a fresh copy of the intrinsics per call (DSINE shifts them in place);
  * CPU support (the hub entry point hard-codes CUDA: we redirect those moves while loading);
  * batching in chunks of ``batch_size``;
  * LUB -> canonical conversion.
"""

from __future__ import annotations

import logging
import math

import torch
import torch.nn.functional as F

from lerobot_normals.constants import IMAGENET_RGB_MEAN, IMAGENET_RGB_STD
from lerobot_normals.normals.conventions import to_canonical
from lerobot_normals.normals.estimators._loading import cuda_to_device, download_error, offline_errors
from lerobot_normals.normals.estimators.base import (
    NormalEstimator,
    chunks,
    finalize_output,
    register_estimator,
    resolve_device,
)

__all__ = ["DSINEEstimator", "DSINE_HUB_REPO", "DSINE_WEIGHTS_URL", "pad_to_multiple"]

logger = logging.getLogger(__name__)

DSINE_HUB_REPO = "hugoycj/DSINE-hub"
DSINE_WEIGHTS_URL = "https://huggingface.co/camenduru/DSINE/resolve/main/dsine.pt"
# DSINE's RGB input statistics: ImageNet's, declared once in lerobot_normals.constants
IMAGENET_MEAN = IMAGENET_RGB_MEAN
IMAGENET_STD = IMAGENET_RGB_STD


def pad_to_multiple(height: int, width: int, multiple: int = 32) -> tuple[int, int, int, int]:
    """(left, right, top, bottom) zero padding that centres the image in the next multiple."""
    new_h = math.ceil(height / multiple) * multiple
    new_w = math.ceil(width / multiple) * multiple
    left, top = (new_w - width) // 2, (new_h - height) // 2
    return left, new_w - width - left, top, new_h - height - top


@register_estimator("dsine")
class DSINEEstimator(NormalEstimator):
    """RGB -> normals with DSINE. Options: ``repo``, ``source`` ("github" | "local"), ``checkpoint``
    (local ``dsine.pt``; else the hub downloads it), ``device``, ``batch_size``."""

    convention = "dsine"

    def __init__(
        self,
        repo: str = DSINE_HUB_REPO,
        entrypoint: str = "DSINE",
        source: str = "github",
        checkpoint: str | None = None,
        device: str | None = None,
        batch_size: int = 8,
        force_reload: bool = False,
    ) -> None:
        if source not in ("github", "local"):
            raise ValueError(f"dsine: source must be 'github' or 'local', got {source!r}")
        self.repo, self.entrypoint, self.source = repo, entrypoint, source
        self.checkpoint = checkpoint
        self.device = resolve_device(device)
        self.batch_size = int(batch_size)
        self.force_reload = bool(force_reload)
        self._model: torch.nn.Module | None = None

    # Lazily built, never pickled: workers and processor steps rebuild it on first use.
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_model"] = None
        return state

    @property
    def model(self) -> torch.nn.Module:
        if self._model is None:
            self._model = self._load()
        return self._model

    def load(self) -> DSINEEstimator:
        """Fetch (torch.hub) and build the model now; offline without a cache: ``WeightsDownloadError``."""
        _ = self.model
        return self

    def _load(self) -> torch.nn.Module:
        kwargs: dict = {}
        if self.checkpoint is not None:
            kwargs["local_file_path"] = str(self.checkpoint)
        try:
            with cuda_to_device(self.device):
                loaded = torch.hub.load(
                    self.repo,
                    self.entrypoint,
                    source=self.source,
                    trust_repo=True,
                    force_reload=self.force_reload,
                    **kwargs,
                )
        except offline_errors() as err:
            raise self._offline_error(err) from err
        except RuntimeError as err:  # torch.hub's own "no internet connection and not in the cache"
            if "internet" in str(err).lower():
                raise self._offline_error(err) from err
            raise
        model = getattr(loaded, "model", loaded)
        if not isinstance(model, torch.nn.Module):
            raise RuntimeError(
                f"dsine: torch.hub entry point {self.entrypoint!r} returned {type(loaded).__name__}, "
                "expected a DSINE model or a predictor with a .model"
            )
        model = model.to(self.device).eval()
        if isinstance(getattr(model, "pixel_coords", None), torch.Tensor):
            model.pixel_coords = model.pixel_coords.to(self.device)
        return model

    def _offline_error(self, err: BaseException) -> RuntimeError:
        hub_dir = torch.hub.get_dir()
        return download_error(
            f"DSINE from torch.hub repo {self.repo!r}",
            "DSINE is fetched at run time (non-commercial licence, never bundled). While online, run once:\n"
            f"  python -c \"import torch; torch.hub.load('{DSINE_HUB_REPO}', 'DSINE', trust_repo=True)\"\n"
            f"which puts the code under {hub_dir}/ and the weights ({DSINE_WEIGHTS_URL}) under "
            f"{hub_dir}/checkpoints/dsine.pt. DSINE's encoder also downloads ImageNet EfficientNet-B5 weights "
            f"(geffnet) into {hub_dir}/checkpoints/. Or pass estimator_options checkpoint=/path/to/dsine.pt "
            "and source='local' with repo=/path/to/a/DSINE-hub checkout.",
            err,
        )

    def preprocess(
        self, rgb: torch.Tensor, intrinsics: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, tuple]:
        """Pad to multiples of 32, ImageNet-normalise, shift a *copy* of the intrinsics by the padding."""
        _, _, height, width = rgb.shape
        left, right, top, bottom = pad_to_multiple(height, width)
        x = F.pad(rgb.to(self.device, torch.float32), (left, right, top, bottom), mode="constant", value=0.0)
        mean = torch.tensor(IMAGENET_MEAN, device=self.device).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD, device=self.device).view(1, 3, 1, 1)
        x = (x - mean) / std
        K = intrinsics.to(self.device, torch.float32).clone()
        K[:, 0, 2] += left
        K[:, 1, 2] += top
        return x, K, (left, top, height, width)

    def _estimate(
        self, rgb: torch.Tensor | None, depth: torch.Tensor | None, intrinsics: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        assert rgb is not None
        out_device = rgb.device
        model = self.model
        results = []
        with torch.inference_mode():
            for sl in chunks(rgb.shape[0], self.batch_size):
                x, K, (left, top, height, width) = self.preprocess(rgb[sl], intrinsics[sl])
                pred = model(x, intrins=K.clone())
                if isinstance(pred, (list, tuple)):
                    pred = pred[-1]
                pred = pred[:, :3, top : top + height, left : left + width]
                results.append(to_canonical(pred.float(), self.convention).to(out_device))
        return finalize_output(torch.cat(results))
