"""Frames of one camera of a LeRobotDataset, held in memory for self-supervised pretraining.

Pretraining sees single frames in random order many times over, so they are read once (evenly
spaced over the dataset when it has more than ``max_frames``) and kept as uint8: RGB as it was
stored, normals in the storage encoding (``encode_normals``), 6 bytes a pixel in all. Normals come
from the dataset's ``observation.normal[.<camera>]`` feature when it has one (``lerobot-normals
annotate`` writes it), else from a registered estimator run on the frames, as the policy's live
``normal_estimation`` step would.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from lerobot_normals.normals import decode_normals, encode_normals
from lerobot_normals.normals.estimators import NormalEstimationSettings
from lerobot_normals.ssl.views import modality_channels
from lerobot_normals.transforms import (
    IMAGE_PREFIX,
    NormalEstimationTransform,
    camera_names,
    image_key,
    is_normal_image_key,
)

__all__ = ["FrameSet", "load_frames", "resolve_camera", "normal_feature_key", "select_frames"]

logger = logging.getLogger(__name__)


@dataclass
class FrameSet:
    """uint8 frames (N, 3, H, W): ``rgb`` and/or ``normals`` (encoded), whichever the modality needs."""

    modality: str
    rgb: Tensor | None
    normals: Tensor | None
    #: dataset frame indices the frames were read from (increasing)
    indices: Tensor
    #: episode of each frame (None if not read): windows of consecutive frames never cross episodes
    episodes: Tensor | None = None

    def __len__(self) -> int:
        return int(self.indices.numel())

    @property
    def image_size(self) -> tuple[int, int]:
        ref = self.rgb if self.rgb is not None else self.normals
        return int(ref.shape[-2]), int(ref.shape[-1])

    def window_starts(self, window: int) -> Tensor:
        """Positions ``i`` where frames ``i .. i + window - 1`` are consecutive frames of one episode."""
        if window == 1:
            return torch.arange(len(self))
        if self.episodes is None:
            raise ValueError(
                f"windows of {window} frames need the frames' episode indices; load them with window={window}"
            )
        n = len(self) - window + 1
        if n <= 0:
            return torch.zeros(0, dtype=torch.long)
        consecutive = (self.indices[window - 1 :] - self.indices[:n]) == window - 1
        same_episode = self.episodes[window - 1 :] == self.episodes[:n]
        return torch.nonzero(consecutive & same_episode).flatten()

    def sample(self, n: int, window: int = 1, generator: torch.Generator | None = None) -> Tensor:
        """Random frame positions: (n,) for single frames, (n, window) for windows of consecutive frames."""
        starts = self.window_starts(window)
        if starts.numel() == 0:
            raise ValueError(
                f"no {window} consecutive frames of one episode among the {len(self)} frames read"
            )
        pick = starts[torch.randint(starts.numel(), (n,), generator=generator)]
        return pick if window == 1 else pick[:, None] + torch.arange(window)

    def batch(self, idx: Tensor) -> Tensor:
        """Frames ``idx`` as float (*idx.shape, C, H, W) in the encoder's input space (RGB [0, 1], normals [-1, 1])."""
        parts = []
        if self.rgb is not None:
            parts.append(self.rgb[idx].float() / 255.0)
        if self.normals is not None:
            parts.append(decode_normals(self.normals[idx])[0])
        return torch.cat(parts, dim=-3) if len(parts) > 1 else parts[0]


