"""The study driver: data -> train -> eval for every cell, then the report; and ``run_demo_study``.

Every step is skipped when its marker exists, so rerunning the same command after a crash (or after
adding seeds or conditions) only does what is missing. A cell with no trace in the work directory whose
records the earlier report holds, made with the same settings, is carried over from it (:mod:`.carry`:
a study goes on from its committed report on another machine). A failing cell is logged and the report
is written from the cells that finished, unless ``fail_fast``.

The console gets one line per stage (data, normal images for the ``act_normal`` rows, pretrain, train,
eval) of each cell: ``[cell 3/8] <cell>:
train done in 2.1 min (elapsed 7.4 min, about 12 min left)``, a stage that runs announcing itself
first, one already finished saying ``reused``; the steps' own progress is echoed in between (see
``subproc.run_logged``). The time left is :func:`lerobot_normals.progress.time_left` of the stages
run so far and those still to do, counted on disk (:meth:`_StudyProgress.pending`).

The kitchen study (``env=franka_kitchen``) runs through the same steps; what differs between the sims
(the cells, the data step, the report's words on the normals and the report itself) is asked of the
sim's backend (:mod:`.envs`), the eval env of the evaluation step (:mod:`.evaluate`).
"""

from __future__ import annotations

import logging
import os
import platform
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from lerobot_normals.progress import describe_left, emit, format_duration, time_left
from lerobot_normals.study.carry import TRAIN_GROUPS, Earlier, load_earlier, merge_datasets, sum_blocks
from lerobot_normals.study.config import StudyConfig
from lerobot_normals.study.data import data_digest, ensure_normal_images
from lerobot_normals.study.envs import backend
from lerobot_normals.study.evaluate import ensure_evaluated, load_eval
from lerobot_normals.study.grid import (
    Cell,
    normal_images_dir,
)
from lerobot_normals.study.markers import is_done, read_marker
from lerobot_normals.study.pretrain import cell_encoders, ensure_pretrained, pretrain_settings
from lerobot_normals.study.report import EvalRecord, StudyResults
from lerobot_normals.study.subproc import StepFailed, source_commit
from lerobot_normals.study.train import TrainSettings, ensure_trained, policy_head, will_pretrain

__all__ = ["run_study", "run_demo_study"]

logger = logging.getLogger(__name__)


def _machine(device: str = "cpu") -> str:
    """The machine line of the report: CPU, cores, load and, when the run's ``device`` is a GPU, its name."""
    try:
        load = "load average " + "/".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        load = "load unknown"
    gpu = ""
    if device.startswith("cuda"):
        import torch

        gpu = f", GPU {torch.cuda.get_device_name(device)} (`--device={device}`)"
    return f"{platform.machine()}, {os.cpu_count()} CPU cores{gpu}, {load} at the end"


def _settings(cfg: StudyConfig) -> dict[str, Any]:
    return {
        "preset": cfg.preset,
        "env": cfg.env,
        "rows": list(cfg.grid.rows or []),
        "robot_mesh_cell_mm": cfg.data.robot_mesh_cell_mm,
        "episode_length": cfg.eval.episode_length,
        "scene": cfg.scene,
        "placement": cfg.placement,
        "clearance_mm": cfg.clearance_mm,
        "n_action_steps": cfg.train.n_action_steps,
        "tasks": list(cfg.grid.tasks),
        "fusions": list(cfg.grid.fusions),
        "augs": list(cfg.grid.augs),
        "seeds": list(cfg.grid.seeds),
        "max_hours": cfg.max_hours,
        "episodes": cfg.data.episodes,
        "image_size": cfg.data.image_size,
        "steps": cfg.train.steps,
        "batch_size": cfg.train.batch_size,
        "chunk_size": cfg.train.chunk_size,
        "lr": cfg.train.lr,
        "greenscreen_p": cfg.train.greenscreen_p,
        "freeze_encoder": cfg.train.freeze_encoder,
        "pretrain": _pretrain_settings(cfg),
        "n_episodes": cfg.eval.n_episodes,
        "conditions": list(cfg.eval.conditions),
        "policy_options": dict(cfg.train.policy_options),
        "head": policy_head(cfg.train.policy_options),
        "estimator": cfg.estimator,
        "estimator_options": dict(cfg.estimator_options),
        "estimator_note": backend(cfg.env).estimator_note(cfg.estimator),
        "git_commit": source_commit(),
        **backend(cfg.env).data_settings(cfg),
    }


