"""Evaluation step: a cell's policy on each condition (train scene, held-out appearance, geometry shift).

visuo_normal and LeRobot's ACT rows alike: the env gives RGB and depth (``normals=False``) and the policy's
saved preprocessor estimates whatever normals it reads. The one difference: ``act_normal``'s env also
declares ``observation.images.wrist_normal`` (``normal_image``), the camera its preprocessor adds, which
LeRobot's feature check (``make_policy``) would otherwise miss among the env's cameras.

All pending conditions of a cell run in one subprocess (:mod:`.worker`), through LeRobot's eval loop.
Episode seeds depend only on (condition, training seed), never on the fusion or augmentation, so
every row of a table is scored on the same initial states (paired comparison).

The kitchen study (``env_type="franka_kitchen"``) evaluates on ``--env.type=franka_kitchen`` (its one
scene, condition ``train``), RGB + depth only (``normals=False``), and scores each rollout by the tasks it
completed: the env's reward is the number of tasks completed that step, so an episode's return (LeRobot's
per-episode ``sum_rewards`` in ``eval_info["per_task"][i]["metrics"]``) is the count; ``result.json``
keeps it as ``tasks_completed`` beside ``successes`` (4 or more done, the env's ``is_success``).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from lerobot_normals.study.grid import CONDITIONS, Cell, condition_env_kwargs
from lerobot_normals.study.markers import is_done, read_marker, write_marker
from lerobot_normals.study.subproc import python_module_cmd, run_logged

__all__ = ["eval_seed", "ensure_evaluated", "load_eval", "kitchen_env_kwargs"]

logger = logging.getLogger(__name__)

EVAL_SEED_BASE = 100_000  # far above the demo seeds (0, 1, ...), so no eval episode is a training demo


def eval_seed(condition: str, seed: int) -> int:
    return EVAL_SEED_BASE + 10_000 * list(CONDITIONS).index(condition) + 1_000 * int(seed)


def load_eval(cell: Cell, work_dir: str | Path, condition: str) -> dict | None:
    """The finished result of (cell, condition), or None."""
    d = cell.eval_dir(work_dir, condition)
    return json.loads((d / "result.json").read_text()) if is_done(d) else None


def kitchen_env_kwargs(
    image_size: int, episode_length: int | None = None, robot_mesh_cell_mm: float | None = None
) -> dict[str, object]:
    """``FrankaKitchenEnvConfig`` fields of a kitchen cell's evaluation: RGB + depth, the policy's own normals."""
    env: dict[str, object] = {"image_size": int(image_size), "depth": True, "normals": False}
    if episode_length is not None:
        env["episode_length"] = int(episode_length)
    if robot_mesh_cell_mm is not None:
        env["robot_mesh_cell_mm"] = float(robot_mesh_cell_mm)
    return env


def _xarm_env_kwargs(
    cell: Cell, cond: str, image_size: int, episode_length: int | None, clearance_mm: float | None
) -> dict:
    """The ``xarm_insertion`` env's keyword arguments for ``cell`` under condition ``cond``.

    normals=False: the env then gives RGB + depth only, as an RGB-D camera does, and the policy
    estimates its normals live with its saved estimator and camera, exactly as in training (the
    env's rendered normals would bypass the estimator; studies before 2026-12-17 evaluated on them). The
    same for every row: act_normal's saved preprocessor holds the normal_estimation step that makes its
    normal image from this depth (train.add_live_normal_images), act reads the RGB and state and leaves
    the depth.
    """
    env = {
        "task": cell.task,
        "image_size": int(image_size),
        "normals": False,
        **condition_env_kwargs(cond, cell.scene, cell.placement),
    }
    if cell.fusion == "act_normal":
        # declares the normal image its preprocessor makes, so LeRobot's feature check takes the policy
        env["normal_image"] = True
    if episode_length is not None:
        env["episode_length"] = int(episode_length)
    if clearance_mm is not None:
        env["clearance_mm"] = float(clearance_mm)
    return env


def ensure_evaluated(
    cell: Cell,
    work_dir: str | Path,
    policy_dir: str | Path,
    conditions: list[str],
    n_episodes: int,
    image_size: int,
    batch_size: int = 1,
    episode_length: int | None = None,
    clearance_mm: float | None = None,
    env_type: str = "xarm_insertion",
    robot_mesh_cell_mm: float | None = None,
    device: str = "cpu",
) -> dict[str, dict]:
    """Return {condition: result}, evaluating the conditions whose marker is missing (``env_type``: the
    study's sim; ``robot_mesh_cell_mm`` is the kitchen's) with the policy on ``device``. The device is
    not in the marker: it changes speed, not the episodes' seeds."""
    todo = [c for c in conditions if not is_done(cell.eval_dir(work_dir, c))]
    for c in set(conditions) - set(todo):
        done_n = read_marker(cell.eval_dir(work_dir, c)).get("n_episodes")
        if done_n != n_episodes:
            raise ValueError(
                f"eval {cell.id}/{c}: finished with {done_n} episodes, now {n_episodes} are asked; "
                "use a new --name (or --work_dir) for a study with other settings, or delete "
                f"{Path(work_dir)} to redo the study"
            )
    jobs = []
    for cond in todo:
        out = cell.eval_dir(work_dir, cond)
        out.mkdir(parents=True, exist_ok=True)
        if env_type == "franka_kitchen":
            env = kitchen_env_kwargs(image_size, episode_length, robot_mesh_cell_mm)
        else:
            env = _xarm_env_kwargs(cell, cond, image_size, episode_length, clearance_mm)
        jobs.append(
            {
                **({"env_type": env_type} if env_type == "franka_kitchen" else {}),
                "env": env,
                "n_episodes": int(n_episodes),
                "seed": eval_seed(cond, cell.seed),
                "batch_size": int(batch_size),
                "output": str(out / "result.json"),
            }
        )
    if jobs:
        spec_dir = cell.eval_dir(work_dir, "_spec")
        spec_dir.mkdir(parents=True, exist_ok=True)
        spec_path = spec_dir / "eval_spec.json"
        spec_path.write_text(
            json.dumps({"policy_dir": str(policy_dir), "device": device, "jobs": jobs}, indent=2)
        )
        wall = run_logged(
            python_module_cmd("lerobot_normals.study.worker", "eval", str(spec_path)),
            spec_dir / "eval.log",
            what=f"eval {cell.id} on {todo}",
        )
        for cond, job in zip(todo, jobs, strict=True):
            result = json.loads(Path(job["output"]).read_text())
            if len(result["successes"]) != n_episodes:
                raise RuntimeError(
                    f"eval {cell.id}/{cond}: expected {n_episodes} episodes, got {len(result['successes'])}"
                )
            write_marker(
                cell.eval_dir(work_dir, cond), {"cell": cell.id, "condition": cond, "n_episodes": n_episodes}
            )
        logger.info("eval %s on %s: %.0f s", cell.id, todo, wall)
    else:
        logger.info("eval %s: done, reused", cell.id)
    return {c: load_eval(cell, work_dir, c) for c in conditions}
