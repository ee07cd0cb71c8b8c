"""Self-supervised pretraining methods for the ``visuo_normal`` encoders, behind a registry.

One small class per method; :func:`make_ssl_method` is the entry point. A method owns the ResNet-18
it pretrains (built exactly as the policy builds it, so the exported weights load with
``--policy.encoder_init=path``), computes its loss from a batch of raw frames (it draws its own
views), and updates any slow-moving state after each optimizer step.

Registered: ``byol`` (Grill et al., 2020). DynaMo (Cui et al., 2024), which learns from frame
sequences instead of augmented views, is the RGB method of the paper and not here yet.
"""

from __future__ import annotations

import copy
import math
from abc import ABC, abstractmethod
from collections.abc import Iterator
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lerobot_normals.registry import Registry
from lerobot_normals.ssl.views import ViewAugmentation, modality_channels

__all__ = ["SSL_METHODS", "SSLMethod", "BYOL", "register_ssl_method", "make_ssl_method", "target_ema"]

SSL_METHODS: Registry[SSLMethod] = Registry("SSL method")
register_ssl_method = SSL_METHODS.register

#: width of the pooled ResNet-18 feature
FEATURE_DIM = 512


def make_ssl_method(name: str, modality: str, **options: Any) -> SSLMethod:
    """Build the registered method ``name`` for ``modality`` (``rgb`` | ``normal`` | ``early``)."""
    return SSL_METHODS.build(name, modality, **options)


class SSLMethod(nn.Module, ABC):
    """A pretraining objective around one ResNet-18 trunk (``self.encoder``)."""

    name: ClassVar[str] = ""
    encoder: nn.Module

    def __init__(self, modality: str) -> None:
        super().__init__()
        self.modality = modality
        self.in_channels = sum(modality_channels(modality))

    @abstractmethod
    def loss(self, frames: Tensor) -> Tensor:
        """Scalar loss of a batch of frames (B, C, H, W) in the encoder's input space."""

    def after_step(self, step: int, total_steps: int) -> None:
        """Called after optimizer step ``step`` (1-based) of ``total_steps``."""

    def trainable_parameters(self) -> Iterator[nn.Parameter]:
        return (p for p in self.parameters() if p.requires_grad)

    def encoder_state_dict(self) -> dict[str, Tensor]:
        """The trunk's weights, keyed like torchvision's resnet18 (what the policy loads)."""
        return {k: v.detach().cpu().contiguous() for k, v in self.encoder.state_dict().items()}


def _mlp(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.BatchNorm1d(hidden_dim), nn.ReLU(inplace=True),
                         nn.Linear(hidden_dim, out_dim))


def target_ema(step: int, total_steps: int, base: float) -> float:
    """BYOL's target decay: ``1 - (1 - base) * (cos(pi * step / total) + 1) / 2``, from ``base`` up to 1."""
    frac = min(max(step / max(total_steps, 1), 0.0), 1.0)
    return 1.0 - (1.0 - base) * (math.cos(math.pi * frac) + 1.0) / 2.0


@register_ssl_method("byol")
class BYOL(SSLMethod):
    """BYOL: an online encoder + projector + predictor regresses a slow (EMA) target's projection of
    another view of the same frame; no negatives.

    Views come from :class:`~lerobot_normals.ssl.views.ViewAugmentation`: spatial only for normals,
    spatial plus colour for RGB. ``augmentation`` holds its options (e.g. ``{"crop_scale": [0.5, 1]}``).
    """

    def __init__(
        self,
        modality: str = "normal",
        *,
        projection_dim: int = 256,
        hidden_dim: int = 4096,
        ema_base: float = 0.99,
        augmentation: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(modality)
        if not 0.0 <= ema_base < 1.0:
            raise ValueError(f"ema_base: expected a decay in [0, 1), got {ema_base}")
        from lerobot_normals.policies.visuo_normal.modeling_visuo_normal import build_resnet18

        aug = dict(augmentation or {})
        for key in ("crop_scale", "crop_ratio", "blur_sigma"):
            if key in aug:
                aug[key] = tuple(aug[key])
        self.views = ViewAugmentation(modality, **aug)
        self.encoder = build_resnet18(self.in_channels)
        self.projector = _mlp(FEATURE_DIM, hidden_dim, projection_dim)
        self.predictor = _mlp(projection_dim, hidden_dim, projection_dim)
        self.target_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
        self.target_projector = copy.deepcopy(self.projector).requires_grad_(False)
        self.ema_base = float(ema_base)

    @staticmethod
    def regression_loss(prediction: Tensor, target: Tensor) -> Tensor:
        """Per-sample ``2 - 2 cos(prediction, target)`` (the normalised MSE of the paper)."""
        return 2.0 - 2.0 * F.cosine_similarity(prediction, target, dim=-1)

    def loss(self, frames: Tensor) -> Tensor:
        if frames.ndim != 4 or frames.shape[1] != self.in_channels:
            raise ValueError(f"BYOL({self.modality!r}): expected frames (B, {self.in_channels}, H, W), "
                             f"got {tuple(frames.shape)}")
        if frames.shape[0] < 2:
            raise ValueError("BYOL needs a batch of at least 2 frames (its MLPs use batch norm)")
        views = torch.cat([self.views(frames), self.views(frames)])
        prediction = self.predictor(self.projector(self.encoder(views)))
        with torch.no_grad():
            target = self.target_projector(self.target_encoder(views))
        p1, p2 = prediction.chunk(2)
        t1, t2 = target.chunk(2)
        return (self.regression_loss(p1, t2) + self.regression_loss(p2, t1)).mean()

    @torch.no_grad()
    def after_step(self, step: int, total_steps: int) -> None:
        tau = target_ema(step, total_steps, self.ema_base)
        for online, target in ((self.encoder, self.target_encoder), (self.projector, self.target_projector)):
            for p_o, p_t in zip(online.parameters(), target.parameters(), strict=True):
                p_t.mul_(tau).add_(p_o.detach(), alpha=1.0 - tau)
            for b_o, b_t in zip(online.buffers(), target.buffers(), strict=True):
                b_t.copy_(b_o)