def select_frames(total: int, max_frames: int | None, window: int = 1) -> Tensor:
    """Dataset indices to read: all, or ``max_frames`` spread evenly; for windows, in runs of consecutive frames."""
    if max_frames is not None and max_frames < 1:
        raise ValueError(f"max_frames: expected >= 1, got {max_frames}")
    if max_frames is None or total <= max_frames:
        return torch.arange(total)
    if window == 1:
        return torch.from_numpy(np.unique(np.linspace(0, total - 1, max_frames).round().astype(np.int64)))
    run = min(max(8 * window, 32), max_frames)
    starts = np.linspace(0, total - run, max(max_frames // run, 1)).round().astype(np.int64)
    return torch.from_numpy(np.unique((starts[:, None] + np.arange(run)).ravel()))


def resolve_camera(features: dict[str, Any], camera: str | None, depth_keys: list[str]) -> str:
    """The camera name to read: ``camera`` if given (checked), else the dataset's only RGB camera.

    RGB cameras are :func:`camera_names`: depth keys and ``observation.images.<cam>_normal`` images are not.
    """
    cameras = camera_names(list(features), depth_keys)
    if camera is not None:
        camera = camera.removeprefix(IMAGE_PREFIX)
        if is_normal_image_key(image_key(camera)):
            raise ValueError(
                f"camera {camera!r}: {image_key(camera)!r} holds normals as an image, not an RGB camera; "
                f"give the camera they were computed from (the dataset's RGB cameras are {cameras})"
            )
        if image_key(camera) not in features:
            raise ValueError(
                f"camera {camera!r}: the dataset has no feature {image_key(camera)!r}; "
                f"its RGB cameras are {cameras}"
            )
        return camera
    if len(cameras) != 1:
        raise ValueError(f"the dataset has {len(cameras)} RGB cameras {cameras}; choose one with --camera")
    return cameras[0]


def normal_feature_key(features: dict[str, Any], camera: str, n_cameras: int) -> str | None:
    """The dataset's stored normal key for ``camera``, if it has one."""
    for key in (f"observation.normal.{camera}", "observation.normal" if n_cameras == 1 else None):
        if key is not None and key in features:
            return key
    return None


def _as_uint8(images: Tensor, key: str) -> Tensor:
    if images.dtype == torch.uint8:
        return images
    if not images.is_floating_point() or images.numel() and (images.min() < 0 or images.max() > 1):
        raise ValueError(
            f"{key}: expected float images in [0, 1] (LeRobot's layout) or uint8, got {images.dtype} "
            f"in [{images.min().item():.3f}, {images.max().item():.3f}]"
        )
    return torch.round(images * 255.0).to(torch.uint8)


def load_frames(
    dataset: Any,
    modality: str,
    camera: str | None = None,
    *,
    estimation: NormalEstimationSettings | None = None,
    recompute_normals: bool = False,
    max_frames: int | None = None,
    window: int = 1,
    batch_size: int = 64,
    num_workers: int = 0,
) -> FrameSet:
    """Read the frames ``modality`` needs from a ``LeRobotDataset`` (or anything with its ``meta`` and items).

    Normals: the stored feature if there is one (unless ``recompute_normals``); otherwise ``estimation``
    (:class:`~lerobot_normals.normals.estimators.NormalEstimationSettings`: the estimator, e.g. ``depth``,
    and the camera's intrinsics with their lens or a FOV; neither: the camera recorded in the dataset's
    feature info) is required and run on each batch of frames. Recompute them when the policy will
    estimate its own live, so both see the same normals.
    ``window`` > 1 (methods that learn from consecutive frames) keeps runs of consecutive frames when
    subsampling to ``max_frames`` and reads each frame's episode.
    """
    n_rgb, n_normal = modality_channels(modality)
    meta = dataset.meta
    features = meta.features
    depth_keys = list(getattr(meta, "depth_keys", []) or [])
    camera = resolve_camera(features, camera, depth_keys)
    n_cameras = len(camera_names(list(features), depth_keys))
    if recompute_normals and estimation is None:
        raise ValueError(
            "recompute_normals needs an estimator to recompute them with (e.g. --normal_estimator=depth)"
        )
    stored_normals = (
        normal_feature_key(features, camera, n_cameras) if n_normal and not recompute_normals else None
    )
    annotate = None
    if n_normal and stored_normals is None:
        if estimation is None:
            raise ValueError(
                f"modality {modality!r} needs normals, and the dataset has no 'observation.normal' feature for "
                f"camera {camera!r}; add them with `lerobot-normals annotate`, or name an estimator to compute "
                "them while reading (e.g. --normal_estimator=depth with the camera's --intrinsics)"
            )
        annotate = NormalEstimationTransform.from_settings(
            dataset, estimation, cameras=[camera], overwrite=True
        )
        annotate.annotator.estimator.load()  # missing learned weights fail before any frame is read
        out_key = annotate.normal_keys[0]
    total = len(dataset)
    if total == 0:
        raise ValueError("the dataset has no frames")
    if window < 1:
        raise ValueError(f"window: expected >= 1, got {window}")
    indices = select_frames(total, max_frames, window)
    loader = torch.utils.data.DataLoader(
        torch.utils.data.Subset(dataset, indices.tolist()),
        batch_size=batch_size,
        shuffle=False,
        num_workers=num_workers,
    )
    rgb_parts, normal_parts, episode_parts = [], [], []
    rgb_key = image_key(camera)
    for batch in loader:
        if window > 1:
            if "episode_index" not in batch:
                raise ValueError(
                    f"windows of {window} frames need each frame's 'episode_index', which the dataset "
                    "items do not have"
                )
            episode_parts.append(torch.as_tensor(batch["episode_index"]).flatten())
        if n_rgb:
            rgb_parts.append(_as_uint8(batch[rgb_key], rgb_key))
        if n_normal:
            if annotate is not None:
                normals = annotate(batch)[out_key]
                if not torch.isfinite(normals).all():
                    raise ValueError(
                        f"estimator {estimation.estimator!r} gave non-finite normals for camera {camera!r}"
                    )
                normal_parts.append(encode_normals(normals))
            else:
                normal_parts.append(_as_uint8(batch[stored_normals], stored_normals))
    frames = FrameSet(
        modality=modality,
        rgb=torch.cat(rgb_parts) if rgb_parts else None,
        normals=torch.cat(normal_parts) if normal_parts else None,
        indices=indices,
        episodes=torch.cat(episode_parts) if episode_parts else None,
    )
    logger.info(
        "read %d frames of camera %r (%s) at %dx%d", len(frames), camera, modality, *frames.image_size
    )
    return frames
