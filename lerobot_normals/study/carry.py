"""Cells carried over from the study's earlier report, when their work directory is not on this machine.

A study's work directory (datasets, checkpoints, eval logs: tens of GB for the vision grid) stays on the
machine that ran it; its report (``results/<name>/study.json``) is what gets committed. Without this
module, a study resumed on another machine, or after the work directory was lost, would redo every cell
the committed report already holds (the vision grid's first 8 cells: 9.6 h of the 2-core VM), and a
report rewritten before then would silently drop them. So :func:`load_earlier` reads the earlier report
that the run is about to overwrite, and the runner reuses its records for each cell that has **no trace
in the work directory** (a cell with any step there is resumed from it, as before).

Only results made with the same settings are carried: every setting of the report is compared but those
that describe one run rather than its results (:data:`RUN_KEYS`: the grid's extent, the budget, the
machine, the commit, the cost). A setting present in one report and not the other is a difference too
(a later commit's new setting may change results), so a report written before it is not carried; the
warning names the keys. A cell is carried only if the earlier report holds every condition this run
evaluates.

Cost: each report lists its cost in blocks (``compute_blocks``): one per cell for pretraining, training
and evaluation, one per dataset for its generation, each naming the cells it served. A block is carried
when every cell it names is carried (a dataset some of whose cells are in the work directory is counted
there). A report written before the blocks has one block: its whole ``compute_s`` over its cells.

Demos: each report lists the datasets its cells were trained on by content digest (``datasets``: name ->
one entry per digest, with its cells). Carried cells keep their entries; when this machine's copy of
the same dataset has another digest (the demos regenerated here differ from the ones the carried cells
saw), both entries stay and :func:`merge_datasets` warns, naming the dataset and both digests.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lerobot_normals.study.grid import Cell
from lerobot_normals.study.report import EvalRecord

__all__ = ["RUN_KEYS", "TRAIN_GROUPS", "Earlier", "load_earlier", "merge_datasets", "sum_blocks"]

logger = logging.getLogger(__name__)

#: settings that describe a run of the study, not its results: never compared
RUN_KEYS = frozenset(
    {
        "tasks",
        "fusions",
        "augs",
        "seeds",
        "rows",
        "conditions",
        "max_hours",
        "failed_cells",
        "not_run_cells",
        "carried_cells",
        "n_cells",
        "wall_s",
        "compute_s",
        "compute_blocks",
        "train_commits",
        "train_devices",
        "datasets",
        "machine",
        "git_commit",
        "estimator_note",  # the report's words on the estimator (a later commit may reword them)
    }
)

#: study.json's groupings of the cells by a field of their training marker: {key: (marker field, the
#: value of a cell that did not record it)}. Cells trained before commits were recorded are "unknown";
#: before devices were, "cpu" (the study's training was fixed to the CPU until its --device).
TRAIN_GROUPS: dict[str, tuple[str, str]] = {
    "train_commits": ("git_commit", "unknown"),
    "train_devices": ("device", "cpu"),
}

#: the seconds a block may hold (StudyConfig's cost categories)
COST_KINDS = ("data", "pretrain", "train", "eval")


@dataclass
class Earlier:
    """What an earlier report holds for its cells."""

    path: Path | None = None
    #: cell id -> its records (every condition the report evaluated)
    records: dict[str, list[EvalRecord]] = field(default_factory=dict)
    #: study.json key of TRAIN_GROUPS -> {cell id: its value} (a cell the report does not list: the
    #: group's value when unrecorded)
    train_groups: dict[str, dict[str, str]] = field(default_factory=lambda: {k: {} for k in TRAIN_GROUPS})
    #: [{"cells": [ids], "seconds": {kind: s}}]
    blocks: list[dict[str, Any]] = field(default_factory=list)
    #: dataset name -> [{"digest": sha256, "cells": [ids]}] (none in a report written before digests)
    datasets: dict[str, list[dict[str, Any]]] = field(default_factory=dict)

    def cell(self, cell: Cell, conditions: list[str]) -> list[EvalRecord] | None:
        """``cell``'s records on ``conditions`` (in that order), or None if one of them is missing."""
        by_condition = {r.condition: r for r in self.records.get(cell.id, ())}
        if any(c not in by_condition for c in conditions):
            return None
        return [by_condition[c] for c in conditions]

    def carried_blocks(self, carried: set[str]) -> list[dict[str, Any]]:
        """The blocks all of whose cells are carried."""
        return [b for b in self.blocks if b["cells"] and set(b["cells"]) <= carried]

    def carried_datasets(self, carried: set[str]) -> dict[str, list[dict[str, Any]]]:
        """The dataset entries of the carried cells (each entry keeps only its carried cells)."""
        out: dict[str, list[dict[str, Any]]] = {}
        for name, entries in self.datasets.items():
            for entry in entries:
                ids = [c for c in entry["cells"] if c in carried]
                if ids:
                    out.setdefault(name, []).append({"digest": entry["digest"], "cells": ids})
        return out


