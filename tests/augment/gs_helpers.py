"""Helpers shared by the green-screen tests (masks, fringe band, IoU)."""

from __future__ import annotations

import cv2
import numpy as np
import torch


def to_batch(rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0


def boundary_band(background: np.ndarray, radius: int = 2) -> np.ndarray:
    """Foreground pixels within ``radius`` of the true background: where a green fringe would show."""
    kernel = np.ones((2 * radius + 1,) * 2, np.uint8)
    near_bg = cv2.dilate(background.astype(np.uint8), kernel) > 0
    return near_bg & ~background


def green_excess(rgb: np.ndarray) -> np.ndarray:
    """G - max(R, B), clipped at 0, on the 0-255 scale."""
    f = rgb.astype(np.float32)
    return np.maximum(f[..., 1] - np.maximum(f[..., 0], f[..., 2]), 0.0)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))