def _pretrain_settings(cfg: StudyConfig) -> dict[str, Any] | None:
    """The study's recorded pretraining, with the recipes of the methods its kitchen rows fix."""
    return pretrain_settings(cfg.train, cfg.row_methods())


def run_study(cfg: StudyConfig) -> dict[str, Path]:
    """Run (or resume) the study of ``cfg``; write and return the report files."""
    t0 = time.time()
    work = Path(cfg.work_dir)
    cells = backend(cfg.env).cells(cfg)
    settings = TrainSettings(
        steps=cfg.train.steps,
        batch_size=cfg.train.batch_size,
        chunk_size=cfg.train.chunk_size,
        log_freq=cfg.train.log_freq,
        lr=cfg.train.lr,
        greenscreen_p=cfg.train.greenscreen_p,
        estimator=cfg.estimator,
        estimator_options=dict(cfg.estimator_options),
        image_size=cfg.data.image_size,
        policy_options=dict(cfg.train.policy_options) or None,
        scene=cfg.scene,
        placement=cfg.placement,
        freeze_encoder=cfg.train.freeze_encoder,
        pretrain=_pretrain_settings(cfg),
        n_action_steps=cfg.train.n_action_steps,
        clearance_mm=cfg.clearance_mm,
    )
    records: list[EvalRecord] = []
    finished: list[Cell] = []
    failed: list[str] = []
    not_run: list[str] = []
    carried: list[str] = []
    out_dir = Path(cfg.results_root) / cfg.name
    # a run in pieces (--max_hours) also reads it without --reuse_report, to warn before it overwrites
    # the report with fewer cells than it holds
    look = cfg.reuse_report or cfg.max_hours is not None
    earlier = (
        load_earlier(out_dir / "study.json", _settings(cfg), warn=cfg.reuse_report) if look else Earlier()
    )
    kept = {  # cells with no trace here whose records the earlier report holds (carry.py)
        cell.id: found
        for cell in cells
        if not _has_trace(cfg, work, cell)
        and (found := earlier.cell(cell, list(cfg.eval.conditions))) is not None
    }
    if kept and not cfg.reuse_report:
        logger.warning(
            "%s holds %d cell(s) made with these settings that %s has no trace of (its work directory is "
            "elsewhere?): this run redoes them, and its report replaces that one with the cells finished "
            "by --max_hours=%s; --reuse_report=true keeps them",
            earlier.path,
            len(kept),
            work,
            cfg.max_hours,
        )
        kept, earlier = {}, Earlier()
    deadline = None if cfg.max_hours is None else _now() + cfg.max_hours * 3600.0
    progress = _StudyProgress(cfg, work, cells, settings, skip=set(kept))
    for i, cell in enumerate(cells, 1):
        if cell.id in kept:
            progress.line(i, f"carried over from {earlier.path}")
            records += kept[cell.id]
            carried.append(cell.id)
            continue
        if deadline is not None and _now() > deadline and not _cell_finished(cfg, work, cell):
            not_run.append(cell.id)
            continue
        logger.info("[%d/%d] %s", i, len(cells), cell.id)
        try:
            records += _run_cell(cfg, work, cell, settings, progress.for_cell(i))
            finished.append(cell)
        except StepFailed as err:
            if cfg.fail_fast:
                raise
            logger.error("%s", err)
            failed.append(cell.id)
    info = _settings(cfg)
    blocks = _compute_blocks(cfg, work, finished) + earlier.carried_blocks(set(carried))
    train_groups = _train_groups(work, finished, carried, earlier)
    datasets = merge_datasets(_datasets(cfg, work, finished), earlier.carried_datasets(set(carried)))
    info.update(
        {
            "failed_cells": failed,
            "not_run_cells": not_run,
            "carried_cells": carried,
            "n_cells": len(cells),
            "wall_s": time.time() - t0,
            "compute_s": sum_blocks(blocks),
            "compute_blocks": blocks,
            **train_groups,
            "datasets": datasets,
            "machine": _machine(cfg.device),
        }
    )
    if not_run:
        logger.info(
            "max_hours=%s reached: %d cell(s) not run yet; rerun the same command to go on",
            cfg.max_hours,
            len(not_run),
        )
    results = StudyResults(name=cfg.name, records=records, settings=info)
    out = backend(cfg.env).write_report(results, out_dir)
    logger.info(
        "report: %s (%d cells, %d failed, %.0f s)", out["markdown"], len(cells), len(failed), info["wall_s"]
    )
    return out


