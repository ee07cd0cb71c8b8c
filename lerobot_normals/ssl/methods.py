"""Self-supervised pretraining methods for the ``visuo_normal`` encoders, behind a registry.

One small class per method; :func:`make_ssl_method` is the entry point. A method owns the ResNet-18
it pretrains (built exactly as the policy builds it, so the exported weights load with
``--policy.encoder_init=path``), computes its loss from a batch of raw frames (it draws its own
views), and updates any slow-moving state after each optimizer step.

Registered: ``byol`` (Grill et al., 2020), which learns from two augmented views of one frame, and
``dynamo`` (Cui et al., 2024), which learns from windows of consecutive frames without augmentation:
the paper's RGB method.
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
from lerobot_normals.ssl.views import RGBGreenScreen, ViewAugmentation, modality_channels

__all__ = [
    "SSL_METHODS",
    "SSLMethod",
    "BYOL",
    "DynaMo",
    "register_ssl_method",
    "make_ssl_method",
    "check_method_options",
    "method_recipe",
    "target_ema",
    "off_diagonal_covariance_mean",
]

SSL_METHODS: Registry[SSLMethod] = Registry("SSL method")
register_ssl_method = SSL_METHODS.register

#: width of the pooled ResNet-18 feature
FEATURE_DIM = 512


def make_ssl_method(name: str, modality: str, **options: Any) -> SSLMethod:
    """Build the registered method ``name`` for ``modality`` (``rgb`` | ``normal`` | ``early``)."""
    return SSL_METHODS.build(name, modality, **options)


def method_recipe(name: str) -> int:
    """The current :attr:`SSLMethod.recipe` of the registered method ``name``."""
    return SSL_METHODS.get_class(name).recipe


def check_method_options(name: str, modality: str, options: dict[str, Any]) -> SSLMethod:
    """Build the method once, so that bad options fail now, before any data is read; a ValueError names them."""
    try:
        return make_ssl_method(name, modality, **options)
    except TypeError as err:
        raise ValueError(f"method_options {options}: not options of {name!r} ({err})") from err


class SSLMethod(nn.Module, ABC):
    """A pretraining objective around one ResNet-18 trunk (``self.encoder``)."""

    name: ClassVar[str] = ""
    #: version of what the method computes (its loss, its views): bumped by a change that makes its
    #: encoders a different recipe. Pretraining settings, encoder metadata and the study's encoder cache
    #: record it, so an encoder of an older recipe is never resumed or reused as this one.
    recipe: ClassVar[int] = 1
    encoder: nn.Module
    #: consecutive frames per sample: 1 = single frames (B, C, H, W), else windows (B, window, C, H, W)
    window: int = 1
    #: gradient-norm clip the method was designed with (None: no clipping)
    grad_clip_norm: float | None = None

    def __init__(self, modality: str, input_normalization: str = "none") -> None:
        super().__init__()
        from lerobot_normals.policies.visuo_normal.encoders import InputNormalization

        self.modality = modality
        self.in_channels = sum(modality_channels(modality))
        # the policy's --policy.input_normalization, inside the method as inside the policy's encoders:
        # views are drawn from raw frames, then normalised for the trunks (the paper's Normalize comes last)
        self.input_norm = InputNormalization(modality, input_normalization)

    @property
    def input_normalization(self) -> str:
        return self.input_norm.mode

    def embed(self, x: Tensor, encoder: nn.Module | None = None) -> Tensor:
        """``encoder`` (default: the trunk) on (N, C, H, W) frames in the encoder's input space, normalised."""
        return (self.encoder if encoder is None else encoder)(self.input_norm(x))

    @abstractmethod
    def loss(self, frames: Tensor) -> Tensor:
        """Scalar loss of a batch of frames (B, C, H, W), or windows (B, window, C, H, W), in the encoder's
        input space."""

    def after_step(self, step: int, total_steps: int) -> None:
        """Called after optimizer step ``step`` (1-based) of ``total_steps``."""

    def trainable_parameters(self) -> Iterator[nn.Parameter]:
        return (p for p in self.parameters() if p.requires_grad)

    def encoder_state_dict(self) -> dict[str, Tensor]:
        """The trunk's weights, keyed like torchvision's resnet18 (what the policy loads)."""
        return {k: v.detach().cpu().contiguous() for k, v in self.encoder.state_dict().items()}


