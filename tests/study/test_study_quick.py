"""End to end: ``lerobot-normals study --preset=quick`` (real sim data, LeRobot training and eval).

Checks the pipeline, not the numbers: two tiny policies (rgb and late fusion, green-screen aug) are
trained for a few steps and evaluated for two episodes on the held-out appearance. Then the same
command is rerun and must redo nothing.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from lerobot_normals.scripts.study import main
from lerobot_normals.study.markers import MARKER


def _markers(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob(MARKER)}


def test_quick_preset_end_to_end_and_resume(tmp_path: Path) -> None:
    work, results = tmp_path / "work", tmp_path / "results"
    argv = ["--preset=quick", f"--work_dir={work}", f"--results_root={results}"]
    assert main(argv) == 0

    report = json.loads((results / "quick" / "study.json").read_text())
    pooled = {(p["fusion"], p["aug"], p["condition"]): p for p in report["pooled"]}
    assert set(pooled) == {("rgb", True, "heldout"), ("late", True, "heldout")}
    for p in pooled.values():
        assert p["n"] == 2 and 0 <= p["successes"] <= 2
        assert 0.0 <= p["ci95"][0] <= p["rate"] <= p["ci95"][1] <= 1.0
    assert report["settings"]["failed_cells"] == []
    md = (results / "quick" / "study.md").read_text()
    assert "## Table 1" in md and "| Plug in socket | late | yes |" in md
    assert (results / "quick" / "study.png").stat().st_size > 0

    # The augmented policies carry the green-screen step; late fusion estimates normals from depth, live.
    def steps(fusion: str) -> dict[str, dict]:
        ckpt = work / "train" / "plug_in_socket" / f"{fusion}-aug" / "seed0" / "run" / "checkpoints" / "last"
        pre = json.loads((ckpt / "pretrained_model" / "policy_preprocessor.json").read_text())
        return {s.get("registry_name"): s.get("config", {}) for s in pre["steps"]}

    late, rgb = steps("late"), steps("rgb")
    assert late["greenscreen_augment"]["p"] > 0 and rgb["greenscreen_augment"]["p"] > 0
    assert late["normal_estimation"]["estimator"] == "depth" and late["normal_estimation"]["overwrite"] is True
    assert "normal_estimation" not in rgb
    # Data for the augmented rows is rendered with the green screen.
    gen = json.loads(next((work / "data").glob("*greenscreen*/" + MARKER)).read_text())
    assert gen["appearance"] == "greenscreen" and gen["episodes"] == 2

    before = _markers(work)
    assert len(before) == 1 + 2 + 2  # one dataset, two trainings, two evals
    assert main(argv) == 0
    assert _markers(work) == before  # nothing was redone


def test_quick_preset_with_byol_pretrained_encoders(tmp_path: Path) -> None:
    """``--train.pretrain=byol``: real pretraining subprocesses, whose encoders the trained policy holds, frozen."""
    from safetensors.torch import load_file

    from lerobot_normals.ssl.pretrain import read_encoder_metadata

    work, results = tmp_path / "work", tmp_path / "results"
    argv = ["--preset=quick", f"--work_dir={work}", f"--results_root={results}", "--grid.fusions=[late]",
            "--train.pretrain=byol", "--train.pretrain_steps=3", "--train.pretrain_batch_size=4",
            "--train.pretrain_options={hidden_dim: 64, projection_dim: 32}"]
    assert main(argv) == 0
    report = json.loads((results / "quick" / "study.json").read_text())
    assert report["settings"]["failed_cells"] == [] and report["settings"]["pretrain"]["steps"] == 3
    assert "pretrained with BYOL" in (results / "quick" / "study.md").read_text()

    ckpt = work / "train" / "plug_in_socket" / "late-aug" / "seed0" / "run" / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((ckpt / "config.json").read_text())
    assert config["encoder_init"] == "path" and config["freeze_encoder"] is True
    model = load_file(str(ckpt / "model.safetensors"))
    for field, trunk, modality in (("rgb_encoder_path", "rgb_encoder", "rgb"),
                                   ("normal_encoder_path", "normal_encoder", "normal")):
        encoder_file = Path(config[field])
        assert read_encoder_metadata(encoder_file)["modality"] == modality
        encoder = load_file(str(encoder_file))
        assert all(torch.equal(model[f"encoder.{trunk}.{k}"], v) for k, v in encoder.items())
