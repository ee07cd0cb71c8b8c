"""Green-screen keying quality and augmentation throughput at 128x128 on the CPU, against baselines
from the same run.

    MUJOCO_GL=egl python benchmarks/bench_greenscreen.py [--frames 256] [--threads 1] [--physical 48]

Quality first: background IoU against the true mask of the default keyer (key estimated per frame,
luminance-normalised chroma) beside the old default (``ChromaKeyConfig.studio()``: fixed (0, 177, 64),
absolute CbCr) on the same frames: 16 sim renders, and ``--physical`` procedural frames of a physical
screen (``augment/realscreen.py``: uneven light, arm shadows, six greens, spill, blur, noise, JPEG),
overall and per green; then the matte's stability over 8 episodes (static pixels whose matte agrees
between consecutive frames), and the green fringe before/after spill clamping on the sim renders.

Measures augmented frames/s (chroma key + spill + procedural background + composite, p=1) two ways:
per frame (how the ``GreenScreen`` image transform runs inside a DataLoader worker) and per batch of 32
(how the ``greenscreen_augment`` step runs on a collated batch). Baselines on the same frames:
torchvision ColorJitter (LeRobot's default kind of image augmentation) and PNG decoding of a frame
(the cost of loading an image-stored frame), and the same augmenter with the studio keyer (what the
per-frame key estimate costs). Prints frames/s and the ratios. One torch thread by default, like one
DataLoader worker.
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np
import torch
from torchvision.transforms import v2

from lerobot_normals.augment import BackgroundSource, ChromaKeyConfig, ChromaKeyer, GreenScreenAugmenter
from lerobot_normals.augment.realscreen import SCREEN_GREENS, physical_screen_episode, physical_screen_set
from lerobot_normals.augment.scene import GreenScreenScene

KEYERS = {"default": ChromaKeyConfig(), "old default (studio)": ChromaKeyConfig.studio()}


def _rate(fn, n_frames: int, repeats: int = 3) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n_frames / best


class _Grey(BackgroundSource):
    def sample(self, n, height, width, generator):
        return torch.full((n, 3, height, width), 0.5)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def _keying(name: str, frames, groups: dict[str, list[int]] | None = None) -> None:
    """Background IoU of each keyer on the same frames: mean, min, frames < 0.85, frames without key."""
    print(f"background IoU vs true mask, {name} ({len(frames)} frames):")
    for label, cfg in KEYERS.items():
        keyer = ChromaKeyer(cfg)
        res = [keyer.matte_np(f.rgb) for f in frames]
        ious = np.array([_iou(a > 0.5, f.background) for (a, _), f in zip(res, frames, strict=True)])
        missing = sum(not found for _, found in res)
        print(
            f"  {label:<22} mean {ious.mean():.4f}  min {ious.min():.4f}  "
            f"< 0.85: {int((ious < 0.85).sum())}  no key found: {missing}"
        )
        for group, idx in (groups or {}).items():
            print(f"    {group:<20} mean {ious[idx].mean():.4f}  min {ious[idx].min():.4f}")


def _stability(n_episodes: int = 8, n_frames: int = 6) -> None:
    """Static pixels whose matte (alpha > 0.5) agrees between consecutive frames of an episode."""
    keyer = ChromaKeyer()
    agree = []
    for seed in range(n_episodes):
        frames, moving = physical_screen_episode(seed, n_frames)
        mattes = [keyer.matte_np(f.rgb)[0] > 0.5 for f in frames]
        for t in range(n_frames - 1):
            static = ~(moving[t] | moving[t + 1])
            agree.append(float((mattes[t] == mattes[t + 1])[static].mean()))
    print(
        f"matte stability, default keyer, {n_episodes} episodes x {n_frames} frames (moving object, "
        f"independent noise): static pixels agreeing between consecutive frames: mean {np.mean(agree):.4f}, "
        f"min {np.min(agree):.4f}"
    )


def _matte_cost(frames, rounds: int = 7) -> None:
    """ms per frame of the matte alone, default vs studio keyer, alternating A/B rounds (best of each):
    on a shared machine the load moves between runs, and alternation exposes both keyers to it alike."""
    rgb = [f.rgb for f in frames]
    best = dict.fromkeys(KEYERS, float("inf"))
    keyers = {label: ChromaKeyer(cfg) for label, cfg in KEYERS.items()}
    for _ in range(rounds):
        for label, keyer in keyers.items():
            t0 = time.perf_counter()
            for f in rgb:
                keyer.matte_np(f)
            best[label] = min(best[label], (time.perf_counter() - t0) / len(rgb))
    d, s = best["default"], best["old default (studio)"]
    print(
        f"matte alone, 128x128, ms/frame (best of {rounds} alternating rounds over {len(rgb)} physical frames): "
        f"default {1000 * d:.3f}, old default (studio) {1000 * s:.3f}, ratio {d / s:.2f}x the time"
    )


def _quality(views) -> None:
    """Keyer IoU against the true mask, and the green fringe (G - max(R, B)) in a 2 px band."""
    excess = {"render": [], "no spill clamp": [], "spill clamp": []}
    kernel = np.ones((5, 5), np.uint8)
    for v in views:
        band = (cv2.dilate(v.background.astype(np.uint8), kernel) > 0) & ~v.background
        for name, img in (
            ("render", v.rgb),
            (
                "no spill clamp",
                GreenScreenAugmenter(
                    1.0, backgrounds=_Grey(), key_config=ChromaKeyConfig(spill=False)
                ).apply_np(v.rgb),
            ),
            ("spill clamp", GreenScreenAugmenter(1.0, backgrounds=_Grey()).apply_np(v.rgb)),
        ):
            f = img.astype(np.float32)
            excess[name].append(np.maximum(f[..., 1] - np.maximum(f[..., 0], f[..., 2]), 0)[band].mean())
    print("mean green excess G-max(R,B) (0-255) in the 2 px foreground band, composited on grey:")
    for name, vals in excess.items():
        print(f"  {name:<16} {np.mean(vals):6.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--physical", type=int, default=48, help="procedural physical-screen frames")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    print(f"load average at start: {os.getloadavg()[0]:.2f} (1 min)")

    with GreenScreenScene(128, 128) as scene:
        views = [scene.render(cam, seed=s) for cam in ("front", "wrist") for s in range(8)]
    rgb = [v.rgb for v in views]
    _keying("sim renders", views)
    physical = physical_screen_set(args.physical)
    by_green = {
        str(g): list(range(i, len(physical), len(SCREEN_GREENS))) for i, g in enumerate(SCREEN_GREENS)
    }
    _keying("physical-screen frames", physical, by_green)
    _stability()
    _quality(views)
    _matte_cost(physical[:16])
    frames_u8 = np.stack([rgb[i % len(rgb)] for i in range(args.frames)])
    x = torch.from_numpy(frames_u8).permute(0, 3, 1, 2).float() / 255.0
    pngs = [cv2.imencode(".png", f)[1] for f in frames_u8]
    n = len(x)

    aug = GreenScreenAugmenter(1.0, backgrounds="procedural")
    studio = GreenScreenAugmenter(1.0, backgrounds="procedural", key_config=ChromaKeyConfig.studio())
    jitter = v2.ColorJitter(brightness=0.3, contrast=0.3, saturation=0.3, hue=0.05)

    # each timed function draws the same backgrounds (procedural families differ in cost)
    def aug_per_frame():
        gen = torch.Generator().manual_seed(0)
        for i in range(n):
            aug(x[i : i + 1], generator=gen)

    def aug_batched():
        gen = torch.Generator().manual_seed(0)
        for s in range(0, n, 32):
            aug(x[s : s + 32], generator=gen)

    def studio_per_frame():
        gen = torch.Generator().manual_seed(0)
        for i in range(n):
            studio(x[i : i + 1], generator=gen)

    def jitter_per_frame():
        for i in range(n):
            jitter(x[i])

    def png_decode():
        for b in pngs:
            cv2.imdecode(b, cv2.IMREAD_COLOR)

    rows = {
        "greenscreen, per frame": _rate(aug_per_frame, n),
        "greenscreen, batch 32": _rate(aug_batched, n),
        "greenscreen, studio keyer, per frame": _rate(studio_per_frame, n),
        "ColorJitter, per frame (baseline)": _rate(jitter_per_frame, n),
        "PNG decode, per frame (baseline)": _rate(png_decode, n),
    }
    print(f"128x128 RGB, {n} frames, torch threads={args.threads}, {torch.get_num_threads()} used")
    for name, fps in rows.items():
        print(f"  {name:<36} {fps:9.0f} frames/s  ({1000 / fps:.2f} ms/frame)")
    gs, gsb = rows["greenscreen, per frame"], rows["greenscreen, batch 32"]
    cj, png = rows["ColorJitter, per frame (baseline)"], rows["PNG decode, per frame (baseline)"]
    print(f"ratio greenscreen/ColorJitter (per frame): {gs / cj:.2f}x the throughput")
    print(f"ratio greenscreen/PNG decode  (per frame): {gs / png:.2f}x the throughput")
    print(f"ratio batch-32/per-frame greenscreen:      {gsb / gs:.2f}x")
    print(
        f"ratio default/studio keyer (per frame):    {gs / rows['greenscreen, studio keyer, per frame']:.2f}x"
    )


if __name__ == "__main__":
    main()
