"""The pretraining loop: a registered SSL method on a :class:`~lerobot_normals.ssl.frames.FrameSet`.

Writes into ``output_dir``:

* ``encoder.safetensors``: the ResNet-18 trunk, keyed like torchvision's ``resnet18`` (no ``fc``),
  with its modality and input channels in the file's metadata. It is what
  ``--policy.encoder_init=path --policy.{rgb,normal}_encoder_path=...`` loads (for early fusion the
  6-channel encoder goes in ``rgb_encoder_path``).
* ``pretrain_config.json`` (the settings, with the method's ``recipe``: :attr:`SSLMethod.recipe`),
  ``log.jsonl`` (loss per logged step).
* ``checkpoint.pt`` while it runs, every ``save_freq`` steps: a killed run resumes from it with the
  same settings and ends with the same weights as an uninterrupted one. It is removed at the end.

Every file is written to a temporary name and moved into place, so a kill never leaves a torn file,
and ``encoder.safetensors`` exists only once training has finished.

Every ``log_freq`` steps a progress line goes to stdout (``step i/N``, loss, elapsed, time left from
this run's mean step time; :func:`lerobot_normals.progress.loop_line`).
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from lerobot_normals.fileio import atomic_write
from lerobot_normals.progress import emit, loop_line
from lerobot_normals.ssl.frames import FrameSet
from lerobot_normals.ssl.methods import SSLMethod, make_ssl_method

__all__ = [
    "PretrainSettings",
    "pretrain",
    "ENCODER_FILE",
    "CONFIG_FILE",
    "CHECKPOINT_FILE",
    "read_encoder_metadata",
]

logger = logging.getLogger(__name__)

ENCODER_FILE = "encoder.safetensors"
CONFIG_FILE = "pretrain_config.json"
CHECKPOINT_FILE = "checkpoint.pt"
LOG_FILE = "log.jsonl"


@dataclass
class PretrainSettings:
    """What determines the result (a resumed run must have the same)."""

    method: str = "byol"
    modality: str = "normal"
    steps: int = 2000
    batch_size: int = 64
    lr: float = 3e-4
    weight_decay: float = 1.5e-6
    warmup_steps: int = 100
    # None: the method's own (DynaMo 0.1, BYOL none)
    grad_clip_norm: float | None = None
    seed: int = 1000
    # keyword options of the method, e.g. {ema_base: 0.99, hidden_dim: 4096, augmentation: {crop_scale: [0.5, 1]}}
    method_options: dict[str, Any] = field(default_factory=dict)
    # the frames: where they came from (recorded, and checked on resume)
    source: dict[str, Any] = field(default_factory=dict)
    # the method's recipe (SSLMethod.recipe); None: this code's. A run recorded without one (recipe 1,
    # before it was recorded) or with another differs from these settings, so it is never resumed as this.
    recipe: int | None = None

    def __post_init__(self) -> None:
        from lerobot_normals.ssl.methods import SSL_METHODS, method_recipe

        if (
            self.method in SSL_METHODS
        ):  # an unknown method is refused where it is built, naming the known ones
            current = method_recipe(self.method)
            if self.recipe is None:
                self.recipe = current
            elif self.recipe != current:
                raise ValueError(
                    f"recipe: {self.method!r} is recipe {current} in this code, not {self.recipe}; an encoder of "
                    "another recipe cannot be made (or resumed) here: leave recipe unset to pretrain this one"
                )
        for name in ("steps", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if self.batch_size < 2:
            raise ValueError(
                f"batch_size: expected >= 2 (the method's batch norm needs two frames), got {self.batch_size}"
            )
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps: expected >= 0, got {self.warmup_steps}")
        if not self.lr > 0:
            raise ValueError(f"lr: expected > 0, got {self.lr}")


def _lr_factor(step: int, warmup: int, total: int) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine decay to 0 at ``total``."""
    if warmup and step < warmup:
        return (step + 1) / warmup
    frac = (step - warmup) / max(total - warmup, 1)
    return 0.5 * (1.0 + math.cos(math.pi * min(frac, 1.0)))


def _truncate_log(path: Path, step: int) -> None:
    if path.is_file():
        kept = [line for line in path.read_text().splitlines() if line and json.loads(line)["step"] <= step]
        atomic_write(path, "".join(line + "\n" for line in kept))


def read_encoder_metadata(path: str | Path) -> dict[str, str]:
    """The metadata of an exported encoder (modality, in_channels, method, ...)."""
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        return dict(f.metadata() or {})


