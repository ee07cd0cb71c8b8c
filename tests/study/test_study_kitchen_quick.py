"""End to end: ``lerobot-normals study --preset=kitchen_quick`` (scripted kitchen demos, DynaMo and BYOL
pretraining, vqbet training on cached frozen features, lerobot-eval rollouts on franka_kitchen, report).

Checks the report's structure, not its numbers: one demo, a few steps of everything and two 6-step
rollouts per row say nothing about the method. 99 CPU-s (122 s of wall time beside a training job, 2-core
VM, 2026-12-18; 221 CPU-s when each of its seven steps was a fresh interpreter importing LeRobot), the
kitchen demo itself ~23 s. Marked slow, so not in ``make test`` (in it, a fresh clone's run went from
525 to 619 s, past that target's 10 min); CI runs it after ``make test`` with ``make test-smoke``.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lerobot_normals.scripts.study import main

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]


def test_kitchen_quick_runs_end_to_end_and_reports(tmp_path: Path) -> None:
    work, results = tmp_path / "work", tmp_path / "results"
    assert main(["--preset=kitchen_quick", f"--work_dir={work}", f"--results_root={results}"]) == 0
    out = results / "kitchen_quick"
    md = (out / "study.md").read_text()
    assert md.startswith("# Franka Kitchen study `kitchen_quick`")
    assert "reduced run" in md and "Scripted demos are cleaner" in md and "normals from depth" in md
    assert "| Row | Encoders pretrained with | Tasks completed (ours) | Paper |" in md
    assert "| RGB, DynaMo (`rgb_dynamo`) | RGB: DynaMo |" in md and "| 3.28 |" in md
    assert "(`late_dynamo_byol`) | RGB: DynaMo, normals: BYOL |" in md and "| 3.39 |" in md
    assert "`late_dynamo_byol` − `rgb_dynamo`" in md  # the paired comparison of the two rows
    js = json.loads((out / "study.json").read_text())
    rows = {r["row"]: r for r in js["rows"]}
    assert set(rows) == {"rgb_dynamo", "late_dynamo_byol"}
    for row in rows.values():
        assert row["n"] == 2 and len(row["per_seed"]["0"]) == 2
        assert all(isinstance(v, int) and 0 <= v <= 7 for v in row["per_seed"]["0"])
        assert row["ci95"][0] <= row["mean"] <= row["ci95"][1]
    assert (out / "study.png").stat().st_size > 0
    # the rows' RGB encoder is one DynaMo pretraining, the normal one BYOL's
    pretrained = sorted(p.parent.name for p in (work / "pretrain").glob("*/*/seed0"))
    assert pretrained == ["byol-normal", "dynamo-rgb"]
    # the policies are visuo_normal with the vqbet head on the front camera, without the state
    model = work / "train" / "kitchen" / "late_dynamo_byol" / "seed0" / "run" / "checkpoints" / "last"
    config = json.loads((model / "pretrained_model" / "config.json").read_text())
    assert (config["head"], config["fusion"], config["camera"], config["use_state"]) == (
        "vqbet",
        "late",
        "front",
        False,
    )
    # each rollout's score is its return: lerobot-eval's per-episode sum_rewards, the env's reward
    result = json.loads(
        (work / "eval" / "kitchen" / "rgb_dynamo" / "seed0" / "train" / "result.json").read_text()
    )
    assert result["tasks_completed"] == [int(round(r)) for r in result["returns"]]
    assert result["env"]["normals"] is False and result["env"]["episode_length"] == 6