def _now() -> float:
    """Clock for the ``max_hours`` budget (a function, so tests can move time)."""
    return time.monotonic()


def _progress_clock() -> float:
    """Clock of the progress lines (a function, so tests can give the fake steps their durations)."""
    return time.monotonic()


class _StudyProgress:
    """The study's console lines, one per stage of each cell, with elapsed time and time left.

    Time left is :func:`~lerobot_normals.progress.time_left`: per stage kind, the mean wall time of the
    stages of that kind run so far in this run (reused ones excluded), times how many of that kind are
    still to run (:meth:`pending`); unknown until each kind still to run has run once.
    """

    STAGES = ("data", "normal images", "pretrain", "train", "eval")

    def __init__(
        self, cfg: StudyConfig, work: Path, cells: list[Cell], settings: TrainSettings, skip: set[str]
    ) -> None:
        self.cfg, self.work, self.cells, self.settings = cfg, work, cells, settings
        self.skip = skip  # carried over from the earlier report: nothing to run
        self.t0 = _progress_clock()
        self.durations: dict[str, list[float]] = {k: [] for k in self.STAGES}

    def pending(self, index: int) -> dict[str, int]:
        """Stages of each kind not done on disk for the cells from ``index`` (1-based) on.

        Datasets and pretrained encoders are shared between cells, so each is counted once; an encoder
        only while some cell still has to train from scratch on it.
        """
        cfg, work = self.cfg, self.work
        rest = [c for c in self.cells[index - 1 :] if c.id not in self.skip]
        datasets = {_data_dir(cfg, work, c) for c in rest}
        annotated = {_normal_images_dir(cfg, work, c) for c in rest if c.fusion == "act_normal"}
        encoders = {
            d for c in rest if will_pretrain(c, work, self.settings) for d in _pretrain_dirs(cfg, work, c)
        }
        return {
            "data": sum(not is_done(d) for d in datasets),
            "normal images": sum(not is_done(d) for d in annotated),
            "pretrain": sum(not is_done(d) for d in encoders),
            "train": sum(not is_done(c.train_dir(work)) for c in rest),
            "eval": sum(
                not all(is_done(c.eval_dir(work, cond)) for cond in cfg.eval.conditions) for c in rest
            ),
        }

    def for_cell(self, index: int) -> _CellProgress:
        return _CellProgress(self, index)

    def line(self, index: int, text: str) -> None:
        emit(f"[cell {index}/{len(self.cells)}] {self.cells[index - 1].id}: {text}")

    def status(self, index: int) -> str:
        """``elapsed 7.4 min, about 12 min left`` after a stage of cell ``index``."""
        left = time_left(self.durations, self.pending(index))
        elapsed = f"elapsed {format_duration(_progress_clock() - self.t0)}"
        return f"{elapsed}, {describe_left(left)}"


class _CellProgress:
    """The progress lines of one cell's stages (see :class:`_StudyProgress`)."""

    def __init__(self, study: _StudyProgress, index: int) -> None:
        self.study, self.index = study, index

    def reused(self, stage: str) -> None:
        self.study.line(self.index, f"{stage} reused")

    @contextmanager
    def stage(self, stage: str) -> Iterator[None]:
        """Announce ``stage``, run the body, then say how long it took and how long the study has left."""
        self.study.line(self.index, f"{stage} ...")
        start = _progress_clock()
        try:
            yield
        except StepFailed:
            took = format_duration(_progress_clock() - start)
            self.study.line(self.index, f"{stage} FAILED after {took} (its log is named in the error)")
            raise
        took = _progress_clock() - start
        self.study.durations[stage].append(took)
        status = self.study.status(self.index)
        self.study.line(self.index, f"{stage} done in {format_duration(took)} ({status})")


