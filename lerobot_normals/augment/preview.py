"""A contact sheet of the green-screen keying of a few dataset frames: look at it before training.

Why: the keyer's defaults are measured on procedural frames of physical screens (README), but a
user's screen, light and camera are their own; a mismatch shows at a glance (holes in the matte on
a dark corner, a green object keyed away) and costs a training run when it does not.
``lerobot-normals augment --root=... --output_root=... --preview=8`` calls :func:`write_preview` with
the augmenter the command would use, writes ``<output_root>.preview.png`` and nothing else.

The sheet has one row per frame and camera (camera by camera): the frame, its matte (white = replaced) and the frame
with a new background (drawn from the run's background source with the run's seed, spill clamped,
as the augmenter composites it, with p forced to 1 so every row shows a replacement), and a caption:
dataset index, episode, camera, the fraction of the frame keyed and the key colour used (estimated
per frame unless a fixed ``key_rgb`` is set), or "NO KEY" where the frame would be left unchanged.
Frames are spread evenly from the first to the last, so every part of the recording is seen; tiles
smaller than 128 px are enlarged (nearest neighbour) so they can be judged.
"""

from __future__ import annotations

import copy
from pathlib import Path

import cv2
import numpy as np
import torch

from lerobot_normals.augment.compose import ChromaMask, GreenScreenAugmenter

__all__ = ["frame_indices", "contact_sheet", "preview_frames", "write_preview"]

_MIN_TILE = 128  # px: smaller frames are enlarged by an integer factor up to at least this
_CAPTION = 18  # px: caption strip under each row
_HEADER = ("frame", "matte (white=bg)", "new background")  # ~18 characters fit a 128 px tile


def frame_indices(n_total: int, n: int) -> list[int]:
    """``n`` indices spread evenly over ``range(n_total)``, first and last included (fewer if short)."""
    if n < 1:
        raise ValueError(f"preview: expected a number of frames >= 1, got {n!r}")
    if n_total < 1:
        raise ValueError("preview: the dataset has no frames")
    return sorted({int(round(v)) for v in np.linspace(0, n_total - 1, min(n, n_total))})


def _text(img: np.ndarray, text: str, org: tuple[int, int], colour=(0, 0, 0), scale: float = 0.4) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def contact_sheet(
    frames: np.ndarray,
    alphas: np.ndarray,
    composites: np.ndarray,
    captions: list[str],
    *,
    found: list[bool] | None = None,
    swatches: list[tuple[int, int, int] | None] | None = None,
) -> np.ndarray:
    """uint8 RGB sheet: one row per frame (frame | matte | composite) with a caption strip under it.

    ``frames`` and ``composites`` uint8 (N, H, W, 3), ``alphas`` float (N, H, W) in [0, 1]."""
    n, h, w = frames.shape[:3]
    if not (alphas.shape == (n, h, w) and composites.shape == frames.shape and len(captions) == n):
        raise ValueError(
            f"contact_sheet: frames {frames.shape}, alphas {alphas.shape}, composites {composites.shape} "
            f"and {len(captions)} captions do not agree (expected (N, H, W, 3), (N, H, W), (N, H, W, 3), N)"
        )
    f = max(1, -(-_MIN_TILE // h))
    th, tw = h * f, w * f

    def up(x: np.ndarray) -> np.ndarray:
        return cv2.resize(x, (tw, th), interpolation=cv2.INTER_NEAREST) if f > 1 else x

    gap = 4
    width = 3 * tw + 4 * gap
    header = np.full((_CAPTION + 4, width, 3), 255, np.uint8)
    for j, name in enumerate(_HEADER):
        _text(header, name, (gap + j * (tw + gap), _CAPTION - 2))
    rows = [header]
    for i in range(n):
        row = np.full((th + _CAPTION + gap, width, 3), 255, np.uint8)
        matte = np.repeat(np.clip(np.rint(alphas[i] * 255.0), 0, 255).astype(np.uint8)[..., None], 3, -1)
        for j, tile in enumerate((frames[i], matte, composites[i])):
            row[:th, gap + j * (tw + gap) : gap + j * (tw + gap) + tw] = up(tile)
        x = gap
        if swatches is not None and swatches[i] is not None:
            cv2.rectangle(row, (x, th + 4), (x + 12, th + 15), tuple(int(c) for c in swatches[i]), -1)
            cv2.rectangle(row, (x, th + 4), (x + 12, th + 15), (0, 0, 0), 1)
            x += 16
        ok = True if found is None else bool(found[i])
        _text(row, captions[i], (x, th + 14), (0, 0, 0) if ok else (200, 0, 0))
        rows.append(row)
    return np.concatenate(rows, 0)


def preview_frames(
    augmenter: GreenScreenAugmenter,
    images: torch.Tensor,
    masks: torch.Tensor | None = None,
    *,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(alpha (N, H, W) float, composite (N, H, W, 3) uint8, found (N,) bool) of float (N, 3, H, W)
    frames, as ``augmenter`` makes them but with p = 1 (every frame replaced where a key is found)."""
    always = copy.copy(augmenter)
    always.p = 1.0
    res = always(images, masks, generator=torch.Generator().manual_seed(int(seed)))
    alpha = res.alpha[:, 0].float().numpy()
    comp = (res.images.permute(0, 2, 3, 1) * 255.0).round().clamp(0, 255).to(torch.uint8).numpy()
    return alpha, comp, res.applied.numpy()


def write_preview(
    root: str | Path,
    camera_keys: list[str],
    augmenter: GreenScreenAugmenter,
    n: int,
    path: str | Path,
    *,
    mask_key: str | None = None,
    seed: int = 0,
    repo_id: str = "local/preview",
) -> Path:
    """Write the contact sheet of ``n`` frames of the LeRobotDataset at ``root`` to ``path`` (PNG)."""
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root)
    idx = frame_indices(len(ds), int(n))
    items = [ds[i] for i in idx]
    keyer = augmenter.keyer if isinstance(augmenter.mask_source, ChromaMask) else None
    frames, alphas, comps, captions, found, swatches = [], [], [], [], [], []
    for key in camera_keys:
        images = torch.stack([it[key] for it in items]).float()
        masks = None if mask_key is None else torch.stack([it[mask_key] for it in items])
        alpha, comp, ok = preview_frames(augmenter, images, masks, seed=seed)
        u8 = (images.permute(0, 2, 3, 1) * 255.0).round().clamp(0, 255).to(torch.uint8).numpy()
        cam = key.removeprefix("observation.images.")
        for j, i in enumerate(idx):
            key_rgb = None
            if keyer is not None:
                key_rgb = keyer.config.key_rgb or keyer.estimate_key_rgb(u8[j])
            keyed = f"{(alpha[j] > 0.5).mean():.0%} keyed" if ok[j] else "NO KEY: left unchanged"
            colour = f", key {key_rgb}" if key_rgb is not None else ""
            captions.append(f"#{i} ep {int(items[j]['episode_index'])} {cam}: {keyed}{colour}")
            swatches.append(key_rgb)
        frames.append(u8)
        alphas.append(alpha)
        comps.append(comp)
        found += ok.tolist()
    sheet = contact_sheet(
        np.concatenate(frames),
        np.concatenate(alphas),
        np.concatenate(comps),
        captions,
        found=found,
        swatches=swatches,
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise OSError(f"preview: could not write {path}")
    return path
