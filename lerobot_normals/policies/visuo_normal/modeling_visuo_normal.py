"""The visuo-normal policy: ResNet-18 encoders over RGB and/or surface normals + a BAKU-style head.

Encoders (:mod:`.encoders`; torchvision ResNet-18, global average pooled to 512-d):
- ``rgb`` / ``normal``: one encoder on one modality;
- ``early``: one encoder whose first conv takes RGB and normals stacked into 6 channels;
- ``late``: one encoder per modality; the two features are joined by a 2-layer MLP.

Head: per observation step the tokens [visual, state?, action] go through a causal transformer; the last
action token is decoded by an MLP into a chunk of ``chunk_size`` actions, trained with masked MSE.

Frozen encoders make the same computation every epoch, so their features are cached by dataset frame
``index`` during training (:class:`.feature_cache.FrozenFeatureCache`).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from contextlib import contextmanager
from typing import Any

import torch
from lerobot.configs import NormalizationMode
from lerobot.policies.act.modeling_act import ACTTemporalEnsembler
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor, nn

from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
from lerobot_normals.policies.visuo_normal.encoders import FEATURE_DIM, VisuoNormalEncoder, random_shift
from lerobot_normals.policies.visuo_normal.feature_cache import (
    FrozenFeatureCache,
    dataset_fingerprint,
    input_signature,
)

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------------
# Policy
# ---------------------------------------------------------------------------------------------------

_SKIP_ENCODER_WEIGHTS = False


def _rows(frames: Tensor | None, b: int, t: int, rows: Tensor) -> Tensor | None:
    """Frames of the samples ``rows`` from a flattened (B*T, C, H, W) tensor, still flattened."""
    if frames is None:
        return None
    return frames.reshape(b, t, *frames.shape[1:])[rows].reshape(-1, *frames.shape[1:])


@contextmanager
def _skip_encoder_weights():
    """While loading a saved policy the encoder weights come from the checkpoint: skip ImageNet/path loads."""
    global _SKIP_ENCODER_WEIGHTS
    previous, _SKIP_ENCODER_WEIGHTS = _SKIP_ENCODER_WEIGHTS, True
    try:
        yield
    finally:
        _SKIP_ENCODER_WEIGHTS = previous


class VisuoNormalPolicy(PreTrainedPolicy):
    """ResNet-18 RGB / normal encoders (rgb | normal | early | late) + a transformer action-chunking head.

    Expects the batch produced by :func:`make_visuo_normal_pre_post_processors`: RGB float in [0, 1]
    (or normalised), normals decoded to unit vectors in [-1, 1] with invalid pixels 0.
    """

    config_class = VisuoNormalConfig
    name = "visuo_normal"

    def __init__(self, config: VisuoNormalConfig, dataset_stats: dict | None = None, **kwargs: Any):
        super().__init__(config)
        config.validate_features()
        self.config = config
        if config.uses_normals and config.normal_key not in config.input_features:
            # Derived key produced live by the normal-estimation processor step, at the resolution of the
            # key its estimator reads (RGB for RGB estimators, depth for "depth"; validated above).
            from lerobot.configs import FeatureType, PolicyFeature

            shape = tuple(config.input_features[config.normal_source_key].shape[-2:])
            config.input_features[config.normal_key] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(3, *shape)
            )

        self.rgb_key = config.rgb_key if config.uses_rgb else None
        self.normal_key = config.normal_key if config.uses_normals else None
        self.encoder = VisuoNormalEncoder(config, load_weights=not _SKIP_ENCODER_WEIGHTS)
        if config.freeze_encoder:
            for trunk in self.encoder.trunks():
                trunk.requires_grad_(False)
                trunk.eval()

        d = config.dim_model
        has_images = self.encoder.has_images
        self.obs_proj = (
            nn.Sequential(nn.LayerNorm(FEATURE_DIM), nn.Linear(FEATURE_DIM, d)) if has_images else None
        )
        self.state_proj = nn.Linear(config.robot_state_feature.shape[0], d) if config.has_state else None
        self.tokens_per_step = 1 + int(has_images) + int(config.has_state)
        self.action_token = nn.Parameter(torch.zeros(1, 1, d))
        self.pos_embed = nn.Parameter(torch.zeros(1, config.n_obs_steps * self.tokens_per_step, d))
        nn.init.normal_(self.action_token, std=0.02)
        nn.init.normal_(self.pos_embed, std=0.02)
        layer = nn.TransformerEncoderLayer(
            d,
            config.n_heads,
            config.dim_feedforward,
            config.dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.transformer = nn.TransformerEncoder(
            layer, config.n_layers, norm=nn.LayerNorm(d), enable_nested_tensor=False
        )
        n = config.n_obs_steps * self.tokens_per_step
        self.register_buffer(
            "causal_mask", torch.triu(torch.full((n, n), float("-inf")), diagonal=1), persistent=False
        )
        self.action_dim = config.action_feature.shape[0]
        h = config.action_head_hidden_dim
        self.action_head = nn.Sequential(
            nn.Linear(d, h),
            nn.GELU(),
            nn.Linear(h, h),
            nn.GELU(),
            nn.Linear(h, config.chunk_size * self.action_dim),
        )

        if (
            config.encoder_init == "imagenet"
            and config.input_normalization == "none"
            and config.normalization_mapping.get("VISUAL") is NormalizationMode.IDENTITY
        ):
            logger.warning(
                "visuo_normal: ImageNet encoders expect ImageNet-normalised RGB; set "
                "--policy.input_normalization=paper (ImageNet statistics inside the encoder), or "
                "normalization_mapping VISUAL=MEAN_STD with --dataset.use_imagenet_stats=true"
            )
        # feature maps (spatial pooling) are 8-32x larger than pooled vectors: kept in float16
        store = torch.float32 if config.pooling == "avg" else torch.float16
        self.feature_cache = FrozenFeatureCache(config.feature_cache_verify_every, store_dtype=store)
        self._data_fingerprint = dataset_fingerprint(kwargs.get("dataset_meta"))
        self.reset()

    # ---- PreTrainedPolicy API ------------------------------------------------------------------------

    @classmethod
    def from_pretrained(cls, *args: Any, **kwargs: Any) -> VisuoNormalPolicy:
        """Load a saved policy; its encoder weights come from the checkpoint (no ImageNet/path download)."""
        with _skip_encoder_weights():
            return super().from_pretrained(*args, **kwargs)

    def train(self, mode: bool = True) -> VisuoNormalPolicy:
        """Frozen encoders stay in eval mode (BatchNorm statistics frozen) whatever the policy mode."""
        super().train(mode)
        if self.config.freeze_encoder:
            for trunk in self.encoder.trunks():
                trunk.eval()
        return self

    def get_optim_params(self) -> list[dict[str, Any]]:
        trunk_ids = {id(p) for t in self.encoder.trunks() for p in t.parameters()}
        head = [p for p in self.parameters() if p.requires_grad and id(p) not in trunk_ids]
        groups: list[dict[str, Any]] = [{"params": head}]
        if not self.config.freeze_encoder:
            enc = [p for t in self.encoder.trunks() for p in t.parameters() if p.requires_grad]
            groups.append({"params": enc, "lr": self.config.optimizer_lr_encoder})
        return groups

    def reset(self) -> None:
        """Called at each episode start: empty the action queue / ensembler and the observation history."""
        if self.config.temporal_ensemble_coeff is not None:
            self.temporal_ensembler = ACTTemporalEnsembler(
                self.config.temporal_ensemble_coeff, self.config.chunk_size
            )
        self._action_queue: deque[Tensor] = deque([], maxlen=self.config.n_action_steps)
        self._obs_history: dict[str, deque[Tensor]] = {}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """(B, chunk_size, action_dim) normalised actions; expects (B, ...) or (B, n_obs_steps, ...) inputs."""
        return self._predict(batch, use_cache=False)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """One action per call: pops the chunk queue (or temporally ensembles a fresh chunk every step)."""
        batch = self._stack_history(batch)
        if self.config.temporal_ensemble_coeff is not None:
            return self.temporal_ensembler.update(self._predict(batch, use_cache=False))
        if not self._action_queue:
            chunk = self._predict(batch, use_cache=False)[:, : self.config.n_action_steps]
            self._action_queue.extend(chunk.transpose(0, 1))
        return self._action_queue.popleft()

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict[str, float]]:
        """Masked MSE between the predicted chunk and ``batch['action']`` (B, chunk_size, action_dim)."""
        if ACTION not in batch:
            raise ValueError(f"forward: batch lacks '{ACTION}'; keys: {sorted(batch)}")
        target = batch[ACTION]
        if target.ndim == 2:
            target = target.unsqueeze(1)
        if target.shape[1:] != (self.config.chunk_size, self.action_dim):
            raise ValueError(
                f"{ACTION}: expected shape (B, {self.config.chunk_size}, {self.action_dim}), got {tuple(target.shape)}"
            )
        use_cache = self.training and "index" in batch
        pred = self._predict(batch, use_cache=use_cache)
        err = (pred - target) ** 2
        pad = batch.get(f"{ACTION}_is_pad")
        valid = (
            torch.ones(err.shape[:2], dtype=err.dtype, device=err.device)
            if pad is None
            else (~pad).to(err.dtype)
        )
        per_sample = (err.mean(-1) * valid).sum(1) / valid.sum(1).clamp_min(1.0)
        loss = per_sample if reduction == "none" else per_sample.mean()
        info = {"mse": float(per_sample.mean().detach())}
        if use_cache and self._cache_active():
            total = self.feature_cache.hits + self.feature_cache.misses
            info["feature_cache_hit_rate"] = self.feature_cache.hits / max(total, 1)
        return loss, info

    # ---- internals -----------------------------------------------------------------------------------

    def _cache_active(self) -> bool:
        c = self.config
        return (
            self.encoder.has_images
            and c.feature_cache
            and c.freeze_encoder
            and c.random_shift_pad == 0
            and self.feature_cache.enabled
        )

    def _visual_inputs(self, batch: dict[str, Tensor]) -> tuple[Tensor | None, Tensor | None, int, int]:
        """Fetch and check the visual inputs; returns (rgb, normals, B, T) with frames flattened to (B*T, 3, H, W)."""
        rgb = normals = None
        lead: tuple[int, ...] | None = None
        for key, kind in ((self.rgb_key, "rgb"), (self.normal_key, "normal")):
            if key is None:
                continue
            if key not in batch:
                raise ValueError(
                    f"visuo_normal fusion={self.config.fusion!r}: batch lacks '{key}'; keys: "
                    f"{sorted(k for k in batch if k.startswith('observation'))}"
                )
            x = batch[key]
            if x.ndim == 4:
                x = x.unsqueeze(1)
            if x.ndim != 5 or x.shape[2] != 3:
                raise ValueError(
                    f"{key}: expected (B, 3, H, W) or (B, T, 3, H, W), got {tuple(batch[key].shape)}"
                )
            if x.shape[1] != self.config.n_obs_steps:
                raise ValueError(
                    f"{key}: expected {self.config.n_obs_steps} observation steps, got {x.shape[1]}"
                )
            if x.numel():
                # One pass for both checks: min/max propagate NaN, and an inf is the min or the max.
                low, high = (float(v) for v in torch.aminmax(x))
                if not (math.isfinite(low) and math.isfinite(high)):
                    raise ValueError(f"{key}: contains NaN or inf")
                if kind == "normal" and (low < -1.001 or high > 1.001):
                    raise ValueError(
                        f"{key}: expected decoded unit normals in [-1, 1] (run the policy preprocessor, whose "
                        f"'normal_decode' step decodes stored [0, 1] normal images), got [{low:.3f}, {high:.3f}]"
                    )
            if lead is not None and (x.shape[:2] != lead[:2] or x.shape[-2:] != lead[2:]):
                raise ValueError(
                    f"{self.rgb_key} {tuple(rgb.shape)} and {key} {tuple(x.shape)} must share batch, steps and size"
                )
            lead = (*x.shape[:2], *x.shape[-2:])
            x = x.float()
            if kind == "rgb":
                rgb = x
            else:
                normals = x
        b, t = lead[0], lead[1]
        if self.training and self.config.random_shift_pad > 0:
            shifted = random_shift([v for v in (rgb, normals) if v is not None], self.config.random_shift_pad)
            it = iter(shifted)
            rgb = next(it) if rgb is not None else None
            normals = next(it) if normals is not None else None

        def flat(v: Tensor | None) -> Tensor | None:
            return None if v is None else v.reshape(b * t, *v.shape[2:])

        return flat(rgb), flat(normals), b, t

    def _encode_raw(self, rgb: Tensor | None, normals: Tensor | None) -> Tensor:
        if self.config.freeze_encoder:
            with torch.inference_mode():
                out = self.encoder.encode_frozen(rgb, normals)
            return out.clone()  # cloned outside inference mode: a normal tensor autograd may use
        return self.encoder.encode_frozen(rgb, normals)

    def _encode(self, batch: dict[str, Tensor], use_cache: bool) -> tuple[Tensor, int, int]:
        rgb, normals, b, t = self._visual_inputs(batch)
        if not (use_cache and self._cache_active()):
            return self._encode_raw(rgb, normals).reshape(b, t, *self.encoder.raw_shape), b, t
        cache = self.feature_cache
        cache.check_key(self.encoder.trunks(), self._data_fingerprint)
        index = [int(i) for i in batch["index"].reshape(-1).tolist()]
        if len(index) != b:
            raise ValueError(f"index: expected {b} frame indices, got shape {tuple(batch['index'].shape)}")
        per_sample = [v.reshape(b, -1) for v in (rgb, normals) if v is not None]
        signature = input_signature(per_sample)
        found, todo = cache.lookup(index, signature)
        device = (rgb if rgb is not None else normals).device
        raw = torch.empty(b, t, *self.encoder.raw_shape, device=device)
        if todo:
            sel = torch.tensor(todo, device=device)
            fresh = self._encode_raw(_rows(rgb, b, t, sel), _rows(normals, b, t, sel))
            fresh = fresh.reshape(len(todo), t, *self.encoder.raw_shape)
            raw[sel] = fresh
            cache.insert([index[i] for i in todo], signature[todo], fresh)
        hits = [i for i, f in enumerate(found) if f is not None]
        if hits:
            raw[torch.tensor(hits, device=device)] = torch.stack([found[i] for i in hits]).to(
                device, raw.dtype
            )
            if cache.due_for_verification():
                i = hits[0]
                one = torch.tensor([i], device=device)
                fresh = self._encode_raw(_rows(rgb, b, t, one), _rows(normals, b, t, one))
                if not torch.allclose(fresh, raw[i], rtol=1e-3, atol=1e-4):
                    logger.warning("visuo_normal: cached features differ from a fresh encode; cache cleared")
                    cache.clear()
                    cache.key = None
                    raw[i] = fresh
        return raw, b, t

    def _predict(self, batch: dict[str, Tensor], use_cache: bool) -> Tensor:
        tokens = []
        if self.obs_proj is not None:
            raw, b, t = self._encode(batch, use_cache)
            tokens.append(self.obs_proj(self.encoder.fuse(raw)))  # (B, T, d)
        if self.state_proj is not None:
            state = batch.get(OBS_STATE)
            if state is None:
                raise ValueError(
                    f"visuo_normal: batch lacks '{OBS_STATE}' (set --policy.use_state=false to drop it)"
                )
            if state.ndim == 2:
                state = state.unsqueeze(1)
            if self.obs_proj is None:  # state only: the state gives the batch and the steps
                b, t = state.shape[:2]
            expected = (b, t, self.state_proj.in_features)
            if tuple(state.shape) != expected:
                raise ValueError(
                    f"{OBS_STATE}: expected shape {expected} (B, T, state_dim), got {tuple(state.shape)}"
                )
            tokens.append(self.state_proj(state.float()))
        tokens.append(self.action_token.expand(b, t, -1))
        x = torch.stack(tokens, dim=2).reshape(b, t * self.tokens_per_step, -1) + self.pos_embed
        x = self.transformer(x, mask=self.causal_mask, is_causal=True)
        out = self.action_head(x[:, -1])
        return out.reshape(b, self.config.chunk_size, self.action_dim)

    def _stack_history(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Keep the last ``n_obs_steps`` observations (first frame repeated at episode start)."""
        n = self.config.n_obs_steps
        if n == 1:
            return batch
        keys = [
            k
            for k in (self.rgb_key, self.normal_key, OBS_STATE if self.state_proj is not None else None)
            if k
        ]
        out = dict(batch)
        for key in keys:
            if key not in batch:
                continue
            hist = self._obs_history.get(key)
            if hist is None:
                hist = self._obs_history[key] = deque([batch[key]] * n, maxlen=n)
            else:
                hist.append(batch[key])
            out[key] = torch.stack(list(hist), dim=1)
        return out


__all__ = ["VisuoNormalPolicy"]
