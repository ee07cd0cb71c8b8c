"""End to end (slow, ``RUN_SLOW=1``): the study's ACT rows, ``act`` and ``act_normal``, for real.

Real sim demos (2, 64 px), the normal images annotated beside them, LeRobot's ``lerobot-train
--policy.type=act`` for 2 steps per cell and LeRobot's eval loop for one held-out episode each; then the
checkpoints are checked: ACT on exactly its inputs, and the act_normal preprocessor's live step making,
from a demo's depth, the very normal image the policy was trained on. About 5 min on the loaded 2-core
VM (2026-12-17: most of it the eight subprocesses' start-up), so not part of the quick study
(``test_study_quick.py``), whose one shared run it would double.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from lerobot_normals.scripts.study import main
from lerobot_normals.study.markers import MARKER

pytestmark = pytest.mark.slow

NORMAL_IMAGE = "observation.images.wrist_normal"


def _ckpt(work: Path, fusion: str) -> Path:
    return (
        work
        / "train"
        / "plug_in_socket"
        / f"{fusion}-noaug"
        / "seed0"
        / "run"
        / "checkpoints"
        / "last"
        / "pretrained_model"
    )


def test_act_rows_train_evaluate_and_see_the_normals_they_were_trained_on(tmp_path: Path) -> None:
    from lerobot.datasets import LeRobotDataset
    from lerobot.processor import PolicyProcessorPipeline

    work, results = tmp_path / "work", tmp_path / "results"
    argv = [
        "--preset=quick",
        f"--work_dir={work}",
        f"--results_root={results}",
        "--grid.fusions=[act,act_normal]",
        "--grid.augs=[false]",
        "--train.steps=2",
        "--train.batch_size=2",
        "--train.log_freq=1",
        "--train.num_workers=0",
        "--eval.n_episodes=1",
    ]
    assert main(argv) == 0
    report = json.loads((results / "quick" / "study.json").read_text())
    assert report["settings"]["failed_cells"] == []
    assert {(p["fusion"], p["aug"], p["condition"], p["n"]) for p in report["pooled"]} == {
        ("act", False, "heldout", 1),
        ("act_normal", False, "heldout", 1),
    }

    inputs = {}
    for fusion in ("act", "act_normal"):
        config = json.loads((_ckpt(work, fusion) / "config.json").read_text())
        assert config["type"] == "act" and config["pretrained_backbone_weights"] is None
        inputs[fusion] = set(config["input_features"])
    assert inputs == {
        "act": {"observation.images.wrist", "observation.state"},
        "act_normal": {"observation.images.wrist", NORMAL_IMAGE, "observation.state"},
    }

    # one annotated copy beside the demos, and the live step in act_normal's preprocessor only
    data = sorted(p.name for p in (work / "data").iterdir())
    assert len(data) == 2 and data[1] == f"{data[0]}_normal_images_depth"
    annotated = work / "data" / data[1] / "dataset"
    pre = PolicyProcessorPipeline.from_pretrained(
        _ckpt(work, "act_normal"), config_filename="policy_preprocessor.json"
    )
    kinds = [type(s).__name__ for s in pre.steps]
    assert kinds.index("NormalEstimationProcessorStep") + 1 == kinds.index("NormalizerProcessorStep")
    plain = json.loads((_ckpt(work, "act") / "policy_preprocessor.json").read_text())
    assert "normal_estimation" not in [s["registry_name"] for s in plain["steps"]]

    # from a demo's depth in metres (the env's unit), the live step gives the stored training image
    step = pre.steps[kinds.index("NormalEstimationProcessorStep")]
    demos = LeRobotDataset("local/demos", root=work / "data" / data[0] / "dataset", depth_output_unit="m")
    stored = LeRobotDataset("local/annotated", root=annotated)
    for idx in (0, len(demos) - 1):
        item = demos[idx]
        keys = ("observation.images.wrist", "observation.images.wrist_depth")
        live = step.observation({k: item[k][None] for k in keys})[NORMAL_IMAGE][0]
        assert torch.equal(live, stored[idx][NORMAL_IMAGE]), idx

    # a rerun redoes nothing
    before = {str(p): p.stat().st_mtime_ns for p in work.rglob(MARKER)}
    assert len(before) == 2 + 2 + 2  # demos and normal images, two trainings, two evals
    assert main(argv) == 0
    assert {str(p): p.stat().st_mtime_ns for p in work.rglob(MARKER)} == before