def _prepare(output_dir: Path, settings: PretrainSettings, resume: bool) -> dict | None:
    """Check ``output_dir`` and return the checkpoint to resume from, if any."""
    config_path = output_dir / CONFIG_FILE
    if (output_dir / ENCODER_FILE).is_file():
        raise FileExistsError(
            f"{output_dir / ENCODER_FILE} exists: this pretraining has finished; choose another --output_dir"
        )
    if output_dir.exists() and any(output_dir.iterdir()):
        if not resume:
            raise FileExistsError(
                f"--output_dir={output_dir} exists and is not empty; pass --resume=true to go on "
                "with an interrupted run, or choose another directory"
            )
        if not config_path.is_file():
            raise FileNotFoundError(
                f"--resume=true: {config_path} is missing, so {output_dir} holds no pretraining"
            )
        recorded = json.loads(config_path.read_text())
        if recorded != json.loads(json.dumps(asdict(settings))):
            raise ValueError(
                f"--resume=true: {output_dir} was started with other settings ({recorded}) than now "
                f"({asdict(settings)})"
            )
        ckpt = output_dir / CHECKPOINT_FILE
        return torch.load(ckpt, map_location="cpu", weights_only=True) if ckpt.is_file() else None
    output_dir.mkdir(parents=True, exist_ok=True)
    atomic_write(config_path, json.dumps(asdict(settings), indent=2))
    return None


def pretrain(
    frames: FrameSet,
    settings: PretrainSettings,
    output_dir: str | Path,
    *,
    device: str = "cpu",
    log_freq: int = 50,
    save_freq: int = 500,
    resume: bool = False,
) -> Path:
    """Pretrain ``settings.method`` on ``frames``; return the path of the exported encoder."""
    if frames.modality != settings.modality:
        raise ValueError(
            f"frames hold modality {frames.modality!r}, the settings ask for {settings.modality!r}"
        )
    if len(frames) < 2:
        raise ValueError(f"pretraining needs at least 2 frames, got {len(frames)}")
    output_dir = Path(output_dir)
    state = _prepare(output_dir, settings, resume)
    torch.manual_seed(settings.seed)
    method: SSLMethod = make_ssl_method(settings.method, settings.modality, **settings.method_options).to(
        device
    )
    optimizer = torch.optim.AdamW(
        method.trainable_parameters(), lr=settings.lr, weight_decay=settings.weight_decay
    )
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: _lr_factor(s, settings.warmup_steps, settings.steps)
    )
    generator = torch.Generator().manual_seed(settings.seed)
    step = 0
    if state is not None:
        method.load_state_dict(state["method"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        if state.get("cuda_rng") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda_rng"])
        step = int(state["step"])
        logger.info("resuming %s pretraining at step %d of %d", settings.method, step, settings.steps)
    _truncate_log(output_dir / LOG_FILE, step)  # drop what a killed run logged after its last checkpoint
    batch_size = settings.batch_size
    clip = settings.grad_clip_norm if settings.grad_clip_norm is not None else method.grad_clip_norm
    method.train()
    t0 = time.time()
    first_step = step  # a resumed run's time left counts the steps it ran itself
    log_path = output_dir / LOG_FILE
    while step < settings.steps:
        idx = frames.sample(batch_size, method.window, generator)
        loss = method.loss(frames.batch(idx).to(device))
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"{settings.method} loss is {loss.item()} at step {step + 1}; lower --lr "
                f"(now {settings.lr}) or check the input frames"
            )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if clip is not None:
            torch.nn.utils.clip_grad_norm_(list(method.trainable_parameters()), clip)
        optimizer.step()
        scheduler.step()
        step += 1
        method.after_step(step, settings.steps)
        if step % log_freq == 0 or step == settings.steps:
            entry = {
                "step": step,
                "loss": round(loss.item(), 6),
                "lr": scheduler.get_last_lr()[0],
                "elapsed_s": round(time.time() - t0, 1),
            }
            with open(log_path, "a") as log:
                log.write(json.dumps(entry) + "\n")
            what = f"pretrain {settings.method} {settings.modality}: step"
            detail = f"loss {entry['loss']:.4f}"
            emit(loop_line(what, step, settings.steps, time.time() - t0, detail, started_at=first_step))
        if step % save_freq == 0 and step < settings.steps:
            checkpoint = {
                "method": method.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "generator": generator.get_state(),
                "torch_rng": torch.get_rng_state(),
                "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
                "step": step,
            }
            atomic_write(output_dir / CHECKPOINT_FILE, lambda tmp, obj=checkpoint: torch.save(obj, tmp))
    from safetensors.torch import save_file

    encoder_path = output_dir / ENCODER_FILE
    metadata = {
        "format": "torchvision resnet18 trunk (no fc)",
        "method": settings.method,
        "modality": settings.modality,
        "in_channels": str(method.in_channels),
        "steps": str(settings.steps),
        "recipe": str(settings.recipe),
        "input_normalization": method.input_normalization,
        "input_space": "rgb float [0, 1]; normals float [-1, 1], OpenCV camera frame, invalid 0",
    }
    state = method.encoder_state_dict()
    atomic_write(encoder_path, lambda tmp: save_file(state, str(tmp), metadata=metadata))
    (output_dir / CHECKPOINT_FILE).unlink(missing_ok=True)
    logger.info("wrote %s (%d steps in %.0f s)", encoder_path, settings.steps, time.time() - t0)
    return encoder_path
