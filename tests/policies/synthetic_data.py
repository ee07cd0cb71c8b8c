"""Tiny synthetic LeRobot v3 datasets for the visuo_normal policy tests (and the SSL tests).

Each frame shows a bright square whose position drives the action, over a tilted plane whose normal
(stored as a PNG normal image, q = round((n+1)/2*255)) also varies per frame, so both modalities carry
the signal and a policy can learn the mapping.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

N_EPISODES = 2
N_FRAMES = 20
SIZE = 64
STATE_DIM = 3
ACTION_DIM = 2


def _frame(ep: int, t: int, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(rgb uint8 HWC, encoded normals uint8 HWC, state, action) for one synthetic frame."""
    phase = (t / (N_FRAMES - 1)) * 2 * math.pi + ep * 0.7
    cx = 0.5 + 0.3 * math.cos(phase)
    cy = 0.5 + 0.3 * math.sin(phase)
    rgb = np.full((size, size, 3), 40, dtype=np.uint8)
    r = size // 8
    x0, y0 = int(cx * (size - 1)), int(cy * (size - 1))
    rgb[max(0, y0 - r) : y0 + r, max(0, x0 - r) : x0 + r] = (230, 200, 60)
    # A plane tilted with the same phase: unit normal facing the camera (n_z < 0).
    nx, ny = 0.6 * math.cos(phase), 0.6 * math.sin(phase)
    n = np.array([nx, ny, -math.sqrt(max(1e-6, 1 - nx * nx - ny * ny))], dtype=np.float32)
    normals = np.broadcast_to(n, (size, size, 3)).copy()
    normals[: size // 4, : size // 4] = 0.0  # an invalid corner, stored as (0, 0, 0)
    enc = np.round((normals + 1.0) / 2.0 * 255.0).astype(np.uint8)
    enc[: size // 4, : size // 4] = 0
    state = np.array([math.cos(phase), math.sin(phase), ep], dtype=np.float32)
    action = np.array([cx * 2 - 1, cy * 2 - 1], dtype=np.float32)
    return rgb, enc, state, action


def depth_mm(size: int, t: int) -> np.ndarray:
    """A slanted plane 0.4-0.6 m away, uint16 millimetres (H, W, 1); the slant changes with ``t``."""
    ramp = np.linspace(0.0, 1.0, size, dtype=np.float32)
    plane = 400.0 + 200.0 * ((1 - t / N_FRAMES) * ramp[None, :] + (t / N_FRAMES) * ramp[:, None])
    return plane.astype(np.uint16)[..., None]


def make_dataset(
    root: Path,
    *,
    size: int = SIZE,
    camera: str = "wrist",
    with_normals: bool = True,
    normal_key: str = "observation.normal",
    with_depth: bool = False,
    n_episodes: int = N_EPISODES,
    n_frames: int = N_FRAMES,
    extra_cameras: dict[str, int] | None = None,
):
    """Write and finalize a small image-only LeRobotDataset at ``root`` (which must not exist).

    ``extra_cameras`` ({name: size}) adds more RGB cameras (no depth, no normals), each showing the
    main camera's frame resampled to its own size.
    """
    from lerobot.datasets import LeRobotDataset

    image = {"dtype": "image", "shape": (size, size, 3), "names": ["height", "width", "channels"]}
    features = {
        f"observation.images.{camera}": image,
        "observation.state": {"dtype": "float32", "shape": (STATE_DIM,), "names": ["c", "s", "ep"]},
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": ["x", "y"]},
    }
    if with_normals:
        features[normal_key] = dict(image)
    if with_depth:
        features[f"observation.images.{camera}_depth"] = {
            "dtype": "image",
            "shape": (size, size, 1),
            "names": ["height", "width", "channels"],
        }
    extra_cameras = dict(extra_cameras or {})
    for name, extra_size in extra_cameras.items():
        features[f"observation.images.{name}"] = {**image, "shape": (extra_size, extra_size, 3)}
    ds = LeRobotDataset.create(
        repo_id="local/visuo_normal_test", fps=10, features=features, root=root, use_videos=False
    )
    for ep in range(n_episodes):
        for t in range(n_frames):
            rgb, enc, state, action = _frame(ep, t, size)
            frame = {
                f"observation.images.{camera}": rgb,
                "observation.state": state,
                "action": action,
                "task": "reach",
            }
            if with_normals:
                frame[normal_key] = enc
            if with_depth:
                frame[f"observation.images.{camera}_depth"] = depth_mm(size, t)
            for name, extra_size in extra_cameras.items():
                pick = np.arange(extra_size) * size // extra_size  # nearest-neighbour resampling
                frame[f"observation.images.{name}"] = np.ascontiguousarray(rgb[pick][:, pick])
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return LeRobotDataset("local/visuo_normal_test", root=root)
