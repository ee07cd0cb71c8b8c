"""``lerobot-normals pretrain``: self-supervised pretraining of a ``visuo_normal`` encoder on a dataset.

    lerobot-normals pretrain --dataset.root=data/sim --dataset.repo_id=local/sim --modality=normal \
        --normal_estimator=depth --fovy_deg=60 --steps=2000 --output_dir=outputs/byol_normal

    lerobot-train --policy.type=visuo_normal --policy.fusion=normal --policy.encoder_init=path \
        --policy.normal_encoder_path=outputs/byol_normal/encoder.safetensors ...

``--method``: ``byol`` (two augmented views of a frame: spatial only for normals, with the paper's
blur, spatial and colour for RGB) or ``dynamo`` (windows of consecutive frames, no augmentation; the paper's RGB method).
``--modality``: ``normal``, ``rgb`` or ``early`` (RGB + normals stacked, the early-fusion encoder). Normals are
read from the dataset's ``observation.normal`` feature, or computed with ``--normal_estimator`` when
it has none. See :mod:`lerobot_normals.ssl.pretrain` for what is written and how a killed run resumes.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import draccus

from lerobot_normals.devices import resolve_device
from lerobot_normals.normals.estimators import NormalEstimationSettings
from lerobot_normals.ssl.methods import SSL_METHODS, check_method_options
from lerobot_normals.ssl.pretrain import PretrainSettings
from lerobot_normals.ssl.views import MODALITIES

logger = logging.getLogger("lerobot_normals.pretrain")


@dataclass
class PretrainDatasetOptions:
    # A local dataset root (with any repo_id) or a Hub repo id (downloaded by LeRobot; needs the network).
    repo_id: str | None = None
    root: str | None = None
    # Episodes to read (default: all).
    episodes: list[int] | None = None
    video_backend: str | None = None


@dataclass
class PretrainConfig:
    """Settings of ``lerobot-normals pretrain`` (flags are ``--<field>=<value>``)."""

    dataset: PretrainDatasetOptions = field(default_factory=PretrainDatasetOptions)
    # New directory for the encoder, its settings and log (see --resume).
    output_dir: str | None = None
    # Registered SSL method (byol | dynamo) and the encoder it pretrains: rgb | normal | early.
    method: str = PretrainSettings.method
    modality: str = PretrainSettings.modality
    # Camera: the suffix of observation.images.<camera>; default: the dataset's only RGB camera.
    camera: str | None = None
    # Estimator for normals when the dataset stores none (e.g. depth), its options, and the camera model
    # (3x3 intrinsics at the image resolution with their lens, --camera_model = pinhole | equidistant |
    # opencv_fisheye and --distortion = k1..k4, or a vertical FOV; neither: the camera recorded in the
    # dataset's info.camera, else a 60-degree pinhole is assumed). NormalEstimationSettings' fields, flat
    # under the names users type; normal_estimation() builds and checks the settings object from them.
    normal_estimator: str | None = None
    normal_estimator_options: dict[str, Any] = field(default_factory=dict)
    intrinsics: list[list[float]] | None = None
    fovy_deg: float | None = None
    camera_model: str = "pinhole"
    distortion: list[float] | None = None
    # Estimate normals even where the dataset stores them (as a policy with a live estimator will).
    recompute_normals: bool = False
    # The optimisation (defaults: PretrainSettings'); the clip defaults to the method's own (DynaMo 0.1, BYOL none).
    steps: int = PretrainSettings.steps
    batch_size: int = PretrainSettings.batch_size
    lr: float = PretrainSettings.lr
    weight_decay: float = PretrainSettings.weight_decay
    warmup_steps: int = PretrainSettings.warmup_steps
    grad_clip_norm: float | None = PretrainSettings.grad_clip_norm
    # The method's options, e.g. --method_options='{ema_base: 0.99, augmentation: {crop_scale: [0.5, 1.0]}}'.
    method_options: dict[str, Any] = field(default_factory=dict)
    # Frames kept in memory (evenly spaced over the dataset when it has more).
    max_frames: int | None = 50_000
    num_workers: int = 0
    seed: int = PretrainSettings.seed
    # torch device: cpu, cuda, cuda:N, mps; default (or auto): LeRobot's pick, a GPU where torch sees one
    device: str | None = None
    log_freq: int = 50
    save_freq: int = 500
    # Go on with an interrupted run in --output_dir (same settings).
    resume: bool = False

    def normal_estimation(self) -> NormalEstimationSettings | None:
        """The estimator settings (checked, errors naming these flags); None without ``--normal_estimator``."""
        settings = NormalEstimationSettings(
            estimator=self.normal_estimator or "depth",
            estimator_options=dict(self.normal_estimator_options),
            intrinsics=self.intrinsics,
            fovy_deg=self.fovy_deg,
            camera_model=self.camera_model,
            distortion=self.distortion,
        )
        settings.check(flags=_ESTIMATOR_FLAGS, registry=self.normal_estimator is not None)
        return None if self.normal_estimator is None else settings


# How pretrain's flags spell NormalEstimationSettings' fields.
_ESTIMATOR_FLAGS = {
    "estimator": "--normal_estimator",
    "estimator_options": "--normal_estimator_options",
    "intrinsics": "--intrinsics",
    "fovy_deg": "--fovy_deg",
    "camera_model": "--camera_model",
    "distortion": "--distortion",
}


def _load_dataset(opts: PretrainDatasetOptions) -> Any:
    from lerobot.datasets import LeRobotDataset

    if opts.repo_id is None and opts.root is None:
        raise ValueError(
            "give the dataset with --dataset.root=<local dataset dir> and/or --dataset.repo_id=<hub repo id>"
        )
    repo_id = opts.repo_id or f"local/{Path(opts.root).name}"
    kwargs: dict[str, Any] = {"episodes": opts.episodes}
    if opts.video_backend:
        kwargs["video_backend"] = opts.video_backend
    if opts.root is not None:
        root = Path(opts.root).expanduser().resolve()
        if not (root / "meta" / "info.json").is_file():
            raise ValueError(
                f"--dataset.root={opts.root}: no LeRobot dataset there (missing {root / 'meta' / 'info.json'})"
            )
        return LeRobotDataset(repo_id, root=root, **kwargs)
    try:
        return LeRobotDataset(repo_id, **kwargs)
    except Exception as err:  # the Hub's errors differ by version; name what to do instead
        raise ValueError(
            f"could not load dataset {repo_id!r} from the Hugging Face Hub ({type(err).__name__}: {err}). Offline, "
            f"download it first (`hf download {repo_id} --repo-type dataset --local-dir <dir>`) and pass "
            "--dataset.root=<dir>"
        ) from err


def run(cfg: PretrainConfig) -> Path:
    """Check the config, read the frames and pretrain; return the exported encoder's path."""
    from lerobot_normals.ssl.frames import load_frames
    from lerobot_normals.ssl.pretrain import pretrain

    if cfg.output_dir is None:
        raise ValueError("--output_dir is required: the encoder is written to a new directory")
    if cfg.method not in SSL_METHODS:
        raise ValueError(f"--method={cfg.method}: unknown; registered methods are {sorted(SSL_METHODS)}")
    if cfg.modality not in MODALITIES:
        raise ValueError(f"--modality={cfg.modality}: unknown; valid modalities are {list(MODALITIES)}")
    source = {
        "repo_id": cfg.dataset.repo_id,
        "root": None if cfg.dataset.root is None else str(Path(cfg.dataset.root).resolve()),
        "episodes": cfg.dataset.episodes,
        "camera": cfg.camera,
        "normal_estimator": cfg.normal_estimator,
        "normal_estimator_options": cfg.normal_estimator_options,
        "intrinsics": cfg.intrinsics,
        "fovy_deg": cfg.fovy_deg,
        "recompute_normals": cfg.recompute_normals,
        "max_frames": cfg.max_frames,
    }
    if cfg.camera_model != "pinhole" or cfg.distortion:  # recorded only when set: older runs still resume
        source.update(camera_model=cfg.camera_model, distortion=cfg.distortion)
    settings = PretrainSettings(
        method=cfg.method,
        modality=cfg.modality,
        steps=cfg.steps,
        batch_size=cfg.batch_size,
        lr=cfg.lr,
        weight_decay=cfg.weight_decay,
        warmup_steps=cfg.warmup_steps,
        grad_clip_norm=cfg.grad_clip_norm,
        seed=cfg.seed,
        method_options=dict(cfg.method_options),
        source=source,
    )
    # build the method once first: its options are checked before the frames are read, and its window
    # (consecutive frames per sample) decides which frames to keep
    window = check_method_options(cfg.method, cfg.modality, dict(cfg.method_options)).window
    device = resolve_device(cfg.device or "auto")  # checked before the frames are read, as the rest
    estimation = cfg.normal_estimation()  # checked before the dataset is read
    dataset = _load_dataset(cfg.dataset)
    frames = load_frames(
        dataset,
        cfg.modality,
        cfg.camera,
        estimation=estimation,
        recompute_normals=cfg.recompute_normals,
        max_frames=cfg.max_frames,
        window=window,
        num_workers=cfg.num_workers,
    )
    return pretrain(
        frames,
        settings,
        cfg.output_dir,
        device=device,
        log_freq=cfg.log_freq,
        save_freq=cfg.save_freq,
        resume=cfg.resume,
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``lerobot-normals pretrain``; returns a process exit code."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    argv = list(sys.argv[1:] if argv is None else argv)
    cfg = draccus.parse(PretrainConfig, args=argv)
    from lerobot_normals.normals.estimators import WeightsDownloadError

    try:
        path = run(cfg)
    except (ValueError, FileExistsError, FileNotFoundError, WeightsDownloadError) as err:
        print(f"lerobot-normals pretrain: error: {err}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
