"""Marigold normals (Ke et al.), through ``diffusers.MarigoldNormalsPipeline``.

Permissively licensed (code Apache-2.0; check each checkpoint's card for its weight licence).
Needs the optional extra ``marigold`` (diffusers + transformers). Marigold predicts in the OpenGL
camera convention (x right, y up, z towards the viewer); we convert to canonical on output. Weights
come from the Hugging Face Hub into the user's HF cache on first use.
"""

from __future__ import annotations

import torch

from lerobot_normals.normals.conventions import to_canonical
from lerobot_normals.normals.estimators._loading import download_error, offline_errors
from lerobot_normals.normals.estimators.base import (
    NormalEstimator,
    chunks,
    finalize_output,
    register_estimator,
    resolve_device,
)

__all__ = ["MarigoldEstimator", "MARIGOLD_DEFAULT_MODEL"]

MARIGOLD_DEFAULT_MODEL = "prs-eth/marigold-normals-v1-1"


@register_estimator("marigold")
class MarigoldEstimator(NormalEstimator):
    """RGB -> normals with a Marigold pipeline. Options: ``model_id`` (hub id or local directory),
    ``num_inference_steps``, ``ensemble_size``, ``processing_resolution`` (0 = native), ``seed``
    (deterministic noise), ``device``, ``dtype`` ("float32" | "float16"), ``batch_size``."""

    convention = "marigold"

    def __init__(
        self,
        model_id: str = MARIGOLD_DEFAULT_MODEL,
        num_inference_steps: int | None = None,
        ensemble_size: int = 1,
        processing_resolution: int | None = None,
        seed: int | None = 0,
        device: str | None = None,
        dtype: str = "float32",
        batch_size: int = 4,
        variant: str | None = None,
    ) -> None:
        if dtype not in ("float32", "float16", "bfloat16"):
            raise ValueError(f"marigold: dtype must be float32, float16 or bfloat16, got {dtype!r}")
        self.model_id = str(model_id)
        self.num_inference_steps = num_inference_steps
        self.ensemble_size = int(ensemble_size)
        self.processing_resolution = processing_resolution
        self.seed = seed
        self.device = resolve_device(device)
        self.dtype = getattr(torch, dtype)
        self.batch_size = int(batch_size)
        self.variant = variant
        self._pipe = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_pipe"] = None
        return state

    @property
    def pipeline(self):  # type: ignore[no-untyped-def]
        if self._pipe is None:
            self._pipe = self._load()
        return self._pipe

    def load(self) -> MarigoldEstimator:
        """Fetch and build the pipeline now; offline without a cache: ``WeightsDownloadError``."""
        _ = self.pipeline
        return self

    def _load(self):  # type: ignore[no-untyped-def]
        try:
            from diffusers import MarigoldNormalsPipeline
        except ImportError as err:
            raise ImportError(
                "the 'marigold' estimator needs diffusers and transformers: pip install 'lerobot_policy_normals[marigold]'"
            ) from err
        try:
            pipe = MarigoldNormalsPipeline.from_pretrained(
                self.model_id, torch_dtype=self.dtype, variant=self.variant
            )
        except offline_errors() as err:
            raise self._offline_error(err) from err
        except OSError as err:  # diffusers turns a hub cache miss into OSError
            if "offline" in str(err).lower() or "connect" in str(err).lower() or "cache" in str(err).lower():
                raise self._offline_error(err) from err
            raise
        pipe = pipe.to(self.device)
        pipe.set_progress_bar_config(disable=True)
        return pipe

    def _offline_error(self, err: BaseException) -> RuntimeError:
        from huggingface_hub.constants import HF_HUB_CACHE

        return download_error(
            f"Marigold pipeline {self.model_id!r}",
            "While online, run once:\n"
            f"  huggingface-cli download {self.model_id}\n"
            f"which stores it in the Hugging Face cache ({HF_HUB_CACHE}); or pass estimator_options "
            "model_id=/path/to/a/local/pipeline/directory.",
            err,
        )

    def raw_predict(self, rgb: torch.Tensor) -> torch.Tensor:
        """The pipeline's own prediction (Marigold/OpenGL convention), (B, 3, H, W) float32."""
        pipe = self.pipeline
        generator = None
        if self.seed is not None:
            generator = torch.Generator(device=self.device).manual_seed(int(self.seed))
        kwargs: dict = {
            "num_inference_steps": self.num_inference_steps,
            "ensemble_size": self.ensemble_size,
            "match_input_resolution": True,
            "output_type": "pt",
            "batch_size": self.batch_size,
            "generator": generator,
        }
        if self.processing_resolution is not None:
            kwargs["processing_resolution"] = int(self.processing_resolution)
        with torch.inference_mode():
            out = pipe(rgb.to(self.device, self.dtype).clamp(0.0, 1.0), **kwargs)
        return out.prediction.float()

    def _estimate(
        self, rgb: torch.Tensor | None, depth: torch.Tensor | None, intrinsics: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        assert rgb is not None
        outs = [
            to_canonical(self.raw_predict(rgb[sl]), self.convention).to(rgb.device)
            for sl in chunks(rgb.shape[0], max(self.batch_size, 1) * 4)
        ]
        return finalize_output(torch.cat(outs))
