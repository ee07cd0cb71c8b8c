"""The visuo_normal encoders: torchvision ResNet-18 trunks and the fusion modes over them.

- ``rgb`` / ``normal``: one trunk on one modality;
- ``early``: one trunk whose first conv takes RGB and normals stacked into 6 channels;
- ``late``: one trunk per modality; the two features are joined by a 2-layer MLP.

Weights: random (the paper's real-world setting), torchvision's ImageNet ones, or a checkpoint with
torchvision ResNet-18 keys (``lerobot-normals pretrain`` exports one). Used by the policy and by
``ssl/`` (which builds its encoders exactly as the policy does), so it imports no policy code.
``random_shift`` is the DrQ/BAKU spatial augmentation applied to RGB and normals alike.

Input normalisation (``input_normalization``, :class:`InputNormalization`) happens here, inside the
encoders, so the policy and the SSL methods (which pretrain the same trunks) normalise alike, and a saved
policy carries it in its config: ``none`` (default) feeds the trunks RGB in [0, 1] and normals in
[-1, 1] as they come, as every checkpoint and result before the option did; ``paper`` is what the
paper's code does (``resnet_more_channel.py``, its BYOL config): RGB ``(x - mean) / std`` with ImageNet's
statistics, normals ``((n + 1) / 2 - mean) / std`` with its DSINE normals' statistics of that
encoding (``lerobot_normals.constants``). Invalid normals (0) become 0.5 in the encoding, as a DSINE map
has none to tell. The statistics are non-persistent buffers: state dicts keep torchvision's keys.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F  # noqa: N812
import torchvision
from torch import Tensor, nn

from lerobot_normals.constants import (
    IMAGENET_RGB_MEAN,
    IMAGENET_RGB_STD,
    INPUT_NORMALIZATIONS,
    PAPER_NORMAL_MEAN,
    PAPER_NORMAL_STD,
)
from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

__all__ = [
    "FEATURE_DIM",
    "RESNET18_IMAGENET_URL",
    "InputNormalization",
    "VisuoNormalEncoder",
    "build_resnet18",
    "random_shift",
]

#: trunk input -> (RGB channels, normal channels), RGB first (the SSL modalities)
_TRUNK_CHANNELS = {"rgb": (3, 0), "normal": (0, 3), "early": (3, 3)}


class InputNormalization(nn.Module):
    """An encoder's input normalisation (``none`` | ``paper``) for a trunk that reads ``modality``.

    ``modality``: ``rgb`` (3 RGB channels), ``normal`` (3 normal channels) or ``early`` (RGB then normals,
    6 channels). ``none`` returns its input itself; ``paper`` maps RGB channels x to ``(x - mean) / std``
    (ImageNet) and normal channels n to ``((n + 1) / 2 - mean) / std`` (the paper's statistics).
    """

    def __init__(self, modality: str, mode: str = "none") -> None:
        super().__init__()
        if mode not in INPUT_NORMALIZATIONS:
            raise ValueError(f"input_normalization: expected one of {INPUT_NORMALIZATIONS}, got {mode!r}")
        if modality not in _TRUNK_CHANNELS:
            raise ValueError(f"modality: expected one of {list(_TRUNK_CHANNELS)}, got {modality!r}")
        self.mode = mode
        self.n_rgb, self.n_normal = _TRUNK_CHANNELS[modality]
        mean = list(IMAGENET_RGB_MEAN) * bool(self.n_rgb) + list(PAPER_NORMAL_MEAN) * bool(self.n_normal)
        std = list(IMAGENET_RGB_STD) * bool(self.n_rgb) + list(PAPER_NORMAL_STD) * bool(self.n_normal)
        self.register_buffer("mean", torch.tensor(mean).view(-1, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std).view(-1, 1, 1), persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        if self.mode == "none":
            return x
        if self.n_normal:  # normals in [-1, 1] -> the paper's (n + 1) / 2 encoding
            normals = (x[:, self.n_rgb :] + 1.0) / 2.0
            x = torch.cat([x[:, : self.n_rgb], normals], dim=1) if self.n_rgb else normals
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)

    def extra_repr(self) -> str:
        return f"mode={self.mode!r}, rgb_channels={self.n_rgb}, normal_channels={self.n_normal}"


FEATURE_DIM = 512  # ResNet-18 after global average pooling
RESNET18_IMAGENET_URL = "https://download.pytorch.org/models/resnet18-f37072fd.pth"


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


def _check_pretrained_normalization(path: str | Path | None, mode: str) -> None:
    """An encoder ``lerobot-normals pretrain`` exported saw its inputs normalised one way; the policy must
    normalise the same way. Exports record it (``input_normalization``; older ones, which did not, saw
    ``none``); other checkpoints record nothing and are not checked."""
    if path is None or Path(path).suffix != ".safetensors" or not Path(path).is_file():
        return
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = dict(f.metadata() or {})
    if "method" not in meta:  # not an export of lerobot-normals pretrain
        return
    made = meta.get("input_normalization", "none")
    if made != mode:
        raise ValueError(
            f"{path} was pretrained ({meta['method']}) with input_normalization={made!r} but the policy has "
            f"input_normalization={mode!r}: set --policy.input_normalization={made}, so the encoder sees its "
            "inputs as it learned them, or pretrain it again with the policy's"
        )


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


def feature_map(net: nn.Module, x: Tensor, layer: int) -> Tensor:
    """The output of torchvision ResNet stage ``layer`` (1-4) of ``net``: (N, C, H/2^(layer+1), W/...)."""
    x = net.maxpool(net.relu(net.bn1(net.conv1(x))))
    for stage in (net.layer1, net.layer2, net.layer3, net.layer4)[:layer]:
        x = stage(x)
    return x


class SpatialPool(nn.Module):
    """Spatial-softmax keypoints of one trunk's feature map, projected to the 512-d feature.

    LeRobot's own ``SpatialSoftmax`` (a learnable 1x1 conv to ``keypoints`` maps, then the expected image
    coordinates of each), flattened to 2K values, then Linear + ReLU to ``FEATURE_DIM``, as Diffusion
    Policy's image encoder does. All of it trains; the trunk underneath may stay frozen.
    """

    def __init__(self, map_shape: tuple[int, int, int], keypoints: int):
        super().__init__()
        from lerobot.policies.diffusion.modeling_diffusion import SpatialSoftmax

        self.softmax = SpatialSoftmax(list(map_shape), num_kp=keypoints)
        self.proj = nn.Sequential(nn.Flatten(), nn.Linear(2 * keypoints, FEATURE_DIM), nn.ReLU())

    def forward(self, maps: Tensor) -> Tensor:
        return self.proj(self.softmax(maps))


class VisuoNormalEncoder(nn.Module):
    """The fusion modes: maps (rgb, normals) to one 512-d feature per frame.

    ``encode_frozen`` runs the (possibly frozen, cacheable) ResNets: pooled (N, raw_dim) features for
    ``pooling="avg"``, the (N, C, h, w) maps of stage ``spatial_layer`` (channels of both trunks stacked
    for late fusion) for ``spatial_softmax``. ``fuse`` runs the trainable rest: the spatial pools, then
    the late-fusion MLP (identity for the other modes).
    """

    def __init__(self, config: VisuoNormalConfig, *, load_weights: bool = True):
        super().__init__()
        self.fusion = config.fusion
        self.pooling = config.pooling
        self.spatial_layer = config.spatial_layer

        def weights(path: str | None, source: str) -> dict[str, Tensor] | None:
            if not load_weights or config.encoder_init == "random":
                return None
            if config.encoder_init == "imagenet":
                return _imagenet_state_dict()
            _check_pretrained_normalization(path, config.input_normalization)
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
        # one input normalisation per trunk (no state: checkpoints keep their keys)
        self.input_norms = nn.ModuleDict(
            {
                name: InputNormalization(modality, config.input_normalization)
                for name, modality in (("rgb", "rgb"), ("normal", "normal"), ("fused", "early"))
                if getattr(self, f"{name}_encoder") is not None
            }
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
        self.pools = nn.ModuleList()
        self._map_channels: list[int] = []
        if self.pooling == "spatial_softmax" and self.trunks():
            height, width = _image_size(config)
            for trunk in self.trunks():
                with torch.no_grad():
                    probe = feature_map(
                        trunk, torch.zeros(1, trunk.conv1.in_channels, height, width), self.spatial_layer
                    )
                self._map_channels.append(int(probe.shape[1]))
                self.pools.append(SpatialPool(tuple(probe.shape[1:]), config.spatial_keypoints))
            self._map_hw = tuple(probe.shape[2:])

    def trunks(self) -> list[nn.Module]:
        return [m for m in (self.rgb_encoder, self.normal_encoder, self.fused_encoder) if m is not None]

    @property
    def raw_dim(self) -> int:
        return 2 * FEATURE_DIM if self.fusion == "late" else FEATURE_DIM

    @property
    def raw_shape(self) -> tuple[int, ...]:
        """Shape of one frame's :meth:`encode_frozen` output (what the feature cache stores)."""
        if self.pooling == "avg":
            return (self.raw_dim,)
        return (sum(self._map_channels), *self._map_hw)

    def _run(self, name: str, x: Tensor) -> Tensor:
        net = getattr(self, f"{name}_encoder")
        x = self.input_norms[name](x)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        if self.pooling == "avg":
            return net(x)
        return feature_map(net, x, self.spatial_layer).contiguous()

    @property
    def has_images(self) -> bool:
        """False for fusion ``none`` (the state-only policy): no trunk, no visual token."""
        return self.fusion != "none"

    def encode_frozen(self, rgb: Tensor | None, normals: Tensor | None) -> Tensor:
        """(N, 3, H, W) inputs -> (N, raw_dim) ResNet features (concatenated for late fusion)."""
        if not self.has_images:
            raise RuntimeError("fusion='none' has no image encoder")
        if self.fusion == "rgb":
            return self._run("rgb", rgb)
        if self.fusion == "normal":
            return self._run("normal", normals)
        if self.fusion == "early":
            return self._run("fused", torch.cat([rgb, normals], dim=1))
        dim = -1 if self.pooling == "avg" else 1  # vectors side by side, or maps channel-stacked
        return torch.cat([self._run("rgb", rgb), self._run("normal", normals)], dim=dim)

    def fuse(self, raw: Tensor) -> Tensor:
        """(..., *raw_shape) frozen features -> (..., FEATURE_DIM): the trainable part of the encoder."""
        if self.pooling != "avg":
            lead = raw.shape[: raw.ndim - 3]
            maps = raw.reshape(-1, *raw.shape[-3:]).float()
            parts = torch.split(maps, self._map_channels, dim=1)
            pooled = torch.cat([pool(part) for pool, part in zip(self.pools, parts, strict=True)], dim=-1)
            raw = pooled.reshape(*lead, pooled.shape[-1])
        return self.fusion_mlp(raw)


def _image_size(config: VisuoNormalConfig) -> tuple[int, int]:
    """(H, W) of the policy's visual inputs (they share one size; validate_features checks it)."""
    keys = [
        k
        for k in (
            config.rgb_key if config.uses_rgb else None,
            config.normal_key if config.uses_normals else None,
        )
        if k
    ]
    for key in keys:
        if key in config.input_features:
            return tuple(int(v) for v in config.input_features[key].shape[-2:])
    raise ValueError(
        f"pooling={config.pooling!r} needs the image size of {keys}; input features: "
        f"{sorted(config.input_features)}"
    )
