"""End to end: ``lerobot-normals study --preset=quick`` (real sim data, pretraining, LeRobot training, eval).

Checks the pipeline, not the numbers: one tiny late-fusion policy (green-screen aug) gets BYOL-pretrained
encoders (real pretraining subprocesses, a few steps), is trained for a few steps and evaluated for two
episodes on the held-out appearance; then the same command is rerun and must redo nothing. Why one run:
a study is minutes of CPU, and the report, the trained policy, the pretrained encoders and resuming can
all be checked on the same one (a module-scoped fixture; the rerun check comes last because it runs the
command again). Why late fusion alone (the preset's grid): it has both trunks, so it carries every
step of the pipeline (RGB and normal pretraining, the green-screen step, the live depth->normals step);
an rgb cell beside it ran only a subset of the same steps, for 42% more of this module's CPU time (244
against 172 CPU-s, benchmarks/RESULTS.md, issue 23). What only an rgb cell showed is checked without
one: its flags (no normal estimator: test_study_worker.py::test_train_flags_per_cell), the policy's
step list without an estimator (tests/policies/test_visuo_normal_cli.py, a real lerobot-train), and the
RGB encoder rgb and late cells share (test_study_resume.py::
test_a_pretrained_encoder_study_pretrains_each_encoder_once_and_trains_on_it).
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from lerobot_normals.envs.xarm_insertion.fisheye import DEPTH_CONVENTION
from lerobot_normals.scripts.study import main
from lerobot_normals.study.markers import MARKER

# The first test carries the whole study (the module fixture): 3.5 min on the idle 2-core VM, 10+ min
# (past the suite's 600 s) when the VM also ran a training job beside `make test`'s two workers
# (2026-12-17). So this module gets 1800 s, not the suite's per-test 600 s: the idle 3.5 min times the
# 3x by which machines differ in speed times the 3x of a loaded VM (31 min). Those were the two-cell preset
# (rgb and late) before issue 23; the one late cell now costs less, so the bound is kept with more room.
pytestmark = pytest.mark.timeout(1800)


def _markers(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob(MARKER)}


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory) -> SimpleNamespace:
    root = tmp_path_factory.mktemp("quick_study")
    work, results = root / "work", root / "results"
    argv = [
        "--preset=quick",
        f"--work_dir={work}",
        f"--results_root={results}",
        "--train.pretrain=byol",
        "--train.pretrain_steps=3",
        "--train.pretrain_batch_size=4",
        "--train.pretrain_options={hidden_dim: 64, projection_dim: 32}",
        # one DataLoader worker, not the default two: lerobot-train spawns its workers and each imports
        # LeRobot afresh (~14 CPU-s, the cost of a whole 20-step cell on a 2-core machine); one still runs
        # the study's training through a spawned worker, with the patched dataset reader unpickled there
        "--train.num_workers=1",
    ]
    assert main(argv) == 0
    return SimpleNamespace(work=work, results=results, argv=argv)


def _checkpoint(work: Path, fusion: str) -> Path:
    return work / "train" / "plug_in_socket" / f"{fusion}-aug" / "seed0" / "run" / "checkpoints" / "last"


def test_quick_preset_report(quick_study) -> None:
    results = quick_study.results
    report = json.loads((results / "quick" / "study.json").read_text())
    pooled = {(p["fusion"], p["aug"], p["condition"]): p for p in report["pooled"]}
    assert set(pooled) == {("late", True, "heldout")}
    for p in pooled.values():
        assert p["n"] == 2 and 0 <= p["successes"] <= 2
        assert 0.0 <= p["ci95"][0] <= p["rate"] <= p["ci95"][1] <= 1.0
    assert report["settings"]["failed_cells"] == [] and report["settings"]["pretrain"]["steps"] == 3
    md = (results / "quick" / "study.md").read_text()
    assert "## Table 1" in md and "| Plug in socket | late | yes |" in md
    assert "pretrained with BYOL" in md
    assert (results / "quick" / "study.png").stat().st_size > 0


def gen_depth_convention(work) -> str:
    return json.loads(next((work / "data").glob("*/" + MARKER)).read_text())["depth_convention"]


def test_quick_preset_policy_carries_its_processor_steps(quick_study) -> None:
    """The augmented policy carries the green-screen step; late fusion estimates normals from depth, live."""
    pre = json.loads(
        (_checkpoint(quick_study.work, "late") / "pretrained_model" / "policy_preprocessor.json").read_text()
    )
    late = {s.get("registry_name"): s.get("config", {}) for s in pre["steps"]}
    assert late["greenscreen_augment"]["p"] > 0
    assert (
        late["normal_estimation"]["estimator"] == "depth" and late["normal_estimation"]["overwrite"] is True
    )
    # the camera generate recorded with the data (the sim's 64 px equidistant fisheye) reached the saved step
    est = late["normal_estimation"]
    assert est["camera_model"] == "equidistant" and est["intrinsics"][0][2] == (64 - 1) / 2
    assert gen_depth_convention(quick_study.work) == DEPTH_CONVENTION
    # Data for the augmented rows is rendered with the green screen.
    gen = json.loads(next((quick_study.work / "data").glob("*greenscreen*/" + MARKER)).read_text())
    assert gen["appearance"] == "greenscreen" and gen["episodes"] == 2


def test_quick_preset_policy_holds_its_byol_encoders_frozen(quick_study) -> None:
    """``--train.pretrain=byol``: the trained policy holds both pretrained encoders, frozen, bit for bit."""
    from safetensors.torch import load_file

    from lerobot_normals.ssl.pretrain import read_encoder_metadata

    ckpt = _checkpoint(quick_study.work, "late") / "pretrained_model"
    config = json.loads((ckpt / "config.json").read_text())
    assert config["encoder_init"] == "path" and config["freeze_encoder"] is True
    model = load_file(str(ckpt / "model.safetensors"))
    for field, trunk, modality in (
        ("rgb_encoder_path", "rgb_encoder", "rgb"),
        ("normal_encoder_path", "normal_encoder", "normal"),
    ):
        encoder_file = Path(config[field])
        assert read_encoder_metadata(encoder_file)["modality"] == modality
        # the study's own pretraining directory for that modality (byol-rgb, byol-normal)
        pretrained = encoder_file.resolve().relative_to((quick_study.work / "pretrain").resolve())
        assert pretrained.parts[1] == f"byol-{modality}", pretrained
        encoder = load_file(str(encoder_file))
        assert all(torch.equal(model[f"encoder.{trunk}.{k}"], v) for k, v in encoder.items()), field


def test_quick_preset_rerun_redoes_nothing(quick_study) -> None:
    work = quick_study.work
    before = _markers(work)
    assert len(before) == 1 + 2 + 1 + 1  # one dataset, two pretrained encoders, one training, one eval
    assert main(quick_study.argv) == 0
    assert _markers(work) == before  # nothing was redone
