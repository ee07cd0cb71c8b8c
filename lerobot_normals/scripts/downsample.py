"""``lerobot-normals downsample``: a recorded xarm dataset at a lower rate (e.g. 30 Hz -> 6 Hz), deltas composed.

    lerobot-normals downsample --root=data/x30 --output_root=data/x6 --fps=6 [--actions=states]

The work (why a kept frame's action must be composed over the whole new interval, and how the new
dataset is written) is :mod:`lerobot_normals.datasets.downsample`. This module holds the flags and
``main``; like every subcommand they are draccus flags (``--output_root=...``), and bad input exits 2
with one message (:mod:`lerobot_normals.scripts.cli`).
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass

import draccus

from lerobot_normals.datasets.downsample import check_options, downsample_dataset

__all__ = ["DownsampleConfig", "main"]

# The argparse spellings of the earlier version, and what they are called now.
_RENAMED = {
    "--out-root": "--output_root",
    "--repo-id": "--repo_id",
    "--out-repo-id": "--output_repo_id",
    "--max-translation": "--max_translation",
    "--max-rotation": "--max_rotation",
}


@dataclass
class DownsampleConfig:
    """Flags of ``lerobot-normals downsample`` (``--<field>=<value>``)."""

    # source dataset folder (e.g. recorded at 30 Hz); only read
    root: str | None = None
    # new dataset folder (must not exist); written as <output_root>.partial until finalized
    output_root: str | None = None
    # target rate; must divide the source's fps
    fps: int = 6
    # "composed" (the recorded deltas of each interval composed) or "states" (from the measured poses)
    actions: str = "composed"
    # repo ids of the source (default local/<root folder>) and of the new dataset (local/<output folder>)
    repo_id: str | None = None
    output_repo_id: str | None = None
    # warn when a new step exceeds the robot's limit (m, rad)
    max_translation: float | None = None
    max_rotation: float | None = None

    def __post_init__(self) -> None:
        check_options(self.fps, self.actions)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``lerobot-normals downsample``; bad input raises (``cli.main`` exits 2 with its message)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    for arg in argv:
        old = arg.split("=", 1)[0]
        if old in _RENAMED:
            raise ValueError(
                f"{old} is now {_RENAMED[old]}: downsample takes draccus flags like every lerobot-normals "
                f"subcommand ({', '.join(_RENAMED.values())})"
            )
    cfg = draccus.parse(config_class=DownsampleConfig, args=argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    downsample_dataset(
        cfg.root,
        cfg.output_root,
        fps=cfg.fps,
        actions=cfg.actions,
        repo_id=cfg.repo_id,
        output_repo_id=cfg.output_repo_id,
        max_translation=cfg.max_translation,
        max_rotation=cfg.max_rotation,
    )
    return 0


if __name__ == "__main__":
    from lerobot_normals.scripts.cli import main as cli_main

    raise SystemExit(cli_main(["downsample", *sys.argv[1:]]))