def _mlp(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(in_dim, hidden_dim),
        nn.BatchNorm1d(hidden_dim),
        nn.ReLU(inplace=True),
        nn.Linear(hidden_dim, out_dim),
    )


def target_ema(step: int, total_steps: int, base: float) -> float:
    """BYOL's target decay: ``1 - (1 - base) * (cos(pi * step / total) + 1) / 2``, from ``base`` up to 1."""
    frac = min(max(step / max(total_steps, 1), 0.0), 1.0)
    return 1.0 - (1.0 - base) * (math.cos(math.pi * frac) + 1.0) / 2.0


@register_ssl_method("byol")
class BYOL(SSLMethod):
    """BYOL: an online encoder + projector + predictor regresses a slow (EMA) target's projection of
    another view of the same frame; no negatives.

    Views come from :class:`~lerobot_normals.ssl.views.ViewAugmentation`: spatial only for normals
    (flip, random resized crop) plus the paper's 3x3 Gaussian blur (sigma in [1, 2], p 0.2), spatial plus
    colour for RGB. ``augmentation`` holds its options (e.g. ``{"crop_scale": [0.5, 1]}``,
    ``{"normal_blur_p": 0}``); ``greenscreen_p`` keys out a green background and gives each view its own.
    """

    #: 1: normal views without blur; 2: with the paper's blur of normal maps
    recipe = 2

    def __init__(
        self,
        modality: str = "normal",
        *,
        projection_dim: int = 256,
        hidden_dim: int = 4096,
        ema_base: float = 0.99,
        greenscreen_p: float = 0.0,
        augmentation: dict[str, Any] | None = None,
        input_normalization: str = "none",
    ) -> None:
        super().__init__(modality, input_normalization)
        if not 0.0 <= ema_base < 1.0:
            raise ValueError(f"ema_base: expected a decay in [0, 1), got {ema_base}")
        from lerobot_normals.policies.visuo_normal.encoders import build_resnet18

        aug = dict(augmentation or {})
        if greenscreen_p:
            aug["greenscreen_p"] = greenscreen_p
        for key in ("crop_scale", "crop_ratio", "blur_sigma", "normal_blur_sigma"):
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
            raise ValueError(
                f"BYOL({self.modality!r}): expected frames (B, {self.in_channels}, H, W), "
                f"got {tuple(frames.shape)}"
            )
        if frames.shape[0] < 2:
            raise ValueError("BYOL needs a batch of at least 2 frames (its MLPs use batch norm)")
        views = torch.cat([self.views(frames), self.views(frames)])
        prediction = self.predictor(self.projector(self.embed(views)))
        with torch.no_grad():
            target = self.target_projector(self.embed(views, self.target_encoder))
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


def off_diagonal_covariance_mean(x: Tensor) -> Tensor:
    """DynaMo's covariance term: the mean of the squared off-diagonal covariances of (N, D) features.

    DynaMo (``jeffacce/dynamo_ssl``, ``models/ssl/dynamo.py``) takes ``off_diag(torch.cov(x.T))`` (VICReg's
    ``off_diagonal``, which keeps the D * (D - 1) off-diagonal entries and drops the diagonal) and
    ``.square().mean()``: a sum over D * (D - 1) entries. VICReg's own term divides that sum by D, which
    is D - 1 = 511 times stronger at D = 512; this project used VICReg's form in recipe 1 of
    :class:`DynaMo`. Covariances are unbiased (N - 1), as ``torch.cov`` computes them.
    """
    n, d = x.shape
    if d < 2:
        raise ValueError(
            f"x: the covariance term needs features of >= 2 dimensions, got shape {tuple(x.shape)}"
        )
    x = x - x.mean(dim=0)
    cov = x.T @ x / max(n - 1, 1)
    off = cov - torch.diag(torch.diagonal(cov))
    return off.pow(2).sum() / (d * (d - 1))