def _differences(earlier: dict[str, Any], now: dict[str, Any]) -> list[str]:
    keys = (set(earlier) | set(now)) - RUN_KEYS
    return sorted(k for k in keys if k not in earlier or k not in now or earlier[k] != now[k])


def _record(raw: dict[str, Any]) -> EvalRecord:
    return EvalRecord(
        task=raw["task"],
        fusion=raw["fusion"],
        aug=bool(raw["aug"]),
        seed=int(raw["seed"]),
        condition=raw["condition"],
        successes=tuple(bool(s) for s in raw["successes"]),
        row=raw.get("row"),
        tasks_completed=tuple(int(t) for t in raw.get("tasks_completed", ())),
    )


def load_earlier(path: str | Path, settings: dict[str, Any], *, warn: bool = True) -> Earlier:
    """The cells of the report at ``path`` if it was made with ``settings``' results settings; else none.

    A missing report gives none silently; one that cannot be read, or was made with other settings, gives
    none with a warning that says why (the run then redoes its cells and overwrites it, as without it);
    ``warn=False`` logs that at debug level (a caller that only looks).
    """
    log = logger.warning if warn else logger.debug
    path = Path(path)
    if not path.is_file():
        return Earlier()
    try:
        payload = json.loads(path.read_text())
        old = payload["settings"]
        records = [_record(r) for r in payload["records"]]
    except (OSError, ValueError, KeyError, TypeError) as err:
        log("earlier report %s cannot be read (%s): none of its cells is carried over", path, err)
        return Earlier()
    diff = _differences(old, settings)
    if diff:
        log(
            "earlier report %s was made with other settings (%s): none of its cells is carried over; "
            "this run writes its report there",
            path,
            ", ".join(f"{k}: {old.get(k, '<absent>')!r} -> {settings.get(k, '<absent>')!r}" for k in diff),
        )
        return Earlier()
    out = Earlier(path=path)
    for r in records:
        cell_id = Cell(r.task, r.fusion, r.aug, r.seed, row=r.row).id
        out.records.setdefault(cell_id, []).append(r)
    for key, groups in out.train_groups.items():
        for value, ids in (old.get(key) or {}).items():
            groups.update(dict.fromkeys(ids, value))
    if "compute_blocks" in old:
        out.blocks = [
            {"cells": list(b["cells"]), "seconds": {k: float(b["seconds"].get(k, 0.0)) for k in COST_KINDS}}
            for b in old["compute_blocks"]
        ]
    elif old.get("compute_s"):  # written before the blocks: one block over all its cells
        out.blocks = [
            {
                "cells": sorted(out.records),
                "seconds": {k: float(old["compute_s"].get(k, 0.0)) for k in COST_KINDS},
            }
        ]
    out.datasets = {
        name: [{"digest": str(e["digest"]), "cells": list(e["cells"])} for e in entries]
        for name, entries in (old.get("datasets") or {}).items()
    }
    return out


def merge_datasets(
    a: dict[str, list[dict[str, Any]]], b: dict[str, list[dict[str, Any]]]
) -> dict[str, list[dict[str, Any]]]:
    """``a`` and ``b``'s dataset entries together: cells of equal digests joined (in order, once each);
    a dataset left with two digests is logged as a warning (module docstring)."""
    out = {
        name: [{"digest": e["digest"], "cells": list(e["cells"])} for e in entries]
        for name, entries in a.items()
    }
    for name, entries in b.items():
        mine = out.setdefault(name, [])
        for entry in entries:
            same = next((e for e in mine if e["digest"] == entry["digest"]), None)
            if same is None:
                mine.append({"digest": entry["digest"], "cells": list(entry["cells"])})
            else:
                same["cells"] += [c for c in entry["cells"] if c not in same["cells"]]
        if len(mine) > 1:
            logger.warning(
                "dataset %s: its cells were trained on demos with %d different contents (digests %s); the "
                "regenerated demos differ from the earlier ones, so those cells are not on the same data",
                name,
                len(mine),
                ", ".join(f"{e['digest'][:12]} ({len(e['cells'])} cells)" for e in mine),
            )
    return out


def sum_blocks(blocks: list[dict[str, Any]]) -> dict[str, float]:
    """The study's ``compute_s``: every block's seconds summed per kind, and their total."""
    out = {k: sum(b["seconds"].get(k, 0.0) for b in blocks) for k in COST_KINDS}
    out["total"] = sum(out.values())
    return out