def _data_dir(cfg: StudyConfig, work: Path, cell: Cell) -> Path:
    """The directory of the demos ``cell`` trains on."""
    return backend(cfg.env).data_dir(cfg, work, cell)


def _normal_images_dir(cfg: StudyConfig, work: Path, cell: Cell) -> Path:
    """The directory of the annotated copy of ``cell``'s demos (``act_normal`` trains on it)."""
    return normal_images_dir(_data_dir(cfg, work, cell), cfg.estimator)


def _cell_finished(cfg: StudyConfig, work: Path, cell: Cell) -> bool:
    """Trained and evaluated on every condition (reusing it costs nothing)."""
    return is_done(cell.train_dir(work)) and all(is_done(cell.eval_dir(work, c)) for c in cfg.eval.conditions)


def _has_trace(cfg: StudyConfig, work: Path, cell: Cell) -> bool:
    """Some step of ``cell`` itself (pretraining, training, an evaluation) has started in ``work``: it is
    resumed from there, never carried over (datasets are shared between cells, so they do not count)."""
    own = [cell.train_dir(work), *(cell.eval_dir(work, c) for c in cfg.eval.conditions)]
    return any(d.exists() for d in own + _pretrain_dirs(cfg, work, cell))


def _compute_blocks(cfg: StudyConfig, work: Path, cells: list[Cell]) -> list[dict[str, Any]]:
    """What the finished cells cost, whichever run made them, as :mod:`.carry`'s blocks.

    A study run in pieces (``--max_hours``) reuses earlier cells at no cost, so this run's wall time
    says little about what the whole table took; the markers and eval results keep each step's time:
    one block per dataset (its generation, or the normal images' annotation) and per pretrained encoder,
    naming the cells they served, and one per cell for its training and evaluation. Evaluation counts
    the rollouts only (LeRobot's ``eval_s``), not loading the policy.
    """
    blocks: list[dict[str, Any]] = []

    def shared(kind: str, dirs_of) -> None:
        users: dict[Path, list[str]] = {}
        for cell in cells:
            for d in dirs_of(cell):
                users.setdefault(d, []).append(cell.id)
        for d, ids in users.items():
            if is_done(d):
                blocks.append({"cells": ids, "seconds": {kind: float(read_marker(d).get("wall_s") or 0.0)}})

    shared("data", lambda c: [_data_dir(cfg, work, c)])
    shared("data", lambda c: [_normal_images_dir(cfg, work, c)] if c.fusion == "act_normal" else [])
    shared("pretrain", lambda c: _pretrain_dirs(cfg, work, c))
    for cell in cells:
        train_s = float(read_marker(cell.train_dir(work)).get("wall_s") or 0.0)
        eval_s = sum(
            float((load_eval(cell, work, c) or {}).get("eval_s") or 0.0) for c in cfg.eval.conditions
        )
        blocks.append({"cells": [cell.id], "seconds": {"train": train_s, "eval": eval_s}})
    return blocks


def _pretrain_dirs(cfg: StudyConfig, work: Path, cell: Cell) -> list[Path]:
    """The pretraining directories of ``cell``'s encoders (none without ``--train.pretrain``)."""
    if cfg.train.pretrain == "none":
        return []
    root = _data_dir(cfg, work, cell) / "dataset"
    return [directory for _, _, directory in cell_encoders(cell, work, root, _pretrain_settings(cfg))]