class _CausalTransformer(nn.Module):
    """Pre-norm transformer over a short sequence whose step t sees steps <= t; maps in_dim -> out_dim."""

    def __init__(
        self, in_dim: int, out_dim: int, dim: int, n_layers: int, n_heads: int, max_len: int
    ) -> None:
        super().__init__()
        self.inp = nn.Linear(in_dim, dim)
        self.position = nn.Parameter(torch.zeros(1, max_len, dim))
        nn.init.normal_(self.position, std=0.02)
        layer = nn.TransformerEncoderLayer(
            dim,
            n_heads,
            dim_feedforward=4 * dim,
            dropout=0.0,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.blocks = nn.TransformerEncoder(layer, n_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(dim)
        self.out = nn.Linear(dim, out_dim)

    def forward(self, x: Tensor) -> Tensor:
        t = x.shape[1]
        mask = nn.Transformer.generate_square_subsequent_mask(t, device=x.device, dtype=x.dtype)
        h = self.blocks(self.inp(x) + self.position[:, :t], mask=mask, is_causal=True)
        return self.out(self.norm(h))


@register_ssl_method("dynamo")
class DynaMo(SSLMethod):
    """DynaMo: the encoder is trained so that a forward model can predict the next frame's embedding from
    the current one and a latent action, which an inverse model infers from the embeddings (both causal
    transformers); a covariance penalty keeps the embedding from collapsing. No augmentation, no labels.

    Sizes follow DynaMo's Franka Kitchen setting: window 2, a 64-d latent action, transformers of 6
    layers, 6 heads, width 120, covariance weight 0.04 on DynaMo's own term (the *mean* of the squared
    off-diagonal covariances, :func:`off_diagonal_covariance_mean`); gradients clipped at norm 0.1.
    ``greenscreen_p`` keys out a green background and replaces it, with one background per window so
    the frames of a window still differ by the motion alone. ``input_normalization`` (both methods):
    the policy's ``--policy.input_normalization`` (``none`` | ``paper``), which the exported encoder
    records and the policy must match.
    """

    grad_clip_norm = 0.1
    #: 1: VICReg's covariance term (sum / D, 511x DynaMo's at D = 512); 2: DynaMo's own (mean)
    recipe = 2

    def __init__(
        self,
        modality: str = "rgb",
        *,
        window: int = 2,
        latent_action_dim: int = 64,
        dim: int = 120,
        n_layers: int = 6,
        n_heads: int = 6,
        covariance_weight: float = 0.04,
        greenscreen_p: float = 0.0,
        input_normalization: str = "none",
    ) -> None:
        super().__init__(modality, input_normalization)
        if window < 2:
            raise ValueError(f"window: DynaMo predicts the next frame, so it needs >= 2 frames, got {window}")
        if dim % n_heads:
            raise ValueError(f"dim={dim} must be divisible by n_heads={n_heads}")
        from lerobot_normals.policies.visuo_normal.encoders import build_resnet18

        self.window = int(window)
        self.covariance_weight = float(covariance_weight)
        self.encoder = build_resnet18(self.in_channels)
        self.inverse_dynamics = _CausalTransformer(
            FEATURE_DIM, latent_action_dim, dim, n_layers, n_heads, window
        )
        self.forward_dynamics = _CausalTransformer(
            FEATURE_DIM + latent_action_dim, FEATURE_DIM, dim, n_layers, n_heads, window - 1
        )
        self._greenscreen = RGBGreenScreen(modality, greenscreen_p) if greenscreen_p else None

    def loss(self, frames: Tensor) -> Tensor:
        if frames.ndim != 5 or frames.shape[1] != self.window or frames.shape[2] != self.in_channels:
            raise ValueError(
                f"DynaMo({self.modality!r}): expected windows (B, {self.window}, {self.in_channels}, H, W), "
                f"got {tuple(frames.shape)}"
            )
        b, t = frames.shape[:2]
        if b < 2:
            raise ValueError("DynaMo needs a batch of at least 2 windows (the encoder uses batch norm)")
        if self._greenscreen is not None:  # one decision and one background per window
            frames = self._greenscreen(frames)
        embedding = self.embed(frames.flatten(0, 1)).view(b, t, -1)
        latent_action = self.inverse_dynamics(embedding)  # step t sees frames <= t
        prediction = self.forward_dynamics(torch.cat([embedding[:, :-1], latent_action[:, 1:]], dim=-1))
        dynamics = 1.0 - F.cosine_similarity(prediction, embedding[:, 1:].detach(), dim=-1).mean()
        return dynamics + self.covariance_weight * off_diagonal_covariance_mean(embedding.flatten(0, 1))
