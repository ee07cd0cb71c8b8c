"""Green-screen augmentation throughput at 128x128 on the CPU, against baselines from the same run.

    MUJOCO_GL=egl python benchmarks/bench_greenscreen.py [--frames 256] [--threads 1]

Measures augmented frames/s (chroma key + spill + procedural background + composite, p=1) two ways:
per frame (how the ``GreenScreen`` image transform runs inside a DataLoader worker) and per batch of 32
(how the ``greenscreen_augment`` step runs on a collated batch). Baselines on the same frames:
torchvision ColorJitter (LeRobot's default kind of image augmentation) and PNG decoding of a frame
(the cost of loading an image-stored frame). Prints frames/s and the ratios, and first the keyer's
quality on the sim renders (IoU against the true mask, green fringe before/after spill clamping). One torch thread by
default, like one DataLoader worker.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import torch
from torchvision.transforms import v2

from lerobot_normals.augment import BackgroundSource, ChromaKeyConfig, ChromaKeyer, GreenScreenAugmenter
from lerobot_normals.augment.scene import GreenScreenScene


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


def _quality(views) -> None:
    """Keyer IoU against the true mask, and the green fringe (G - max(R, B)) in a 2 px band."""
    keyer = ChromaKeyer()
    ious, excess = [], {"render": [], "no spill clamp": [], "spill clamp": []}
    kernel = np.ones((5, 5), np.uint8)
    for v in views:
        alpha, _ = keyer.matte_np(v.rgb)
        m = alpha > 0.5
        ious.append((m & v.background).sum() / (m | v.background).sum())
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
    print(
        f"keyer IoU vs true background mask over {len(views)} sim renders: mean {np.mean(ious):.4f}, min {np.min(ious):.4f}"
    )
    print("mean green excess G-max(R,B) (0-255) in the 2 px foreground band, composited on grey:")
    for name, vals in excess.items():
        print(f"  {name:<16} {np.mean(vals):6.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)

    with GreenScreenScene(128, 128) as scene:
        views = [scene.render(cam, seed=s) for cam in ("front", "wrist") for s in range(8)]
    rgb = [v.rgb for v in views]
    _quality(views)
    frames_u8 = np.stack([rgb[i % len(rgb)] for i in range(args.frames)])
    x = torch.from_numpy(frames_u8).permute(0, 3, 1, 2).float() / 255.0
    pngs = [cv2.imencode(".png", f)[1] for f in frames_u8]
    n = len(x)

    aug = GreenScreenAugmenter(1.0, backgrounds="procedural")
    gen = torch.Generator().manual_seed(0)
    jitter = v2.ColorJitter(brightness=0.3, contrast=0.3, saturation=0.3, hue=0.05)

    def aug_per_frame():
        for i in range(n):
            aug(x[i : i + 1], generator=gen)

    def aug_batched():
        for s in range(0, n, 32):
            aug(x[s : s + 32], generator=gen)

    def jitter_per_frame():
        for i in range(n):
            jitter(x[i])

    def png_decode():
        for b in pngs:
            cv2.imdecode(b, cv2.IMREAD_COLOR)

    rows = {
        "greenscreen, per frame": _rate(aug_per_frame, n),
        "greenscreen, batch 32": _rate(aug_batched, n),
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


if __name__ == "__main__":
    main()
