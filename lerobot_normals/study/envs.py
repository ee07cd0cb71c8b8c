"""The sims a study runs on: one small class per sim behind one registry (:data:`STUDY_ENV_BACKENDS`).

The runner's steps (data, pretrain, train, eval, report) are the same for every sim; what differs is
answered here, once per sim, so the runner asks ``backend(cfg.env)`` and never branches on the name:

- which cells the grid has (the xArm suite's fusion x augmentation x task x seed, or the kitchen's
  Table 3 rows x seed, :mod:`.grid`);
- where a cell's demos live and how they are made (:mod:`.data`: one dataset per task, appearance and
  placement on the xArm; one kitchen dataset for every cell);
- what the report says of the normals (the wrist fisheye's depth, or the kitchen's fixed pinhole
  camera's) and which report is written (:mod:`.report`, or :mod:`.kitchen_report` with bootstrap
  intervals of tasks completed).

Evaluation's env-specific details (the env type and its keyword arguments) stay with the evaluation
step itself (:mod:`.evaluate`, :mod:`.worker`), which is handed ``cfg.env``. The names are
:data:`lerobot_normals.study.grid.STUDY_ENVS`, which the config validates against without importing this
module (a test keeps the two equal).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from lerobot_normals.study.data import ensure_dataset, ensure_kitchen_dataset, kitchen_demo_tasks
from lerobot_normals.study.grid import (
    Cell,
    dataset_dir,
    expand_grid,
    expand_kitchen_grid,
    kitchen_dataset_dir,
)

if TYPE_CHECKING:
    from lerobot_normals.study.config import StudyConfig
    from lerobot_normals.study.report import StudyResults

__all__ = ["StudyEnvBackend", "XArmInsertionStudy", "FrankaKitchenStudy", "STUDY_ENV_BACKENDS", "backend"]


class StudyEnvBackend:
    """What one sim answers for the study runner (module docstring)."""

    name: ClassVar[str]
    #: estimator -> what the report says of the normals; any other (a learned one) gets ``learned_note``
    estimator_notes: ClassVar[dict[str, str]] = {}
    learned_note: ClassVar[str] = (
        "learned estimator `{}` run live on the camera's RGB at training and evaluation"
    )

    def cells(self, cfg: StudyConfig) -> list[Cell]:
        raise NotImplementedError

    def data_key(self, cfg: StudyConfig, cell: Cell) -> dict[str, Any]:
        """What names ``cell``'s demos: the keyword arguments of this sim's dataset-directory function
        and of its generator alike, so the two cannot disagree on which demos a cell has."""
        raise NotImplementedError

    def data_dir(self, cfg: StudyConfig, work: Path, cell: Cell) -> Path:
        """The directory of the demos ``cell`` trains on (its ``DONE.json`` says they are complete)."""
        raise NotImplementedError

    def ensure_data(self, cfg: StudyConfig, work: Path, cell: Cell) -> Path:
        """The root of ``cell``'s LeRobot dataset, generated unless its marker exists."""
        raise NotImplementedError

    def write_report(self, results: StudyResults, out_dir: Path) -> dict[str, Path]:
        raise NotImplementedError

    def data_settings(self, cfg: StudyConfig) -> dict[str, Any]:
        """Settings of this sim's demos that the report records besides the study's own (none here)."""
        return {}

    def estimator_note(self, estimator: str) -> str:
        return self.estimator_notes.get(estimator, self.learned_note.format(estimator))


class XArmInsertionStudy(StudyEnvBackend):
    """The xArm 7 insertion suite: the paper's tables 1 and 2 (wrist fisheye camera)."""

    name = "xarm_insertion"
    estimator_notes = {
        "depth": "normals from the rendered wrist z-depth, as an RGB-D wrist camera would give (`depth_to_normals` "
        "through the equidistant fisheye model recorded with the data: exact back-projection, 0.1-0.2 degrees "
        "mean interior error against the render's normals), computed live by the policy's "
        "`normal_estimation` step at training and at evaluation alike",
    }
    learned_note = "learned estimator `{}` run live on the wrist RGB at training and evaluation"

    def cells(self, cfg: StudyConfig) -> list[Cell]:
        g = cfg.grid
        return expand_grid(g.tasks, g.fusions, g.augs, g.seeds, scene=cfg.scene, placement=cfg.placement)

    def data_key(self, cfg: StudyConfig, cell: Cell) -> dict[str, Any]:
        return {
            "task": cell.task,
            "appearance": cell.appearance,
            "episodes": cfg.data.episodes,
            "image_size": cfg.data.image_size,
            "placement": cell.placement,
            "clearance_mm": cfg.clearance_mm,
        }

    def data_dir(self, cfg: StudyConfig, work: Path, cell: Cell) -> Path:
        return dataset_dir(work, **self.data_key(cfg, cell))

    def ensure_data(self, cfg: StudyConfig, work: Path, cell: Cell) -> Path:
        return ensure_dataset(work, **self.data_key(cfg, cell))

    def write_report(self, results: StudyResults, out_dir: Path) -> dict[str, Path]:
        from lerobot_normals.study.report import write_report

        return write_report(results, out_dir)


class FrankaKitchenStudy(StudyEnvBackend):
    """Franka Kitchen: the paper's Table 3 (a fixed pinhole camera, one dataset of scripted 4-task demos)."""

    name = "franka_kitchen"
    estimator_notes = {
        "depth": "**normals from depth**: the rendered z-depth of the kitchen's fixed camera (`depth_to_normals` "
        "with its exact pinhole intrinsics, recorded with the data), computed live by the policy's "
        "`normal_estimation` step at training and at evaluation alike; the paper estimated its normals from "
        "RGB with DSINE",
    }
    learned_note = "learned estimator `{}` run live on the fixed camera's RGB at training and evaluation"

    def cells(self, cfg: StudyConfig) -> list[Cell]:
        return expand_kitchen_grid(cfg.grid.rows, cfg.grid.seeds)

    def data_key(self, cfg: StudyConfig, cell: Cell) -> dict[str, Any]:
        d = cfg.data
        return {
            "episodes": d.episodes,
            "image_size": d.image_size,
            "robot_mesh_cell_mm": d.robot_mesh_cell_mm,
        }

    def data_dir(self, cfg: StudyConfig, work: Path, cell: Cell) -> Path:
        return kitchen_dataset_dir(work, **self.data_key(cfg, cell))

    def ensure_data(self, cfg: StudyConfig, work: Path, cell: Cell) -> Path:
        return ensure_kitchen_dataset(work, **self.data_key(cfg, cell))

    def data_settings(self, cfg: StudyConfig) -> dict[str, Any]:
        return {"demo_tasks": kitchen_demo_tasks()}  # 6 before the expert's sixth pass, now 7

    def write_report(self, results: StudyResults, out_dir: Path) -> dict[str, Path]:
        from lerobot_normals.study.kitchen_report import write_kitchen_report

        return write_kitchen_report(results, out_dir)


#: name -> backend, one per sim of :data:`lerobot_normals.study.grid.STUDY_ENVS`
STUDY_ENV_BACKENDS: dict[str, StudyEnvBackend] = {
    b.name: b for b in (XArmInsertionStudy(), FrankaKitchenStudy())
}


def backend(env: str) -> StudyEnvBackend:
    """The backend of study env ``env`` (a name of :data:`STUDY_ENV_BACKENDS`)."""
    try:
        return STUDY_ENV_BACKENDS[env]
    except KeyError:
        raise ValueError(f"unknown study env {env!r}; valid: {sorted(STUDY_ENV_BACKENDS)} (--env)") from None
