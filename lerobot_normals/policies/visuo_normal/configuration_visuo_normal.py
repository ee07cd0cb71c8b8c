"""Configuration of the visuo-normal policy (``--policy.type=visuo_normal``).

ResNet-18 encoders over RGB and/or surface normals (fusion ``rgb`` | ``normal`` | ``early`` | ``late``),
features fed to a head chosen by ``head`` (:data:`.heads.HEADS`): ``transformer`` (default), a BAKU-style
causal transformer that predicts action chunks, trained with MSE; or ``vqbet``, LeRobot 0.6's own VQ-BeT
``GPT`` + ``VQBeTHead`` (residual VQ-VAE codes + offsets), trained in two phases as LeRobot's
``VQBeTPolicy`` is.

Head-dependent defaults: the fields whose default is None (``n_obs_steps``, ``chunk_size``,
``n_action_steps``, ``dropout``, ``optimizer_lr``, ``optimizer_weight_decay``) are resolved in
``__post_init__`` from :data:`HEAD_DEFAULTS` for the chosen head: the transformer head keeps the values it
always had; the vqbet head takes DynaMo's Franka Kitchen settings (jeffacce/dynamo_ssl
``eval_configs/train_sim_kitchen.yaml``), not LeRobot's ``VQBeTConfig`` defaults. A value given explicitly
always wins, and the resolved values are what config.json stores, so a saved policy reloads unchanged.

Live normals: when the inputs lack the normal key and ``normal_estimator`` is set, the policy's
``normal_estimation`` step makes the normals from one camera, and the key it reads is whatever the
registered estimator class needs (``ESTIMATOR_REGISTRY[name].requires_depth``): the camera's depth
``observation.images.<camera>_depth`` for ``depth``, its RGB ``observation.images.<camera>`` for the
learned RGB estimators (``dsine``, ``marigold``, any registered later). The derived normal feature
takes its (H, W) from that key (:attr:`VisuoNormalConfig.normal_source_key`), so RGB-only datasets
work with RGB estimators, and a missing input is refused up front naming the key and the fix.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature, PreTrainedConfig
from lerobot.optim import CosineDecayWithWarmupSchedulerConfig

from lerobot_normals.constants import INPUT_NORMALIZATIONS
from lerobot_normals.normals.estimators import (
    ESTIMATOR_REGISTRY,
    NormalEstimationSettings,
    NormalEstimator,
    available_estimators,
)
from lerobot_normals.optim import FusedAdamWConfig

FUSION_MODES = ("rgb", "normal", "early", "late", "none")
HEADS = (
    "transformer",
    "vqbet",
)  # the registered heads (heads.HEADS); listed here so configs load without torch
# Defaults that depend on the head (fields left None are filled from here). transformer: the values the policy
# always had. vqbet: DynaMo's kitchen VQ-BeT (observation window 10, action window 1, no dropout, AdamW
# lr 5.5e-5 / wd 2e-4); LeRobot's VQBeTConfig has 5 / 5 / 0.1 / 1e-4 / 1e-6 instead.
HEAD_DEFAULTS: dict[str, dict[str, Any]] = {
    "transformer": {
        "n_obs_steps": 1,
        "chunk_size": 10,
        "dropout": 0.1,
        "optimizer_lr": 1e-4,
        "optimizer_weight_decay": 1e-4,
    },
    "vqbet": {
        "n_obs_steps": 10,
        "chunk_size": 1,
        "dropout": 0.0,
        "optimizer_lr": 5.5e-5,
        "optimizer_weight_decay": 2e-4,
    },
}
POOLINGS = ("avg", "spatial_softmax")
ENCODER_INITS = ("random", "imagenet", "path")

OBS_IMAGE = "observation.image"
OBS_IMAGES_PREFIX = "observation.images."
OBS_NORMAL = "observation.normal"
DEPTH_SUFFIX = "_depth"
# How the live estimator's settings (NormalEstimationSettings' fields) are spelled on lerobot-train's command line.
NORMAL_ESTIMATOR_FLAGS = {
    "estimator": "--policy.normal_estimator",
    "estimator_options": "--policy.normal_estimator_options",
    "intrinsics": "--policy.normal_estimator_intrinsics",
    "fovy_deg": "--policy.normal_estimator_fovy_deg",
    "camera_model": "--policy.normal_estimator_camera_model",
    "distortion": "--policy.normal_estimator_distortion",
}


def is_normal_key(key: str) -> bool:
    """``observation.normal`` or ``observation.normal.<camera>``."""
    return key == OBS_NORMAL or key.startswith(OBS_NORMAL + ".")


def is_depth_key(key: str) -> bool:
    """LeRobot 0.6 depth cameras: ``observation.images.<camera>_depth``."""
    return key.startswith(OBS_IMAGES_PREFIX) and key.endswith(DEPTH_SUFFIX)


def rgb_camera_keys(features: dict[str, PolicyFeature]) -> list[str]:
    """VISUAL features that are RGB cameras: not depth maps and not normal maps.

    Normal maps are ``observation.normal*`` (not under ``observation.images.``) and the normal images
    ``observation.images.<camera>_normal`` that ``lerobot-normals annotate --normal_image_keys=true`` and
    ``normal_estimation`` with ``image_keys`` add for LeRobot's own image policies.
    """
    from lerobot_normals.transforms import is_normal_image_key  # one definition of the key convention

    return [
        key
        for key, ft in features.items()
        if ft.type is FeatureType.VISUAL
        and (key == OBS_IMAGE or key.startswith(OBS_IMAGES_PREFIX))
        and not is_depth_key(key)
        and not is_normal_image_key(key)
    ]


@PreTrainedConfig.register_subclass("visuo_normal")
@dataclass
class VisuoNormalConfig(PreTrainedConfig):
    """Options of the visuo-normal policy.

    Args:
        head: the action head, one of :data:`HEADS`: ``transformer`` (BAKU-style causal transformer over
            [visual, state, action] tokens, an MSE-trained action chunk) or ``vqbet`` (LeRobot's VQ-BeT
            GPT + residual-VQ head; DynaMo's kitchen settings, the ``vqbet_*`` fields; trained in two
            phases: the VQ-VAE on actions for ``vqbet_n_vqvae_training_steps``, then the policy).
        fusion: ``rgb`` (RGB only), ``normal`` (normals only), ``early`` (RGB and normals stacked into 6
            channels, one ResNet-18 whose first conv takes 6 channels) or ``late`` (one ResNet-18 per
            modality, the two 512-d features joined by a 2-layer MLP) or ``none`` (no image at all: the
            robot state alone drives the head, the blind baseline that says how much a task needs vision).
        camera: suffix of ``observation.images.<camera>``. If that key is absent and the dataset has exactly
            one RGB camera, that one is used. Normals are read from ``observation.normal.<camera>`` or,
            for a single camera, ``observation.normal``.
        encoder_init: ``random`` (the paper's real-world setting), ``imagenet`` (torchvision weights; needs
            them in the torch hub cache when offline) or ``path`` (``rgb_encoder_path`` /
            ``normal_encoder_path``; for ``early`` the fused encoder is read from ``rgb_encoder_path``).
        freeze_encoder: keep encoders frozen and in eval mode (BatchNorm statistics frozen too).
        input_normalization: ``none`` (default: RGB in [0, 1], normals in [-1, 1] reach the trunks as they
            are, as every checkpoint before the option) or ``paper`` (the paper's code: RGB with ImageNet's
            statistics, normals' (n + 1) / 2 encoding with mean (.4583, .5643, .8529), std (.1479, .3041,
            .07)), applied inside the encoders (:class:`.encoders.InputNormalization`), as SSL pretraining
            applies it; an exported pretrained encoder must have been made with the same (checked).
            ``paper`` normalises RGB itself, so it needs ``normalization_mapping['VISUAL']=IDENTITY``.
        channels_last: run frozen encoders in channels-last memory format (faster on a CPU); trained
            encoders stay contiguous, since LeRobot saves their optimizer state with safetensors.
        normal_estimator: registered estimator run live when a frame arrives without normals: ``"depth"``
            reads ``observation.images.<camera>_depth``, RGB estimators (``"dsine"``, ``"marigold"``) read
            ``observation.images.<camera>``; None turns live estimation off. The ``normal_estimator_*``
            fields configure it (its options, depth unit "mm" | "m", vertical FOV, 3x3 intrinsics, and the
            lens: ``normal_estimator_camera_model`` / ``normal_estimator_distortion``). With no intrinsics
            and no FOV, the camera recorded with the training dataset (``info.camera``, which
            ``lerobot-normals generate`` writes) is taken at training time and saved with the policy.
        pooling: how a trunk's last feature map becomes its 512-d feature. ``avg`` (default, the paper's):
            global average pooling, which tells the head little about *where* things are. ``spatial_softmax``
            (robomimic, Diffusion Policy): a learnable 1x1 conv to ``spatial_keypoints`` maps, their
            soft-argmax image coordinates (LeRobot's ``SpatialSoftmax``), then Linear + ReLU to 512, on the
            output of ResNet stage ``spatial_layer`` (1: stride 4, 2: stride 8, 3: stride 16, 4: stride 32;
            a 16x16, 8x8, 4x4 or 2x2 map of a 64 px image). The pooling is trained
            while the trunk stays frozen, so the feature cache stores the frozen feature *maps* (float16).
        feature_cache: cache frozen-encoder features by dataset frame ``index`` during training.
        random_shift_pad: DrQ/BAKU-style random shift (pixels of replicate padding) applied identically to
            RGB and normals during training; 0 = off. Turns the feature cache off.
    """

    # The action head (HEADS): "transformer" (BAKU-style, MSE) or "vqbet" (LeRobot's VQ-BeT head).
    head: str = "transformer"

    # Input / output structure. None = the head's default (HEAD_DEFAULTS; n_action_steps: chunk_size).
    n_obs_steps: int | None = None
    chunk_size: int | None = None
    n_action_steps: int | None = None

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            # Images reach the encoders as float [0, 1]; the processor never normalises normals (see
            # processor); input_normalization="paper" normalises both inside the encoders.
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    # Perception.
    fusion: str = "late"
    camera: str = "wrist"
    encoder_init: str = "random"
    rgb_encoder_path: str | None = None
    normal_encoder_path: str | None = None
    freeze_encoder: bool = True
    # "none" | "paper": the encoders' own input normalisation (saved with the config; see the docstring)
    input_normalization: str = "none"
    late_fusion_hidden_dim: int = 512
    use_state: bool = True
    channels_last: bool = True
    pooling: str = "avg"
    spatial_layer: int = 4
    spatial_keypoints: int = 32

    # Live normal estimation (processor step inserted when set): NormalEstimationSettings' fields under a
    # normal_estimator prefix, flat because that is what users type and what saved configs hold; the settings
    # object (normal_estimation) checks them and resolves the camera.
    normal_estimator: str | None = None
    normal_estimator_options: dict[str, Any] = field(default_factory=dict)
    # Unit of float depth in observation.images.<camera>_depth: "m" for live envs/robots; LeRobot datasets
    # read depth back in "mm" by default, so set "mm" to estimate normals from a dataset while training.
    normal_estimator_depth_unit: str = "m"
    normal_estimator_fovy_deg: float | None = None
    normal_estimator_intrinsics: list[list[float]] | None = None
    # The lens of normal_estimator_intrinsics: "pinhole" | "equidistant" | "opencv_fisheye" (k1..k4 in
    # normal_estimator_distortion); see lerobot_normals.normals.cameras. None = pinhole, or the camera
    # recorded with the dataset when no intrinsics are given.
    normal_estimator_camera_model: str | None = None
    normal_estimator_distortion: list[float] | None = None

    # Augmentation (spatial only; applied to RGB and normals alike).
    random_shift_pad: int = 0
    # Green-screen background replacement of the RGB camera on training batches (normals untouched);
    # 0 = off. Backgrounds: a lerobot_normals.augment background source name, or "folder" + a directory.
    greenscreen_p: float = 0.0
    greenscreen_backgrounds: str = "procedural"
    greenscreen_background_dir: str | None = None

    # Frozen-encoder feature cache.
    feature_cache: bool = True
    feature_cache_verify_every: int = 200

    # Transformer head (BAKU-style causal transformer over [obs, state, action] tokens per step).
    dim_model: int = 256
    n_heads: int = 4
    n_layers: int = 4
    dim_feedforward: int = 1024
    dropout: float | None = None  # both heads' dropout; None = the head's default (0.1 / 0.0 for vqbet)
    action_head_hidden_dim: int = 256

    # VQ-BeT head (head="vqbet"): LeRobot's GPT / VQBeTHead / VqVae read these under VQBeTConfig's names
    # (heads.LeRobotVQBeTSettings maps them). Defaults are DynaMo's kitchen settings; LeRobot's in comments.
    # The GPT is fed the 512-d encoder features directly (gpt_input_dim = the feature size, not a field).
    vqbet_gpt_n_layer: int = 6  # LeRobot 8
    vqbet_gpt_n_head: int = 6  # LeRobot 8
    vqbet_gpt_hidden_dim: int = 120  # LeRobot 512
    vqbet_gpt_output_dim: int = 512  # LeRobot 512 (not among the DynaMo settings checked)
    vqbet_vqvae_n_embed: int = 16  # codes per residual group; LeRobot 16
    vqbet_vqvae_groups: int = 2  # residual quantisers; LeRobot's VqVae fixes 2
    vqbet_vqvae_embedding_dim: int = 512  # LeRobot 256
    vqbet_vqvae_enc_hidden_dim: int = 128  # LeRobot 128
    # Phase 1 length (LeRobot's n_vqvae_training_steps): the VQ-VAE is fitted on action chunks for this many
    # training steps, then frozen (discretised) and the policy loss takes over. DynaMo fits it for 300
    # epochs of its unique action chunks at batch 2048 (~19k steps for 566 demos); LeRobot 20000.
    vqbet_n_vqvae_training_steps: int = 20000
    vqbet_offset_loss_weight: float = 100.0  # LeRobot 10000
    vqbet_primary_code_loss_weight: float = 5.0  # LeRobot 5
    vqbet_secondary_code_loss_weight: float = 0.5  # LeRobot 0.5
    vqbet_softmax_temperature: float = 1.0  # LeRobot 0.1
    vqbet_sequentially_select: bool = False  # LeRobot False
    # The VQ-VAE's own optimizer group (LeRobot's optimizer_vqvae_lr / _weight_decay).
    optimizer_vqvae_lr: float = 1e-3
    optimizer_vqvae_weight_decay: float = 1e-4

    # Inference.
    temporal_ensemble_coeff: float | None = None

    # Training presets.
    optimizer_lr: float | None = None  # None = the head's default (1e-4 / 5.5e-5 for vqbet)
    optimizer_lr_encoder: float = 1e-5
    optimizer_weight_decay: float | None = None  # None = the head's default (1e-4 / 2e-4 for vqbet)
    optimizer_grad_clip_norm: float = 10.0
    scheduler_warmup_steps: int = 0
    scheduler_decay_steps: int = 100_000
    scheduler_decay_lr: float = 1e-6

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            self._resolve_head_defaults()
            self._validate()
        except ValueError as err:
            # lerobot-train's draccus parser replaces this error by "Couldn't instantiate class
            # VisuoNormalConfig using the given arguments"; logged here, the user sees which field and why.
            logging.getLogger(__name__).error("--policy.type=visuo_normal: %s", err)
            raise

    def _resolve_head_defaults(self) -> None:
        """Fill the fields left None with the chosen head's defaults (:data:`HEAD_DEFAULTS`)."""
        if self.head not in HEADS:
            raise ValueError(f"head: expected one of {HEADS}, got {self.head!r}")
        for name, value in HEAD_DEFAULTS[self.head].items():
            if getattr(self, name) is None:
                setattr(self, name, value)
        if self.n_action_steps is None:
            self.n_action_steps = self.chunk_size

    def _validate(self) -> None:
        """Every field's check, each error naming the field and the valid values."""
        if self.head == "vqbet":
            self._validate_vqbet()
        if self.fusion not in FUSION_MODES:
            raise ValueError(f"fusion: expected one of {FUSION_MODES}, got {self.fusion!r}")
        if self.fusion == "none" and not self.use_state:
            raise ValueError(
                "fusion='none' is the state-only (blind) policy and needs use_state=true; with neither images "
                "nor state it would have no input"
            )
        if self.pooling not in POOLINGS:
            raise ValueError(f"pooling: expected one of {POOLINGS}, got {self.pooling!r}")
        if self.spatial_layer not in (1, 2, 3, 4):
            raise ValueError(
                f"spatial_layer: expected 1, 2, 3 or 4 (the ResNet-18 stage whose feature map is pooled), "
                f"got {self.spatial_layer!r}"
            )
        if self.spatial_keypoints < 1:
            raise ValueError(f"spatial_keypoints: expected >= 1, got {self.spatial_keypoints}")
        if self.encoder_init not in ENCODER_INITS:
            raise ValueError(f"encoder_init: expected one of {ENCODER_INITS}, got {self.encoder_init!r}")
        if self.encoder_init == "path":
            needed = []
            if self.fusion in ("rgb", "early", "late") and not self.rgb_encoder_path:
                needed.append("rgb_encoder_path")
            if self.fusion in ("normal", "late") and not self.normal_encoder_path:
                needed.append("normal_encoder_path")
            if needed:
                raise ValueError(f"encoder_init='path' with fusion={self.fusion!r} needs {needed} to be set")
        if self.n_obs_steps < 1:
            raise ValueError(f"n_obs_steps: expected >= 1, got {self.n_obs_steps}")
        if not 1 <= self.n_action_steps <= self.chunk_size:
            raise ValueError(
                f"n_action_steps must be in [1, chunk_size={self.chunk_size}], got {self.n_action_steps}"
            )
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            raise ValueError(
                "temporal_ensemble_coeff needs n_action_steps=1 (the policy is queried every step); "
                f"got n_action_steps={self.n_action_steps}"
            )
        if self.dim_model % self.n_heads:
            raise ValueError(f"dim_model={self.dim_model} must be divisible by n_heads={self.n_heads}")
        if not 0.0 <= self.greenscreen_p <= 1.0:
            raise ValueError(f"greenscreen_p: expected a probability in [0, 1], got {self.greenscreen_p}")
        if self.random_shift_pad < 0:
            raise ValueError(f"random_shift_pad: expected >= 0, got {self.random_shift_pad}")
        # The live estimator's settings: checked by NormalEstimationSettings, as for every estimator user (its
        # name is looked up when the policy is built, normal_estimator_class, so configs load without it).
        self._estimation_settings().check(flags=NORMAL_ESTIMATOR_FLAGS, registry=False)
        visual = self.normalization_mapping.get("VISUAL", NormalizationMode.IDENTITY)
        if visual not in (NormalizationMode.IDENTITY, NormalizationMode.MEAN_STD):
            raise ValueError(
                f"normalization_mapping['VISUAL'] must be IDENTITY or MEAN_STD (RGB only), got {visual}"
            )
        if self.input_normalization not in INPUT_NORMALIZATIONS:
            raise ValueError(
                f"input_normalization: expected one of {INPUT_NORMALIZATIONS}, got {self.input_normalization!r}"
            )
        if self.input_normalization == "paper" and visual is NormalizationMode.MEAN_STD:
            raise ValueError(
                "input_normalization='paper' normalises RGB inside the encoders (ImageNet statistics), and "
                "normalization_mapping['VISUAL']=MEAN_STD would normalise it a second time; set VISUAL to "
                "IDENTITY (the default) or --policy.input_normalization=none"
            )

    def _validate_vqbet(self) -> None:
        if self.vqbet_vqvae_groups != 2:
            raise ValueError(
                f"vqbet_vqvae_groups: LeRobot's VqVae has exactly 2 residual quantisers, got {self.vqbet_vqvae_groups}"
            )
        if self.vqbet_gpt_hidden_dim % self.vqbet_gpt_n_head:
            raise ValueError(
                f"vqbet_gpt_hidden_dim={self.vqbet_gpt_hidden_dim} must be divisible by "
                f"vqbet_gpt_n_head={self.vqbet_gpt_n_head}"
            )
        for name in (
            "vqbet_gpt_n_layer",
            "vqbet_gpt_output_dim",
            "vqbet_vqvae_n_embed",
            "vqbet_vqvae_embedding_dim",
            "vqbet_vqvae_enc_hidden_dim",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if self.vqbet_n_vqvae_training_steps < 1:
            raise ValueError(
                f"vqbet_n_vqvae_training_steps: expected >= 1, got {self.vqbet_n_vqvae_training_steps}"
            )
        if self.vqbet_softmax_temperature <= 0:
            raise ValueError(f"vqbet_softmax_temperature: expected > 0, got {self.vqbet_softmax_temperature}")

    def _estimation_settings(self) -> NormalEstimationSettings:
        return NormalEstimationSettings(
            estimator=self.normal_estimator or "depth",
            estimator_options=dict(self.normal_estimator_options),
            intrinsics=self.normal_estimator_intrinsics,
            fovy_deg=self.normal_estimator_fovy_deg,
            camera_model=self.normal_estimator_camera_model or "pinhole",
            distortion=self.normal_estimator_distortion,
        )

    @property
    def normal_estimation(self) -> NormalEstimationSettings | None:
        """The live estimator's settings, built from the flat ``normal_estimator*`` fields; None when off.

        The fields stay flat (``--policy.normal_estimator=depth``, and every saved config.json holds them
        so); :class:`~lerobot_normals.normals.estimators.NormalEstimationSettings` checks them and resolves
        the camera, as it does for every other user of an estimator.
        """
        return None if self.normal_estimator is None else self._estimation_settings()

    def set_dataset_feature_metadata(self, features: dict[str, dict]) -> None:
        """LeRobot's hook (``make_policy``, before the processors are built): adopt the recorded camera.

        When live estimation is on and neither intrinsics nor a FOV were given, the camera recorded in
        the dataset's feature info for the policy's camera becomes ``normal_estimator_intrinsics`` /
        ``_camera_model`` / ``_distortion``, so the config saved with the checkpoint carries it to
        ``lerobot-eval`` and ``lerobot-rollout``, where no dataset is at hand.
        """
        if self.normal_estimator is None or self.normal_estimator_intrinsics is not None:
            return
        if self.normal_estimator_fovy_deg is not None:
            return
        from lerobot_normals.transforms import recorded_cameras

        camera = recorded_cameras(features).get(self.camera_name or "")
        if camera is None:
            return
        if self.normal_estimator_camera_model not in (None, camera.model):
            raise ValueError(
                f"normal_estimator_camera_model={self.normal_estimator_camera_model!r}, but the dataset records "
                f"camera {self.camera_name!r} as {camera.model!r}; give --policy.normal_estimator_intrinsics too, "
                "or leave the model unset to use the recorded camera"
            )
        self.normal_estimator_intrinsics = [list(row) for row in camera.intrinsics]
        self.normal_estimator_camera_model = camera.model
        self.normal_estimator_distortion = list(camera.distortion) or None

    # ---- feature keys -------------------------------------------------------------------------------

    @property
    def uses_rgb(self) -> bool:
        return self.fusion in ("rgb", "early", "late")

    @property
    def uses_normals(self) -> bool:
        return self.fusion in ("normal", "early", "late")

    @property
    def rgb_key(self) -> str | None:
        """The RGB camera key: ``observation.images.<camera>``, else the only RGB camera there is."""
        cams = rgb_camera_keys(self.input_features)
        wanted = OBS_IMAGES_PREFIX + self.camera
        if wanted in cams:
            return wanted
        if len(cams) == 1:
            return cams[0]
        return None

    @property
    def camera_name(self) -> str | None:
        key = self.rgb_key
        if key is None:
            return self.camera
        return key[len(OBS_IMAGES_PREFIX) :] if key.startswith(OBS_IMAGES_PREFIX) else None

    @property
    def depth_key(self) -> str | None:
        cam = self.camera_name
        return None if cam is None else OBS_IMAGES_PREFIX + cam + DEPTH_SUFFIX

    @property
    def normal_estimator_class(self) -> type[NormalEstimator] | None:
        """The registered class of ``normal_estimator`` (None when live estimation is off).

        Raises a ValueError naming the registered estimators when the name is unknown.
        """
        if self.normal_estimator is None:
            return None
        cls = ESTIMATOR_REGISTRY.get(self.normal_estimator)
        if cls is None:
            raise ValueError(
                f"normal_estimator={self.normal_estimator!r} is not a registered normal estimator; "
                f"registered: {available_estimators()} (register your own with "
                "lerobot_normals.normals.estimators.register_estimator before building the policy)"
            )
        return cls

    @property
    def normal_source_key(self) -> str | None:
        """The observation key the live ``normal_estimator`` reads for the policy's camera.

        The camera's depth (``observation.images.<camera>_depth``) when the estimator class says
        ``requires_depth``, its RGB (``observation.images.<camera>``) otherwise. None when live
        estimation is off or the camera is the legacy ``observation.image`` (no camera name).
        """
        cls = self.normal_estimator_class
        cam = self.camera_name
        if cls is None or cam is None:
            return None
        return self.depth_key if cls.requires_depth else OBS_IMAGES_PREFIX + cam

    @property
    def normal_key(self) -> str:
        """``observation.normal.<camera>`` if declared, else ``observation.normal``."""
        cam = self.camera_name
        if cam is not None and f"{OBS_NORMAL}.{cam}" in self.input_features:
            return f"{OBS_NORMAL}.{cam}"
        return OBS_NORMAL

    @property
    def has_state(self) -> bool:
        return self.use_state and self.robot_state_feature is not None

    def validate_features(self) -> None:
        """Raise a ValueError naming the keys the chosen fusion needs and what the inputs have."""
        have = sorted(self.input_features)
        if self.uses_rgb and self.rgb_key is None:
            cams = rgb_camera_keys(self.input_features)
            raise ValueError(
                f"visuo_normal fusion={self.fusion!r} needs the RGB camera '{OBS_IMAGES_PREFIX}{self.camera}' "
                f"(set --policy.camera=<name>); RGB cameras found: {cams}; input features: {have}"
            )
        if self.uses_normals and self.normal_key not in self.input_features:
            if self.normal_estimator is None:
                raise ValueError(
                    f"visuo_normal fusion={self.fusion!r} needs normals '{self.normal_key}' "
                    f"(or '{OBS_NORMAL}.<camera>'), which the inputs lack; annotate the dataset with "
                    "`lerobot-normals annotate` or estimate them live with --policy.normal_estimator=<name> "
                    f"(registered: {available_estimators()}; 'depth' needs "
                    f"'{OBS_IMAGES_PREFIX}<camera>{DEPTH_SUFFIX}', the others read the RGB camera). "
                    f"Input features: {have}"
                )
            self._validate_normal_source(have)
        if self.action_feature is None:
            raise ValueError(
                f"visuo_normal needs an 'action' output feature; outputs: {sorted(self.output_features)}"
            )
        if self.fusion == "none" and self.robot_state_feature is None:
            raise ValueError(
                f"visuo_normal fusion='none' (state only) needs an 'observation.state' input; input features: {have}"
            )
        for key in ([self.rgb_key] if self.uses_rgb else []) + (
            [self.normal_key] if self.uses_normals and self.normal_key in self.input_features else []
        ):
            shape = tuple(self.input_features[key].shape)
            if len(shape) != 3 or shape[0] != 3:
                raise ValueError(f"{key}: expected a (3, H, W) visual feature, got shape {shape}")

    def _validate_normal_source(self, have: list[str]) -> None:
        """The live estimator's input is declared, is the right kind of image and fits the RGB camera."""
        cls = self.normal_estimator_class
        source = self.normal_source_key
        if source is None:
            raise ValueError(
                f"normal_estimator={self.normal_estimator!r}: live normal estimation needs a camera named "
                f"'{OBS_IMAGES_PREFIX}<camera>', but the policy's camera is {self.rgb_key!r}; rename it with "
                f'--rename_map=\'{{"{self.rgb_key}": "{OBS_IMAGES_PREFIX}{self.camera}"}}\'. '
                f"Input features: {have}"
            )
        if source not in self.input_features:
            if cls.requires_depth:
                fix = (
                    "record the camera's depth (LeRobot 0.6 depth feature), or estimate normals from RGB "
                    f"with an estimator that needs none (--policy.normal_estimator=<one of "
                    f"{[n for n, c in sorted(ESTIMATOR_REGISTRY.items()) if not c.requires_depth]}>)"
                )
                what = "the depth camera"
            else:
                cams = rgb_camera_keys(self.input_features)
                fix = f"choose the camera with --policy.camera=<name>; RGB cameras: {cams}"
                what = "the RGB camera"
            raise ValueError(
                f"normal_estimator={self.normal_estimator!r} reads {what} '{source}' to estimate "
                f"'{self.normal_key}', which the inputs lack; {fix}. Input features: {have}"
            )
        shape = tuple(self.input_features[source].shape)
        channels = 1 if cls.requires_depth else 3
        if len(shape) != 3 or shape[0] != channels:
            raise ValueError(
                f"{source}: normal_estimator={self.normal_estimator!r} expected a ({channels}, H, W) "
                f"{'depth' if cls.requires_depth else 'RGB'} feature, got shape {shape}"
            )
        if self.uses_rgb and self.rgb_key is not None and self.rgb_key != source:
            rgb_hw = tuple(self.input_features[self.rgb_key].shape[-2:])
            if rgb_hw != shape[-2:]:
                raise ValueError(
                    f"fusion={self.fusion!r} pairs each RGB frame with its normals, but {self.rgb_key} is "
                    f"{rgb_hw} (H, W) and {source}, which normal_estimator={self.normal_estimator!r} reads, "
                    f"is {shape[-2:]}; give them the same resolution, or use an RGB estimator"
                )

    # ---- presets -------------------------------------------------------------------------------------

    def get_optimizer_preset(self) -> FusedAdamWConfig:
        """AdamW (fused kernel where torch has one: the head's step dominates with cached encoders)."""
        return FusedAdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig | None:
        if self.scheduler_warmup_steps <= 0:
            return None
        return CosineDecayWithWarmupSchedulerConfig(
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
            peak_lr=self.optimizer_lr,
            decay_lr=self.scheduler_decay_lr,
        )

    @property
    def observation_delta_indices(self) -> list[int] | None:
        return None if self.n_obs_steps == 1 else list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        """transformer: the chunk from now. vqbet: as BeT, every step of the observation window predicts
        its own chunk (LeRobot's VQBeTConfig with n_action_pred_token=1), so the actions run from the
        window's first step to the last step's chunk end."""
        if self.head == "vqbet":
            return list(range(1 - self.n_obs_steps, self.chunk_size))
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
