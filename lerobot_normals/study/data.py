"""Data step: scripted-expert demos of one task and appearance, via ``lerobot-normals generate``.

RGB is stored as PNG images rather than AV1 video (``--video=false``): lossless, so the policy trains
on exactly the pixels the env renders at eval time, and much faster to read on CPU than seeking video.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

from lerobot_normals.envs.xarm_insertion.fisheye import DEPTH_CONVENTION, LEGACY_DEPTH_CONVENTION
from lerobot_normals.geometry.pose import STATE_CONVENTION
from lerobot_normals.study.grid import PLACEMENTS, dataset_dir
from lerobot_normals.study.markers import is_done, read_marker, write_marker
from lerobot_normals.study.subproc import python_module_cmd, run_logged

__all__ = ["ensure_dataset"]

logger = logging.getLogger(__name__)


def _placement_flags(placement: str) -> list[str]:
    """``generate`` flags of the demos' fixture placement (the env's default range left implicit)."""
    where = PLACEMENTS[placement]
    flags = [f"--geometry_shift={'false' if where.train is None else 'true'}"]
    if where.train is not None and where.train != (0.0, 1.0):
        flags.append(f"--shift_range=[{where.train[0]:g},{where.train[1]:g}]")
    if where.start != "fixture":
        flags.append(f"--start_frame={where.start}")
    return flags


def ensure_dataset(
    work_dir: str | Path,
    task: str,
    appearance: str,
    episodes: int,
    image_size: int,
    seed: int = 0,
    placement: str = "nominal",
    clearance_mm: float | None = None,
) -> Path:
    """Return the dataset root for (task, appearance, placement), generating it unless its marker exists."""
    base = dataset_dir(work_dir, task, appearance, episodes, image_size, placement, clearance_mm)
    root = base / "dataset"
    if is_done(base):
        made_with = read_marker(base).get("state_convention")
        if made_with != STATE_CONVENTION:
            raise ValueError(
                f"data {base}: generated with the sim state encoding {made_with!r}, the code now writes "
                f"{STATE_CONVENTION!r}; use a new --name (or --work_dir) so old and new data are not mixed, or "
                f"delete {Path(work_dir)} to redo the study"
            )
        depth_made = read_marker(base).get("depth_convention", LEGACY_DEPTH_CONVENTION)
        if depth_made != DEPTH_CONVENTION:
            raise ValueError(
                f"data {base}: its wrist depth is a {depth_made!r}, the sim now writes a {DEPTH_CONVENTION!r} and "
                "records the camera with it; use a new --name (or --work_dir) so old and new data are not mixed, or "
                f"delete {Path(work_dir)} to redo the study"
            )
        logger.info("data %s: done, reused", base.name)
        return Path(read_marker(base)["root"])
    # Unfinished: remove whatever a killed run left (generate refuses an existing root).
    for leftover in (root, root.with_name(root.name + ".partial")):
        if leftover.exists():
            shutil.rmtree(leftover)
    cmd = python_module_cmd(
        "lerobot_normals.scripts.cli",
        "generate",
        f"--task={task}",
        f"--episodes={episodes}",
        f"--appearance={appearance}",
        f"--root={root}",
        f"--repo_id=local/study_{task}_{appearance}",
        f"--image_size={image_size}",
        f"--seed={seed}",
        "--video=false",
        *_placement_flags(placement),
        *([] if clearance_mm is None else [f"--clearance_mm={float(clearance_mm):g}"]),
    )
    wall = run_logged(cmd, base / "generate.log", what=f"generate {task}/{appearance}")
    write_marker(
        base,
        {
            "root": str(root),
            "task": task,
            "appearance": appearance,
            "episodes": episodes,
            "image_size": image_size,
            "seed": seed,
            "placement": placement,
            "clearance_mm": clearance_mm,
            "wall_s": wall,
            "state_convention": STATE_CONVENTION,
            "depth_convention": DEPTH_CONVENTION,
        },
    )
    logger.info("data %s: generated in %.0f s", base.name, wall)
    return root
