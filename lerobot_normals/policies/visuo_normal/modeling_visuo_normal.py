"""The visuo-normal policy: ResNet-18 encoders over RGB and/or surface normals + a BAKU-style head.

Encoders (:mod:`.encoders`; torchvision ResNet-18, global average pooled to 512-d):
- ``rgb`` / ``normal``: one encoder on one modality;
- ``early``: one encoder whose first conv takes RGB and normals stacked into 6 channels;
- ``late``: one encoder per modality; the two features are joined by a 2-layer MLP.

Head (``config.head``, built from :data:`.heads.HEADS`; its contract is in :mod:`.heads`):
``transformer``, per observation step the tokens [visual, state?, action] through a causal transformer,
the last action token decoded by an MLP into ``chunk_size`` actions (masked MSE); or ``vqbet``, LeRobot's
VQ-BeT GPT + residual-VQ head, trained in two phases. The policy owns what the heads share: encoding,
the frozen-feature cache, the observation history and the action queue.

Frozen encoders make the same computation every epoch, so their features are cached by dataset frame
during training (:class:`.feature_cache.FrozenFeatureCache`); with an observation window
(``n_obs_steps`` > 1) each frame is named from the sample's ``index`` and the ``<key>_is_pad`` flags, so
a frame is encoded once whichever windows hold it. At rollout a head with ``uses_feature_queue`` (vqbet)
is fed a queue of the last ``n_obs_steps`` encoded frames: one frame encoded per ``select_action``.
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
from lerobot_normals.policies.visuo_normal.heads import HEADS

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------------
# Policy
# ---------------------------------------------------------------------------------------------------

_SKIP_ENCODER_WEIGHTS = False
# Before the head registry the transformer head's modules sat on the policy itself; checkpoints saved
# then name them without the "head." prefix.
_LEGACY_HEAD_PREFIXES = (
    "obs_proj.",
    "state_proj.",
    "transformer.",
    "action_head.",
    "action_token",
    "pos_embed",
)


def _legacy_transformer_keys(module: nn.Module, state_dict: dict, prefix: str, *args: Any) -> None:
    """load_state_dict pre-hook: rename a pre-registry checkpoint's head keys to ``head.<name>``."""
    for key in list(state_dict):
        rest = key[len(prefix) :]
        if key.startswith(prefix) and rest.startswith(_LEGACY_HEAD_PREFIXES):
            state_dict[f"{prefix}head.{rest}"] = state_dict.pop(key)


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
    """ResNet-18 RGB / normal encoders (rgb | normal | early | late) + an action head (transformer | vqbet).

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
            # Data-parallel training (lerobot-train under `accelerate launch`) wraps the policy in DDP,
            # which broadcasts rank 0's buffers before every forward: an in-place copy of the frozen
            # trunks' BatchNorm statistics onto the same values, which bumps their version counters, so
            # the feature cache's change detector re-hashed every encoder weight (tens of MB) at every
            # step on every rank. The frozen trunks' buffers are the same on every rank (BatchNorm's
            # initial constants, or the same weights file), so DDP leaves them out; it still broadcasts
            # all parameters, frozen ones included, once when it wraps the policy.
            frozen = {id(b) for trunk in self.encoder.trunks() for b in trunk.buffers()}
            self._ddp_params_and_buffers_to_ignore = [n for n, b in self.named_buffers() if id(b) in frozen]

        self.action_dim = config.action_feature.shape[0]
        self.head = HEADS.build(
            config.head,
            config,
            FEATURE_DIM if self.encoder.has_images else None,
            config.robot_state_feature.shape[0] if config.has_state else None,
            self.action_dim,
        )
        if config.head == "transformer":
            self.register_load_state_dict_pre_hook(_legacy_transformer_keys)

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

    @property
    def obs_proj(self) -> nn.Module | None:
        """The transformer head's visual projection (None for the blind policy, or another head)."""
        return getattr(self.head, "obs_proj", None)

    def get_optim_params(self) -> list[dict[str, Any]]:
        """Optimizer groups, in a fixed order (a resumed run's optimizer state must match them):
        the head (and trainable fusion), at the optimizer's lr / wd; the head's own groups (vqbet: the
        VQ-VAE at ``optimizer_vqvae_lr`` / ``_weight_decay``); the unfrozen encoder trunks at
        ``optimizer_lr_encoder``. ``lerobot-train`` passes these to the config's optimizer preset."""
        trunk_ids = {id(p) for t in self.encoder.trunks() for p in t.parameters()}
        extra = self.head.optim_groups()
        extra_ids = {id(p) for g in extra for p in g["params"]}
        head = [p for p in self.parameters() if p.requires_grad and id(p) not in trunk_ids | extra_ids]
        groups: list[dict[str, Any]] = [{"params": head}, *extra]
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
        # Heads with uses_feature_queue: the last n_obs_steps encoded frames (and states), not raw images.
        self._feature_history: dict[str, deque[Tensor]] = {}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """(B, chunk_size, action_dim) normalised actions; expects (B, ...) or (B, n_obs_steps, ...) inputs."""
        return self._predict(batch, use_cache=False)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """One action per call: pops the chunk queue (or temporally ensembles a fresh chunk every step)."""
        if self.head.uses_feature_queue:
            features, state = self._queued_inputs(batch)

            def predict() -> Tensor:
                return self.head(features, state)
        else:
            stacked = self._stack_history(batch)

            def predict() -> Tensor:
                return self._predict(stacked, use_cache=False)

        if self.config.temporal_ensemble_coeff is not None:
            return self.temporal_ensembler.update(predict())
        if not self._action_queue:
            chunk = predict()[:, : self.config.n_action_steps]
            self._action_queue.extend(chunk.transpose(0, 1))
        return self._action_queue.popleft()

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict[str, float]]:
        """The head's loss (transformer: masked MSE of the chunk; vqbet: VQ-VAE loss, then VQ-BeT's)."""
        if ACTION not in batch:
            raise ValueError(f"forward: batch lacks '{ACTION}'; keys: {sorted(batch)}")
        use_cache = self.training and "index" in batch
        if self.config.head == "transformer":
            self.head.check_target(batch)  # before encoding: a wrong action layout fails fast
        features = state = None
        if self.head.needs_observations:
            features, state = self._inputs(batch, use_cache)
        loss, info = self.head.loss(features, state, batch, reduction)
        if use_cache and self.head.needs_observations and self._cache_active():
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

    def _visual_inputs(
        self, batch: dict[str, Tensor], steps: int | None = None
    ) -> tuple[Tensor | None, Tensor | None, int, int]:
        """Fetch and check the visual inputs; returns (rgb, normals, B, T) with frames flattened to (B*T, 3, H, W).

        ``steps``: the number of observation steps expected (default ``n_obs_steps``; 1 for the rollout's
        one new frame when the head keeps a feature queue)."""
        steps = self.config.n_obs_steps if steps is None else steps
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
            if x.shape[1] != steps:
                raise ValueError(f"{key}: expected {steps} observation steps, got {x.shape[1]}")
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

    def _frame_indices(self, batch: dict[str, Tensor], b: int, t: int) -> list[int] | None:
        """The dataset frame ``index`` of each of the (B*T) frames, b-major; None when unknown.

        A window of T observations ending at frame ``index`` holds frames ``index - T + 1 .. index``;
        LeRobot pads a window that starts before its episode by repeating the episode's first frame and
        flags those steps in ``<key>_is_pad`` (always at the window's start), so a padded step is the
        first unpadded step's frame. Without the flags (T > 1) the frames cannot be named: None.
        """
        index = batch["index"].reshape(-1).long().cpu()
        if index.numel() != b:
            raise ValueError(f"index: expected {b} frame indices, got shape {tuple(batch['index'].shape)}")
        if t == 1:
            return index.tolist()
        pad = None
        for key in (self.rgb_key, self.normal_key, self.config.normal_source_key):
            if key and f"{key}_is_pad" in batch:
                pad = batch[f"{key}_is_pad"].reshape(b, t).cpu()
                break
        if pad is None:
            return None
        k = torch.arange(t)
        frames = index[:, None] - (t - 1 - k)[None, :]
        n_pad = pad.long().sum(1)
        first_real = index - (t - 1 - n_pad)
        frames = torch.where(k[None, :] < n_pad[:, None], first_real[:, None], frames)
        return frames.reshape(-1).tolist()

    def _encode(
        self, batch: dict[str, Tensor], use_cache: bool, steps: int | None = None
    ) -> tuple[Tensor, int, int]:
        """(B, T, *raw_shape) frozen features. With the cache, features are kept per dataset *frame*: a
        frame in several observation windows (n_obs_steps > 1) is encoded once, and once per batch."""
        rgb, normals, b, t = self._visual_inputs(batch, steps)
        shape = self.encoder.raw_shape
        frames = self._frame_indices(batch, b, t) if use_cache and self._cache_active() else None
        if frames is None:
            if use_cache and self._cache_active() and not getattr(self, "_warned_no_pad", False):
                self._warned_no_pad = True
                logger.warning(
                    "visuo_normal: n_obs_steps > 1 but the batch has no '<image key>_is_pad' flags to name "
                    "each window's frames; the feature cache is not used"
                )
            return self._encode_raw(rgb, normals).reshape(b, t, *shape), b, t
        cache = self.feature_cache
        cache.check_key(self.encoder.trunks(), self._data_fingerprint)
        n = b * t
        signature = input_signature([v.reshape(n, -1) for v in (rgb, normals) if v is not None])
        found, todo = cache.lookup(frames, signature)
        device = (rgb if rgb is not None else normals).device
        raw = torch.empty(n, *shape, device=device)
        if todo:
            first: dict[int, int] = {}  # frame index -> its first position among the misses
            for pos in todo:
                first.setdefault(frames[pos], pos)
            unique = list(first.values())
            sel = torch.tensor(unique, device=device)
            fresh = self._encode_raw(
                None if rgb is None else rgb[sel], None if normals is None else normals[sel]
            ).reshape(len(unique), *shape)
            slot = {frames[pos]: i for i, pos in enumerate(unique)}
            raw[torch.tensor(todo, device=device)] = fresh[
                torch.tensor([slot[frames[p]] for p in todo], device=device)
            ]
            cache.insert([frames[p] for p in unique], signature[unique], fresh)
        hits = [i for i, f in enumerate(found) if f is not None]
        if hits:
            raw[torch.tensor(hits, device=device)] = torch.stack([found[i] for i in hits]).to(
                device, raw.dtype
            )
            if cache.due_for_verification():
                i = hits[0]
                fresh = self._encode_raw(
                    None if rgb is None else rgb[i : i + 1], None if normals is None else normals[i : i + 1]
                ).reshape(shape)
                if not torch.allclose(fresh, raw[i], rtol=1e-3, atol=1e-4):
                    logger.warning("visuo_normal: cached features differ from a fresh encode; cache cleared")
                    cache.clear()
                    cache.key = None
                    raw[i] = fresh
        return raw.reshape(b, t, *shape), b, t

    def _state(self, batch: dict[str, Tensor], b: int | None, t: int | None) -> Tensor | None:
        """(B, T, state_dim) float state, checked against the visual inputs' (B, T); None if unused."""
        if not self.config.has_state:
            return None
        state = batch.get(OBS_STATE)
        if state is None:
            raise ValueError(
                f"visuo_normal: batch lacks '{OBS_STATE}' (set --policy.use_state=false to drop it)"
            )
        if state.ndim == 2:
            state = state.unsqueeze(1)
        if b is None:  # state only: the state gives the batch and the steps
            b, t = state.shape[:2]
        expected = (b, t, self.config.robot_state_feature.shape[0])
        if tuple(state.shape) != expected:
            raise ValueError(
                f"{OBS_STATE}: expected shape {expected} (B, T, state_dim), got {tuple(state.shape)}"
            )
        return state.float()

    def _inputs(
        self, batch: dict[str, Tensor], use_cache: bool, steps: int | None = None
    ) -> tuple[Tensor | None, Tensor | None]:
        """(features (B, T, 512) fused visual features or None, state (B, T, S) or None) for the head."""
        features = None
        b = t = None
        if self.encoder.has_images:
            raw, b, t = self._encode(batch, use_cache, steps)
            features = self.encoder.fuse(raw)
        return features, self._state(batch, b, t)

    def _predict(self, batch: dict[str, Tensor], use_cache: bool) -> Tensor:
        return self.head(*self._inputs(batch, use_cache))

    def _queued_inputs(self, batch: dict[str, Tensor]) -> tuple[Tensor | None, Tensor | None]:
        """Encode this step's frame (one per call) and return the last ``n_obs_steps`` encoded frames
        (B, n, 512) and states (B, n, S); at an episode's first step the frame is repeated, as LeRobot's
        ``populate_queues`` does."""
        n = self.config.n_obs_steps
        features, state = self._inputs(batch, use_cache=False, steps=1)
        out = []
        for key, value in (("features", features), ("state", state)):
            if value is None:
                out.append(None)
                continue
            value = value[:, -1]
            hist = self._feature_history.get(key)
            if hist is None:
                hist = self._feature_history[key] = deque([value] * n, maxlen=n)
            else:
                hist.append(value)
            out.append(torch.stack(list(hist), dim=1))
        return out[0], out[1]

    def _stack_history(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Keep the last ``n_obs_steps`` observations (first frame repeated at episode start)."""
        n = self.config.n_obs_steps
        if n == 1:
            return batch
        keys = [k for k in (self.rgb_key, self.normal_key, OBS_STATE if self.config.has_state else None) if k]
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
