"""The visuo-normal policy: ResNet-18 encoders over RGB and/or surface normals + a BAKU-style head.

Encoders (torchvision ResNet-18, global average pooled to 512-d):
- ``rgb`` / ``normal``: one encoder on one modality;
- ``early``: one encoder whose first conv takes RGB and normals stacked into 6 channels;
- ``late``: one encoder per modality; the two features are joined by a 2-layer MLP.

Head: per observation step the tokens [visual, state?, action] go through a causal transformer; the last
action token is decoded by an MLP into a chunk of ``chunk_size`` actions, trained with masked MSE.

Frozen encoders make the same computation every epoch, so their features are cached by dataset frame
``index`` during training (see :class:`FrozenFeatureCache`).
"""

from __future__ import annotations

import hashlib
import logging
import math
from collections import deque
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F  # noqa: N812
import torchvision
from lerobot.configs import NormalizationMode
from lerobot.policies.act.modeling_act import ACTTemporalEnsembler
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor, nn

from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import (
    OBS_NORMAL,
    VisuoNormalConfig,
)

logger = logging.getLogger(__name__)

FEATURE_DIM = 512  # ResNet-18 after global average pooling
RESNET18_IMAGENET_URL = "https://download.pytorch.org/models/resnet18-f37072fd.pth"


# ---------------------------------------------------------------------------------------------------
# Spatial augmentation (normals: spatial only; a horizontal flip negates n_x)
# ---------------------------------------------------------------------------------------------------


def hflip_normals(normals: Tensor) -> Tensor:
    """Mirror a normal map left-right: flip the width axis and negate n_x (channel 0 of ``(..., 3, H, W)``)."""
    if normals.ndim < 3 or normals.shape[-3] != 3:
        raise ValueError(f"normals: expected shape (..., 3, H, W), got {tuple(normals.shape)}")
    flipped = normals.flip(-1).clone()
    flipped[..., 0, :, :] = -flipped[..., 0, :, :]
    return flipped


def hflip_visual(rgb: Tensor | None, normals: Tensor | None) -> tuple[Tensor | None, Tensor | None]:
    """Mirror RGB and normals together (RGB: flip only; normals: flip and negate n_x)."""
    return (None if rgb is None else rgb.flip(-1)), (None if normals is None else hflip_normals(normals))


def random_shift(images: list[Tensor], pad: int, generator: torch.Generator | None = None) -> list[Tensor]:
    """DrQ-style random shift: the same per-sample integer shift for every tensor in ``images``.

    Each tensor is ``(B, ..., C, H, W)`` with the same B, H, W; replicate padding keeps normals unit length.
    """
    if pad <= 0 or not images:
        return images
    b, h, w = images[0].shape[0], images[0].shape[-2], images[0].shape[-1]
    dx = torch.randint(0, 2 * pad + 1, (b,), generator=generator).tolist()
    dy = torch.randint(0, 2 * pad + 1, (b,), generator=generator).tolist()
    out = []
    for img in images:
        lead = img.shape[:-3]
        flat = img.reshape(-1, *img.shape[-3:])
        padded = F.pad(flat, (pad, pad, pad, pad), mode="replicate")
        padded = padded.reshape(*lead, img.shape[-3], h + 2 * pad, w + 2 * pad)
        out.append(torch.stack([padded[i, ..., dy[i] : dy[i] + h, dx[i] : dx[i] + w] for i in range(b)]))
    return out


# ---------------------------------------------------------------------------------------------------
# Encoders
# ---------------------------------------------------------------------------------------------------


def _imagenet_state_dict() -> dict[str, Tensor]:
    """torchvision's ImageNet ResNet-18 weights, with an actionable error when offline."""
    weights = torchvision.models.ResNet18_Weights.IMAGENET1K_V1
    cache = Path(torch.hub.get_dir()) / "checkpoints" / Path(weights.url).name
    try:
        return weights.get_state_dict(progress=False)
    except Exception as err:  # URLError, HTTPError, OSError: all mean "could not fetch"
        raise RuntimeError(
            f"encoder_init='imagenet' needs torchvision's ResNet-18 ImageNet weights, which could not be "
            f"downloaded ({type(err).__name__}: {err}). Download {weights.url} on a machine with network "
            f"access and copy it to {cache} (torch hub cache; set TORCH_HOME to move it), or use "
            "--policy.encoder_init=random."
        ) from err


