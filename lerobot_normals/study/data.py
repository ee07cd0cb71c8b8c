"""Data steps: scripted-expert demos of one task and appearance (``lerobot-normals generate``), and for
the ``act_normal`` rows their copy with the wrist normals as a camera image (``lerobot-normals annotate``);
for the kitchen study, the scripted kitchen demos (:func:`ensure_kitchen_dataset`, ``generate
--env=franka_kitchen``), one dataset every kitchen cell shares.

The kitchen generator runs physics first into ``<root>.states.npz`` and renders afterwards, so a killed
kitchen data step resumes from the states file when it exists (``--kitchen.states_from``), and the
render itself goes in parts of 20 episodes (:mod:`lerobot_normals.datasets.parts`): a killed run keeps
its physics and its finished parts, and redoes one part at most. The study's render (566 demos, ~4 h
at 128 px on the 2-core VM) thus goes on across sessions shorter than it.

Each dataset's marker records its content digest (:func:`lerobot_normals.datasets.digest.dataset_digest`,
over the decoded frames: two runs of the same ``generate`` write equal frames in unequal bytes), which
the report lists per dataset with the cells trained on it, so demos regenerated elsewhere can be checked
against the ones a carried cell saw. :func:`data_digest` adds it to a marker written before it existed.

RGB is stored as PNG images rather than AV1 video (``--video=false``): lossless, so the policy trains
on exactly the pixels the env renders at eval time, and much faster to read on CPU than seeking video.

LeRobot's ACT reads normals only as a camera, ``observation.images.wrist_normal``, which it cannot compute
during training (no processor hook for built-in policies), so :func:`ensure_normal_images` writes them
once per dataset with the study's estimator through the camera recorded with the data (annotate's
``--normal_image_keys=true``; ``--overwrite=true`` recomputes the rendered ``observation.normal`` that
generate stored, so both keys hold the estimator's normals), beside the demos, shared by every
``act_normal`` cell of that data. At evaluation the same estimator makes them live
(:func:`lerobot_normals.study.train.add_live_normal_images`), bit for bit what annotate stores.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

from lerobot_normals.datasets.derived import partial_dir
from lerobot_normals.datasets.digest import dataset_digest
from lerobot_normals.envs.xarm_insertion.fisheye import DEPTH_CONVENTION, LEGACY_DEPTH_CONVENTION
from lerobot_normals.geometry.pose import STATE_CONVENTION
from lerobot_normals.study.grid import PLACEMENTS, dataset_dir, kitchen_dataset_dir, normal_images_dir
from lerobot_normals.study.markers import is_done, read_marker, update_marker, write_marker
from lerobot_normals.study.subproc import python_module_cmd, run_logged

__all__ = [
    "ensure_dataset",
    "ensure_kitchen_dataset",
    "ensure_normal_images",
    "data_digest",
    "kitchen_demo_tasks",
    "NORMAL_IMAGE_CAMERA",
]

#: the camera whose normals the act_normal rows see as an image (the sim's only one)
NORMAL_IMAGE_CAMERA = "wrist"

logger = logging.getLogger(__name__)


def _placement_flags(placement: str) -> list[str]:
    """``generate`` flags of the demos' fixture placement (the env's default range left implicit)."""
    where = PLACEMENTS[placement]
    flags = [f"--geometry_shift={'false' if where.train is None else 'true'}"]
    if where.train is not None and where.train != (0.0, 1.0):
        flags.append(f"--shift_range=[{where.train[0]:g},{where.train[1]:g}]")
    if where.start != "fixture":
        flags.append(f"--start_frame={where.start}")
    if where.xy_mm is not None:
        flags.append(f"--shift_xy_mm={where.xy_mm:g}")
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
    for leftover in (root, partial_dir(root)):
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
            "digest": dataset_digest(root),
        },
    )
    logger.info("data %s: generated in %.0f s", base.name, wall)
    return root


def ensure_normal_images(
    data_dir: str | Path, estimator: str = "depth", estimator_options: dict | None = None
) -> Path:
    """Return the root of ``data_dir``'s dataset with ``observation.images.wrist_normal`` added (module
    docstring), annotating it unless its marker exists; a killed annotation resumes (annotate works in
    ``<root>.partial``). Redone when the demos were regenerated since (the data marker's time differs)."""
    data_dir = Path(data_dir)
    if not is_done(data_dir):
        raise ValueError(
            f"normal images: the dataset {data_dir} is not generated yet; run its data step first"
        )
    source = Path(read_marker(data_dir)["root"])
    made_at = read_marker(data_dir)["finished_at"]
    base = normal_images_dir(data_dir, estimator)
    root = base / "dataset"
    settings = {
        "estimator": estimator,
        "estimator_options": dict(estimator_options or {}),
        "camera": NORMAL_IMAGE_CAMERA,
    }
    if is_done(base):
        recorded = read_marker(base)
        if recorded.get("source_finished_at") == made_at:
            if {k: recorded.get(k) for k in settings} != settings:
                raise ValueError(
                    f"normal images {base}: made with { ({k: recorded.get(k) for k in settings}) }, now "
                    f"{settings} are asked; use a new --name (or --work_dir) for a study with other settings, "
                    f"or delete {base} to redo them"
                )
            logger.info("normal images %s: done, reused", base.name)
            return Path(recorded["root"])
        logger.info("normal images %s: its demos were regenerated since; annotating them again", base.name)
        shutil.rmtree(base)
    options = (
        [f"--estimator_options={json.dumps(settings['estimator_options'])}"] if estimator_options else []
    )
    cmd = python_module_cmd(
        "lerobot_normals.scripts.cli",
        "annotate",
        f"--root={source}",
        f"--repo_id=local/{source.parent.name}",
        f"--output_root={root}",
        f"--estimator={estimator}",
        *options,
        f"--camera={NORMAL_IMAGE_CAMERA}",  # no intrinsics: the camera recorded with the data
        "--normal_image_keys=true",
        "--overwrite=true",
    )
    wall = run_logged(cmd, base / "annotate.log", what=f"normal images {data_dir.name}")
    write_marker(
        base,
        {"root": str(root), "source": str(source), "source_finished_at": made_at, "wall_s": wall, **settings},
    )
    logger.info("normal images %s: annotated in %.0f s", base.name, wall)
    return root


def ensure_kitchen_dataset(
    work_dir: str | Path,
    episodes: int,
    image_size: int,
    seed: int = 0,
    robot_mesh_cell_mm: float | None = None,
) -> Path:
    """Return the root of the kitchen study's scripted demos, generating them unless their marker exists
    (module docstring: a killed run keeps its physics)."""
    base = kitchen_dataset_dir(work_dir, episodes, image_size, robot_mesh_cell_mm)
    root = base / "dataset"
    settings = {
        "env": "franka_kitchen",
        "episodes": int(episodes),
        "image_size": int(image_size),
        "seed": int(seed),
        "robot_mesh_cell_mm": robot_mesh_cell_mm,
        # the tasks the 4-task orders are drawn from: demos made before the hinge cabinet joined them
        # (6 tasks) are other data, and are refused below
        "tasks": kitchen_demo_tasks(),
    }
    if is_done(base):
        recorded = read_marker(base)
        if {k: recorded.get(k) for k in settings} != settings:
            raise ValueError(
                f"data {base}: made with { ({k: recorded.get(k) for k in settings}) }, now {settings} are asked; "
                f"use a new --name (or --work_dir), or delete {base} to generate it again"
            )
        logger.info("data %s: done, reused", base.name)
        return Path(recorded["root"])
    from lerobot_normals.envs.franka_kitchen.demos import states_path  # here: it imports MuJoCo

    states = states_path(root)
    # a killed render's <root>.partial is taken up by generate (its finished parts kept) when the states
    # it rendered from are still there; without them it is of other states and starts over
    partial = partial_dir(root)
    for leftover in (root, *(() if states.is_file() else (partial,))):
        if leftover.exists():
            shutil.rmtree(leftover)
    cmd = python_module_cmd(
        "lerobot_normals.scripts.cli",
        "generate",
        "--env=franka_kitchen",
        f"--episodes={episodes}",
        f"--root={root}",
        "--repo_id=local/study_kitchen",
        f"--image_size={image_size}",
        f"--seed={seed}",
        "--video=false",
        f"--kitchen.tasks=[{','.join(settings['tasks'])}]",
        *(
            []
            if robot_mesh_cell_mm is None
            else [f"--kitchen.robot_mesh_cell_mm={float(robot_mesh_cell_mm):g}"]
        ),
        *([f"--kitchen.states_from={states}"] if states.is_file() else []),
    )
    resumed = states.is_file()
    wall = run_logged(cmd, base / "generate.log", what="generate kitchen")
    write_marker(
        base,
        {
            "root": str(root),
            **settings,
            "states": str(states),
            "resumed": resumed,
            "wall_s": wall,
            "digest": dataset_digest(root),
        },
    )
    logger.info("data %s: generated in %.0f s", base.name, wall)
    return root


def kitchen_demo_tasks() -> list[str]:
    """The tasks the kitchen study's demos draw their 4-task orders from: the scripted expert's
    (:data:`lerobot_normals.envs.franka_kitchen.expert.EXPERT_TASKS`, declared there once)."""
    from lerobot_normals.envs.franka_kitchen.expert import EXPERT_TASKS

    return list(EXPERT_TASKS)


def data_digest(data_dir: str | Path) -> str | None:
    """The content digest of the finished dataset of ``data_dir`` (None while it is not finished).

    Read from its marker; a marker written before digests were recorded gets one, computed now and
    added in place with everything else kept (``finished_at`` too, which :func:`ensure_normal_images`
    compares to tell regenerated demos).
    """
    data_dir = Path(data_dir)
    if not is_done(data_dir):
        return None
    marker = read_marker(data_dir)
    if not marker.get("digest"):
        marker = update_marker(data_dir, {"digest": dataset_digest(marker["root"])})
    return str(marker["digest"])
