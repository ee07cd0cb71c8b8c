"""The study grid: fusion x augmentation x task x seed, and the evaluation conditions.

A :class:`Cell` is one trained policy. Cells share datasets: every cell of a task trains on the same
demos of that task, generated with the ``train`` appearance, or the ``greenscreen`` appearance for the
augmented rows (whose green background is then keyed out and replaced during training).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

__all__ = ["FUSIONS", "TASKS", "CONDITIONS", "Cell", "expand_grid", "data_appearance", "condition_env_kwargs"]

FUSIONS: tuple[str, ...] = ("rgb", "early", "late", "normal")
TASKS: tuple[str, ...] = ("plug_in_socket", "usb_insertion", "card_swipe")
#: evaluation condition -> env options: the training scene, unseen backgrounds/textures, shifted geometry
CONDITIONS: dict[str, dict[str, object]] = {
    "train": {"appearance": "train", "geometry_shift": False},
    "heldout": {"appearance": "heldout", "geometry_shift": False},
    "geometry_shift": {"appearance": "train", "geometry_shift": True},
}


def data_appearance(aug: bool) -> str:
    """Appearance the training demos are rendered with: green screen for the augmented rows."""
    return "greenscreen" if aug else "train"


def condition_env_kwargs(condition: str) -> dict[str, object]:
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}; valid conditions are {list(CONDITIONS)}")
    return dict(CONDITIONS[condition])


@dataclass(frozen=True, order=True)
class Cell:
    """One trained policy of the grid."""

    task: str
    fusion: str
    aug: bool
    seed: int

    @property
    def id(self) -> str:
        return f"{self.task}/{self.fusion}-{'aug' if self.aug else 'noaug'}/seed{self.seed}"

    @property
    def appearance(self) -> str:
        return data_appearance(self.aug)

    def train_dir(self, work_dir: str | Path) -> Path:
        return Path(work_dir) / "train" / self.id

    def eval_dir(self, work_dir: str | Path, condition: str) -> Path:
        return Path(work_dir) / "eval" / self.id / condition


def expand_grid(
    tasks: list[str] | tuple[str, ...],
    fusions: list[str] | tuple[str, ...],
    augs: list[bool] | tuple[bool, ...],
    seeds: list[int] | tuple[int, ...],
) -> list[Cell]:
    """All cells, validated and de-duplicated, in a stable order (task, aug, fusion, seed)."""
    for name, values, valid in (("task", tasks, TASKS), ("fusion", fusions, FUSIONS)):
        bad = [v for v in values if v not in valid]
        if bad:
            raise ValueError(f"unknown {name}(s) {bad}; valid: {list(valid)}")
    if not (tasks and fusions and augs and seeds):
        raise ValueError("the grid is empty: tasks, fusions, augs and seeds all need at least one value")
    seen: dict[Cell, None] = {}
    for task, aug, fusion, seed in itertools.product(
        dict.fromkeys(tasks), dict.fromkeys(bool(a) for a in augs), dict.fromkeys(fusions), dict.fromkeys(seeds)
    ):
        seen[Cell(task=task, fusion=fusion, aug=aug, seed=int(seed))] = None
    return list(seen)


def dataset_dir(work_dir: str | Path, task: str, appearance: str, episodes: int, image_size: int) -> Path:
    """Datasets are keyed by everything that changes their content, so a changed preset never reuses one."""
    return Path(work_dir) / "data" / f"{task}_{appearance}_ep{episodes}_px{image_size}"