def _datasets(cfg: StudyConfig, work: Path, cells: list[Cell]) -> dict[str, list[dict[str, Any]]]:
    """{dataset directory name: [{"digest", "cells"}]}: the demos each finished cell was trained on,
    by content digest (:func:`lerobot_normals.study.data.data_digest`)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for cell in cells:
        data_dir = _data_dir(cfg, work, cell)
        digest = data_digest(data_dir)
        if digest is not None:
            out = merge_datasets(out, {data_dir.name: [{"digest": digest, "cells": [cell.id]}]})
    return out


def _train_groups(
    work: Path, finished: list[Cell], carried: list[str], earlier: Earlier
) -> dict[str, dict[str, list[str]]]:
    """{study.json key: {value: cells}} for each of :data:`TRAIN_GROUPS` (the commit and the device each
    cell trained with): each finished cell's training marker read once, then the carried cells as the
    earlier report recorded them."""
    out: dict[str, dict[str, list[str]]] = {key: {} for key in TRAIN_GROUPS}
    for cell in finished:
        marker = read_marker(cell.train_dir(work))
        for key, (marker_field, unrecorded) in TRAIN_GROUPS.items():
            out[key].setdefault(marker.get(marker_field) or unrecorded, []).append(cell.id)
    for cell_id in carried:
        for key, (_, unrecorded) in TRAIN_GROUPS.items():
            out[key].setdefault(earlier.train_groups[key].get(cell_id, unrecorded), []).append(cell_id)
    return out


@contextmanager
def _stage(progress: _CellProgress, stage: str, done: bool) -> Iterator[None]:
    """Run a stage's body under ``progress``: timed when it runs, one ``reused`` line when ``done``."""
    if done:
        progress.reused(stage)
        yield
    else:
        with progress.stage(stage):
            yield


def _run_cell(
    cfg: StudyConfig, work: Path, cell: Cell, settings: TrainSettings, progress: _CellProgress
) -> list[EvalRecord]:
    with _stage(progress, "data", is_done(_data_dir(cfg, work, cell))):
        root = backend(cfg.env).ensure_data(cfg, work, cell)
    if cell.fusion == "act_normal":
        # ACT reads the normals as a camera image, written once per dataset (data.ensure_normal_images)
        with _stage(progress, "normal images", is_done(_normal_images_dir(cfg, work, cell))):
            root = ensure_normal_images(
                _data_dir(cfg, work, cell), cfg.estimator, dict(cfg.estimator_options)
            )
    if settings.pretrain:
        # before training, so it has its own line; ensure_trained then finds the encoders done
        needed = will_pretrain(cell, work, settings)
        done = not needed or all(is_done(d) for d in _pretrain_dirs(cfg, work, cell))
        with _stage(progress, "pretrain", done):
            if needed:
                ensure_pretrained(cell, work, root, settings, cfg.device)
    with _stage(progress, "train", is_done(cell.train_dir(work))):
        policy_dir = ensure_trained(cell, work, root, settings, cfg.train.num_workers, cfg.device)
    conditions = list(cfg.eval.conditions)
    with _stage(progress, "eval", all(is_done(cell.eval_dir(work, c)) for c in conditions)):
        results = ensure_evaluated(
            cell,
            work,
            policy_dir,
            conditions,
            cfg.eval.n_episodes,
            cfg.data.image_size,
            batch_size=cfg.eval.batch_size,
            episode_length=cfg.eval.episode_length,
            clearance_mm=cfg.clearance_mm,
            env_type=cfg.env,
            robot_mesh_cell_mm=cfg.data.robot_mesh_cell_mm,
            device=cfg.device,
        )
    return [
        EvalRecord(
            task=cell.task,
            fusion=cell.fusion,
            aug=cell.aug,
            seed=cell.seed,
            condition=c,
            successes=tuple(r["successes"]),
            row=cell.row,
            tasks_completed=tuple(r.get("tasks_completed", ())),
        )
        for c, r in results.items()
    ]


def run_demo_study(
    results_root: str = "results", work_dir: str | None = None, **overrides: Any
) -> dict[str, Path]:
    """The real `make demo`: rgb vs late fusion, green-screen aug, held-out appearance; prints the table.

    ``overrides`` are StudyConfig fields (e.g. ``name="demo2"``).
    """
    cfg = StudyConfig(preset="demo", results_root=results_root, work_dir=work_dir, **overrides)
    out = run_study(cfg)
    print(out["markdown"].read_text())
    return out
