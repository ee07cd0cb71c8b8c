"""``lerobot-normals augment``: write a green-screen-augmented COPY of a LeRobotDataset.

For inspection and Hub upload; training itself should augment on the fly (``greenscreen_augment``).

    lerobot-normals augment --root=data/xarm_gs --output_root=data/xarm_gs_aug --camera=wrist \\
        --backgrounds=procedural --seed=0 [--p=1.0] [--mask_key=observation.mask.wrist] [--push_to_hub=true]

The work (what is written, and how a killed run resumes to the same bytes while ``output_root`` only
ever holds a complete dataset) is :mod:`lerobot_normals.datasets.greenscreen`, on the derived-dataset
machinery of :mod:`lerobot_normals.datasets.derived`. This module holds the flags and ``main``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

from lerobot_normals.datasets.greenscreen import AugmentOptions, augment_dataset, preview_augmentation

__all__ = ["AugmentConfig", "augment_dataset", "main"]


@dataclass
class AugmentConfig(AugmentOptions):
    """Flags of ``lerobot-normals augment``: the copy's options (:class:`AugmentOptions`), the upload and
    ``--preview`` (a contact sheet of the keying instead of the copy)."""

    repo_id: str | None = None  # repo id of the copy (for --push_to_hub); default "<source repo>_greenscreen"
    push_to_hub: bool = False
    private: bool = False
    preview: int = 0  # N > 0: write a contact sheet of N frames to <output_root>.preview.png, no dataset


def main(argv: list[str] | None = None) -> int:
    import draccus

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    cfg = draccus.parse(config_class=AugmentConfig, args=argv)
    if cfg.preview:  # the keying of a few frames as a PNG, instead of the copy (augment/preview.py)
        out = preview_augmentation(cfg, cfg.preview)
        print(f"preview contact sheet written to {out}; no dataset was written")
        return 0
    out = augment_dataset(cfg)
    print(f"augmented copy written to {out}")
    if cfg.push_to_hub:
        from lerobot.datasets import LeRobotDataset

        src_repo = json.loads((Path(cfg.root) / "meta" / "info.json").read_text()).get("repo_id")
        repo_id = cfg.repo_id or f"{src_repo or Path(cfg.root).name}_greenscreen"
        LeRobotDataset(repo_id, root=out).push_to_hub(
            private=cfg.private, tags=["lerobot-normals", "greenscreen"]
        )
        print(f"pushed to https://huggingface.co/datasets/{repo_id}")
    return 0