def _load_checkpoint_state_dict(path: str | Path) -> dict[str, Tensor]:
    """Read an encoder checkpoint: a ``.safetensors`` file or a torch file holding a (nested) state dict."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"encoder checkpoint not found: {path}")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state = load_file(str(path))
    else:
        state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, nn.Module):
        state = state.state_dict()
    for key in ("state_dict", "encoder", "model"):
        if isinstance(state, dict) and key in state and isinstance(state[key], dict):
            state = state[key]
    if not isinstance(state, dict):
        raise ValueError(f"{path}: expected a state dict, got {type(state).__name__}")
    # Strip wrappers such as "module.", "encoder.", "backbone." so keys read like torchvision's resnet18.
    out = {}
    for key, value in state.items():
        while key.split(".", 1)[0] in ("module", "encoder", "backbone", "net", "online_encoder", "resnet"):
            if "." not in key:
                break
            key = key.split(".", 1)[1]
        out[key] = value
    return out


def build_resnet18(
    in_channels: int, state_dict: dict[str, Tensor] | None = None, *, source: str = ""
) -> nn.Module:
    """torchvision ResNet-18 trunk returning the 512-d average-pooled feature.

    For ``in_channels=6`` the first conv is widened; 3-channel weights (ImageNet, an RGB checkpoint) go
    into channels 0-2 and channels 3-5 are Kaiming-initialised.
    """
    net = torchvision.models.resnet18(weights=None)
    net.fc = nn.Identity()
    if in_channels != 3:
        net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
    if state_dict is not None:
        state = {k: v for k, v in state_dict.items() if not k.startswith("fc.")}
        w = state.get("conv1.weight")
        if w is not None and w.shape[1] != in_channels:
            if w.shape[1] == 3 and in_channels == 6:
                new = net.conv1.weight.detach().clone()
                new[:, :3] = w
                state["conv1.weight"] = new
            else:
                raise ValueError(
                    f"{source}: conv1.weight has {w.shape[1]} input channels, the encoder needs {in_channels}"
                )
        missing, unexpected = net.load_state_dict(state, strict=False)
        if missing:
            raise ValueError(
                f"{source}: checkpoint is not a ResNet-18; missing keys {missing[:8]}"
                f"{' ...' if len(missing) > 8 else ''}; unexpected keys {unexpected[:8]}"
            )
    return net


class VisuoNormalEncoder(nn.Module):
    """The fusion modes: maps (rgb, normals) to one 512-d feature per frame.

    ``encode_frozen`` runs the (possibly frozen, cacheable) ResNets; ``fuse`` runs the trainable late-fusion
    MLP (identity for the other modes).
    """

    def __init__(self, config: VisuoNormalConfig, *, load_weights: bool = True):
        super().__init__()
        self.fusion = config.fusion

        def weights(path: str | None, source: str) -> dict[str, Tensor] | None:
            if not load_weights or config.encoder_init == "random":
                return None
            if config.encoder_init == "imagenet":
                return _imagenet_state_dict()
            return _load_checkpoint_state_dict(path)

        self.rgb_encoder = self.normal_encoder = self.fused_encoder = None
        if self.fusion in ("rgb", "late"):
            self.rgb_encoder = build_resnet18(
                3, weights(config.rgb_encoder_path, "rgb"), source=str(config.rgb_encoder_path)
            )
        if self.fusion in ("normal", "late"):
            self.normal_encoder = build_resnet18(
                3, weights(config.normal_encoder_path, "normal"), source=str(config.normal_encoder_path)
            )
        if self.fusion == "early":
            self.fused_encoder = build_resnet18(
                6, weights(config.rgb_encoder_path, "early"), source=str(config.rgb_encoder_path)
            )
        if self.fusion == "late":
            self.fusion_mlp = nn.Sequential(
                nn.Linear(2 * FEATURE_DIM, config.late_fusion_hidden_dim),
                nn.GELU(),
                nn.Linear(config.late_fusion_hidden_dim, FEATURE_DIM),
            )
        else:
            self.fusion_mlp = nn.Identity()
        # Channels-last convolutions are faster on a CPU, but only for frozen trunks: a trained trunk's
        # optimizer state inherits the weights' strides and LeRobot checkpoints it with safetensors,
        # which refuses non-contiguous tensors.
        self.channels_last = config.channels_last and config.freeze_encoder
        if self.channels_last:
            for enc in self.trunks():
                enc.to(memory_format=torch.channels_last)

    def trunks(self) -> list[nn.Module]:
        return [m for m in (self.rgb_encoder, self.normal_encoder, self.fused_encoder) if m is not None]

    @property
    def raw_dim(self) -> int:
        return 2 * FEATURE_DIM if self.fusion == "late" else FEATURE_DIM

    def _run(self, net: nn.Module, x: Tensor) -> Tensor:
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return net(x)

    def encode_frozen(self, rgb: Tensor | None, normals: Tensor | None) -> Tensor:
        """(N, 3, H, W) inputs -> (N, raw_dim) ResNet features (concatenated for late fusion)."""
        if self.fusion == "rgb":
            return self._run(self.rgb_encoder, rgb)
        if self.fusion == "normal":
            return self._run(self.normal_encoder, normals)
        if self.fusion == "early":
            return self._run(self.fused_encoder, torch.cat([rgb, normals], dim=1))
        return torch.cat([self._run(self.rgb_encoder, rgb), self._run(self.normal_encoder, normals)], dim=-1)

    def fuse(self, raw: Tensor) -> Tensor:
        return self.fusion_mlp(raw)


# ---------------------------------------------------------------------------------------------------
# Feature cache for frozen encoders
# ---------------------------------------------------------------------------------------------------


def input_signature(inputs: list[Tensor]) -> Tensor:
    """Per-sample checksum of the encoder inputs, (B, 2) float64: catches data changes and augmentation.

    A plain and a ramp-weighted sum in float64, where a one-pixel change of 1/255 still shows.
    """
    flat = torch.cat([x.reshape(x.shape[0], -1) for x in inputs], dim=1).double()
    ramp = torch.linspace(0.5, 1.5, flat.shape[1], dtype=torch.float64, device=flat.device)
    return torch.stack([flat.sum(1), flat @ ramp], dim=1).cpu()


def module_fingerprint(modules: list[nn.Module]) -> str:
    """Hash of the weights and buffers of ``modules`` (invalidates cached features when they change)."""
    h = hashlib.blake2b(digest_size=16)
    for module in modules:
        for name, tensor in list(module.state_dict().items()):
            h.update(name.encode())
            h.update(tensor.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def dataset_fingerprint(dataset_meta: Any) -> str:
    """Identify the dataset the ``index`` keys refer to (repo, root, size, features, image stats)."""
    if dataset_meta is None:
        return "unknown"
    h = hashlib.blake2b(digest_size=16)
    for attr in ("repo_id", "root", "total_frames", "total_episodes", "fps"):
        h.update(repr(getattr(dataset_meta, attr, None)).encode())
    h.update(repr(sorted((getattr(dataset_meta, "features", None) or {}).keys())).encode())
    stats = getattr(dataset_meta, "stats", None) or {}
    for key in sorted(stats):
        mean = stats[key].get("mean") if isinstance(stats[key], dict) else None
        if mean is not None:
            h.update(torch.as_tensor(mean).double().cpu().numpy().tobytes())
    return h.hexdigest()


class FrozenFeatureCache:
    """Frozen-encoder features by dataset frame ``index`` (CPU memory, about 2 KiB per frame and encoder).

    Valid for one (encoder weights hash, dataset fingerprint) pair. Each entry also stores a checksum of
    its input pixels: an entry whose inputs changed is recomputed, and if that keeps happening (image
    augmentation in the dataset) the cache switches itself off. Every ``verify_every`` hits one cached
    feature is recomputed and compared; a mismatch clears the cache.
    """

    MAX_SIGNATURE_MISMATCHES = 16

    def __init__(self, verify_every: int = 200):
        self.verify_every = verify_every
        self.store: dict[int, tuple[Tensor, Tensor]] = {}
        self.key: tuple[str, str] | None = None
        self.enabled = True
        self.hits = self.misses = self.signature_mismatches = 0
        self._hits_since_verify = 0
        self._weights_token: tuple | None = None

    def clear(self) -> None:
        self.store.clear()
        self._weights_token = None

    def __len__(self) -> int:
        return len(self.store)

    def check_key(self, modules: list[nn.Module], data_fp: str) -> None:
        """Clear the cache if the encoder weights (or the dataset) changed since it was filled."""
        # Cheap change detector: storage pointer + in-place version counter of every weight and buffer
        # (optimizer steps, load_state_dict and .to() all change it); the full hash runs only then.
        token = tuple((t.data_ptr(), t._version) for m in modules for t in (*m.parameters(), *m.buffers()))
        if token == self._weights_token and self.key is not None and self.key[1] == data_fp:
            return
        key = (module_fingerprint(modules), data_fp)
        if key != self.key:
            if self.store:
                logger.info("visuo_normal: encoder weights or dataset changed; feature cache cleared")
            self.store.clear()
            self.key = key
        self._weights_token = token

    def lookup(self, index: list[int], signature: Tensor) -> tuple[list[Tensor | None], list[int]]:
        """Cached features (or None) per sample, and the positions that need encoding."""
        entries = [self.store.get(idx) for idx in index]
        present = [pos for pos, entry in enumerate(entries) if entry is not None]
        same = torch.zeros(len(index), dtype=torch.bool)
        if present:  # one vectorised comparison for the whole batch
            stored = torch.stack([entries[pos][1] for pos in present])
            same[present] = torch.isclose(stored, signature[present], rtol=1e-9, atol=1e-6).all(1)
        found: list[Tensor | None] = []
        todo = []
        for pos, entry in enumerate(entries):
            if entry is not None and same[pos]:
                found.append(entry[0])
                self.hits += 1
                self._hits_since_verify += 1
                continue
            if entry is not None:
                self.signature_mismatches += 1
                if self.signature_mismatches >= self.MAX_SIGNATURE_MISMATCHES and self.enabled:
                    logger.warning(
                        "visuo_normal: inputs for the same frame index keep changing (image augmentation?); "
                        "frozen-feature cache disabled"
                    )
                    self.enabled = False
                    self.clear()
            found.append(None)
            todo.append(pos)
            self.misses += 1
        return found, todo

    def insert(self, index: list[int], signature: Tensor, features: Tensor) -> None:
        if not self.enabled:
            return
        feats = features.detach().cpu()
        for i, idx in enumerate(index):
            self.store[idx] = (feats[i].clone(), signature[i].clone())

    def due_for_verification(self) -> bool:
        if self.verify_every > 0 and self._hits_since_verify >= self.verify_every:
            self._hits_since_verify = 0
            return True
        return False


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
        self.obs_proj = nn.Sequential(nn.LayerNorm(FEATURE_DIM), nn.Linear(FEATURE_DIM, d))
        self.state_proj = nn.Linear(config.robot_state_feature.shape[0], d) if config.has_state else None
        self.tokens_per_step = 2 + int(config.has_state)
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
            and config.normalization_mapping.get("VISUAL") is NormalizationMode.IDENTITY
        ):
            logger.warning(
                "visuo_normal: ImageNet encoders expect ImageNet-normalised RGB; set normalization_mapping "
                "VISUAL=MEAN_STD and keep --dataset.use_imagenet_stats=true (normals are never normalised)"
            )
        self.feature_cache = FrozenFeatureCache(config.feature_cache_verify_every)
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
        return c.feature_cache and c.freeze_encoder and c.random_shift_pad == 0 and self.feature_cache.enabled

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
            return self._encode_raw(rgb, normals).reshape(b, t, -1), b, t
        cache = self.feature_cache
        cache.check_key(self.encoder.trunks(), self._data_fingerprint)
        index = [int(i) for i in batch["index"].reshape(-1).tolist()]
        if len(index) != b:
            raise ValueError(f"index: expected {b} frame indices, got shape {tuple(batch['index'].shape)}")
        per_sample = [v.reshape(b, -1) for v in (rgb, normals) if v is not None]
        signature = input_signature(per_sample)
        found, todo = cache.lookup(index, signature)
        device = (rgb if rgb is not None else normals).device
        raw = torch.empty(b, t, self.encoder.raw_dim, device=device)
        if todo:
            sel = torch.tensor(todo, device=device)
            fresh = self._encode_raw(_rows(rgb, b, t, sel), _rows(normals, b, t, sel))
            fresh = fresh.reshape(len(todo), t, -1)
            raw[sel] = fresh
            cache.insert([index[i] for i in todo], signature[todo], fresh)
        hits = [i for i, f in enumerate(found) if f is not None]
        if hits:
            raw[torch.tensor(hits, device=device)] = torch.stack([found[i] for i in hits]).to(device)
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
        raw, b, t = self._encode(batch, use_cache)
        feats = self.obs_proj(self.encoder.fuse(raw))  # (B, T, d)
        tokens = [feats]
        if self.state_proj is not None:
            state = batch.get(OBS_STATE)
            if state is None:
                raise ValueError(
                    f"visuo_normal: batch lacks '{OBS_STATE}' (set --policy.use_state=false to drop it)"
                )
            if state.ndim == 2:
                state = state.unsqueeze(1)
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


__all__ = [
    "FrozenFeatureCache",
    "OBS_NORMAL",
    "VisuoNormalEncoder",
    "VisuoNormalPolicy",
    "build_resnet18",
    "hflip_normals",
    "hflip_visual",
    "random_shift",
]
