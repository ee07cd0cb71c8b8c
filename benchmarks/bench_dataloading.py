"""Dataloading of a study-shaped dataset with LeRobot's reader against ``fast_delta_queries``, same run.

    .venv/bin/python benchmarks/bench_dataloading.py [--frames 600] [--size 64] [--batches 30]

Builds a dataset shaped like the study's demos (RGB, depth and normal PNG images at ``--size`` px,
state and action, 6 Hz, 10-action chunks as ``visuo_normal`` trains on) in a temporary directory,
then times ``dataset[i]`` in the main process and batches of 16 through a DataLoader with 2 spawned
workers (what ``lerobot-train`` runs), once with LeRobot's own reader and once with
:func:`lerobot_normals.lerobot_patches.fast_delta_queries`, and checks the samples are identical.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

CHUNK = 10
FPS = 6


def build(root: Path, frames: int, size: int) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    img = ["height", "width", "channels"]
    features = {
        "observation.images.wrist": {"dtype": "image", "shape": (size, size, 3), "names": img},
        "observation.images.wrist_depth": {
            "dtype": "image",
            "shape": (size, size, 1),
            "names": img,
            "info": {"is_depth_map": True},
        },
        "observation.normal": {"dtype": "image", "shape": (size, size, 3), "names": img},
        "observation.state": {"dtype": "float32", "shape": (7,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
    }
    ds = LeRobotDataset.create("bench/dataloading", fps=FPS, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    per_episode = 30
    for start in range(0, frames, per_episode):
        for _ in range(min(per_episode, frames - start)):
            ds.add_frame(
                {
                    "observation.images.wrist": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
                    "observation.images.wrist_depth": rng.integers(100, 400, (size, size, 1)).astype(
                        np.uint16
                    ),
                    "observation.normal": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
                    "observation.state": rng.normal(size=7).astype(np.float32),
                    "action": rng.normal(size=7).astype(np.float32),
                    "task": "t",
                }
            )
        ds.save_episode()
    ds.finalize()


def measure(root: Path, batches: int, fast: bool) -> tuple[float, float, list[dict]]:
    """(ms per item in the main process, ms per batch of 16 with 2 spawned workers, the first 20 items)."""
    from lerobot.datasets import lerobot_dataset

    from lerobot_normals import lerobot_patches

    original = lerobot_dataset.DatasetReader
    if fast:
        lerobot_patches.fast_delta_queries()
    try:
        ds = lerobot_dataset.LeRobotDataset(
            "bench/dataloading", root=root, delta_timestamps={"action": [k / FPS for k in range(CHUNK)]}
        )
        items = [ds[i] for i in range(20)]
        t = time.perf_counter()
        for i in range(60):
            ds[(i * 7) % len(ds)]
        per_item = (time.perf_counter() - t) / 60 * 1000
        loader = torch.utils.data.DataLoader(
            ds, batch_size=16, shuffle=True, num_workers=2, multiprocessing_context="spawn"
        )
        it = iter(loader)
        next(it)  # workers started
        t = time.perf_counter()
        for _ in range(batches):
            next(it)
        per_batch = (time.perf_counter() - t) / batches * 1000
        del it, loader
    finally:
        lerobot_dataset.DatasetReader = original
    return per_item, per_batch, items


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--batches", type=int, default=30)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        build(root, args.frames, args.size)
        base_item, base_batch, base_items = measure(root, args.batches, fast=False)
        fast_item, fast_batch, fast_items = measure(root, args.batches, fast=True)
    same = all(
        torch.equal(a[k], b[k]) if isinstance(a[k], torch.Tensor) else a[k] == b[k]
        for a, b in zip(base_items, fast_items, strict=True)
        for k in a
    )
    print(f"{args.frames} frames, {args.size} px RGB + depth + normal PNG, {CHUNK}-action chunks")
    print(f"{'reader':<22}{'ms / item':>12}{'ms / batch of 16, 2 workers':>30}")
    print(f"{'LeRobot (baseline)':<22}{base_item:>12.1f}{base_batch:>30.1f}")
    print(f"{'fast_delta_queries':<22}{fast_item:>12.1f}{fast_batch:>30.1f}")
    print(
        f"speed-up: {base_item / fast_item:.2f}x per item, {base_batch / fast_batch:.2f}x per batch; samples identical: {same}"
    )
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main()
