"""Make docs/images/greenscreen.png: original / keyed mask / three new backgrounds / unchanged normals.

    MUJOCO_GL=egl python examples/make_greenscreen_figure.py [--out docs/images/greenscreen.png]

The scene is the MuJoCo green-screen scene in lerobot_normals.augment.scene. Normals come from the
rendered depth (lerobot_normals.normals.depth_to_normals), which the augmentation never touches,
so the same normal map stands beside every background.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch

from lerobot_normals.augment import ChromaKeyer, GreenScreenAugmenter
from lerobot_normals.augment.scene import GreenScreenScene
from lerobot_normals.normals import depth_to_normals

SIZE = 192
LABELS = ["green-screen render", "keyed mask", "noise", "checkers", "stripes", "normals (unchanged)"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/images/greenscreen.png")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    with GreenScreenScene(SIZE, SIZE) as scene:
        view = scene.render("front", seed=1)
    x = torch.from_numpy(view.rgb).permute(2, 0, 1)[None].float() / 255.0
    alpha, _ = ChromaKeyer().matte(x)
    panels = [view.rgb, (np.repeat(alpha[0, 0].numpy()[..., None], 3, -1) * 255).astype(np.uint8)]
    for i, family in enumerate(("noise", "checkers", "stripes")):
        aug = GreenScreenAugmenter(1.0, backgrounds=family)
        out = aug(x, generator=torch.Generator().manual_seed(args.seed + i)).images[0]
        panels.append((out.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
    normals, valid = depth_to_normals(
        torch.from_numpy(view.depth)[None, None], torch.from_numpy(view.intrinsics)
    )
    vis = ((normals[0].permute(1, 2, 0).numpy() + 1) / 2 * 255).round().astype(np.uint8)
    vis[~valid[0, 0].numpy()] = 0
    panels.append(vis)

    tiles = []
    for img, label in zip(panels, LABELS, strict=True):
        tile = np.full((SIZE + 22, SIZE, 3), 255, np.uint8)
        tile[22:] = img
        cv2.putText(tile, label, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(tile)
    gap = np.full((SIZE + 22, 4, 3), 255, np.uint8)
    row = np.concatenate([t for tile in tiles for t in (tile, gap)][:-1], 1)
    out_path = Path(args.out)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_path), cv2.cvtColor(row, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {out_path} ({out_path.stat().st_size / 1024:.0f} KB)")


if __name__ == "__main__":
    main()
