"""Resume: a rerun redoes nothing, and only unfinished steps are redone.

The step subprocesses are replaced by a fake that writes the artefacts each real step leaves behind
(a dataset folder, a checkpoint, eval results) and counts its calls; markers and skip logic are real.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from lerobot_normals.datasets.digest import dataset_digest
from lerobot_normals.envs.franka_kitchen.expert import EXPERT_TASKS
from lerobot_normals.study import data, evaluate, runner, train
from lerobot_normals.study import pretrain as study_pretrain
from lerobot_normals.study.config import EvalOptions, GridOptions, StudyConfig, TrainOptions
from lerobot_normals.study.markers import MARKER


class FakeSteps:
    """Each step "takes" these seconds: its wall time, and the eval rollouts' ``eval_s`` per condition."""

    SECONDS = {"generate": 60.0, "pretrain": 120.0, "train": 300.0, "eval_rollouts": 40.0}

    def __init__(self) -> None:
        self.calls: list[str] = []
        self.commands: list[list[str]] = []
        self.content = 0  # what the fake demos hold: a changed value is demos regenerated differently

    def __call__(self, cmd: list[str], log_path, *, what: str) -> float:
        self.calls.append(what)
        self.commands.append(list(cmd))
        if "generate" in cmd:
            root = Path(next(a.split("=", 1)[1] for a in cmd if a.startswith("--root=")))
            (root / "meta").mkdir(parents=True)
            (root / "meta" / "info.json").write_text(json.dumps({"fps": 6, "features": {}}))
            (root / "data").mkdir()
            frames = {"index": [0, 1], "action": [self.content, self.content + 1]}
            pq.write_table(pa.table(frames), root / "data" / "file-000.parquet")
        elif "pretrain" in cmd:
            out = Path(next(a.split("=", 1)[1] for a in cmd if a.startswith("--output_dir=")))
            out.mkdir(parents=True, exist_ok=True)
            (out / "encoder.safetensors").write_bytes(b"x")
            return self.SECONDS["pretrain"]
        elif cmd[-2] == "train":
            spec = json.loads(Path(cmd[-1]).read_text())
            if any(a.startswith("--resume=true") for a in spec["argv"]):
                out = Path(
                    next(a.split("=", 1)[1] for a in spec["argv"] if a.startswith("--config_path="))
                ).parents[3]
            else:
                out = Path(next(a.split("=", 1)[1] for a in spec["argv"] if a.startswith("--output_dir=")))
            ckpt = out / "checkpoints" / "000004" / "pretrained_model"
            ckpt.mkdir(parents=True, exist_ok=True)
            (ckpt / "model.safetensors").write_bytes(b"x")
            (ckpt / "train_config.json").write_text("{}")
            last = out / "checkpoints" / "last"
            if not last.exists():
                last.symlink_to("000004")
        else:
            spec = json.loads(Path(cmd[-1]).read_text())
            for job in spec["jobs"]:
                result = {"successes": [True] * job["n_episodes"], "eval_s": self.SECONDS["eval_rollouts"]}
                if job.get("env_type") == "franka_kitchen":  # the worker keeps each rollout's return
                    result["tasks_completed"] = [4] * job["n_episodes"]
                Path(job["output"]).write_text(json.dumps(result))
            return self.SECONDS["eval_rollouts"] * len(spec["jobs"]) + 5.0
        return self.SECONDS["generate" if "generate" in cmd else "train"]


@pytest.fixture
def fake(monkeypatch) -> FakeSteps:
    steps = FakeSteps()
    for module in (data, study_pretrain, train, evaluate):
        monkeypatch.setattr(module, "run_logged", steps)
    return steps


def _cfg(tmp_path: Path) -> StudyConfig:
    return StudyConfig(
        preset="quick",
        work_dir=str(tmp_path / "work"),
        results_root=str(tmp_path / "results"),
        grid=GridOptions(tasks=["plug_in_socket"], fusions=["rgb", "late"], augs=[False, True], seeds=[0]),
        eval=EvalOptions(conditions=["train", "heldout"]),
    )


def _markers(root: Path) -> dict[str, int]:
    return {str(p): p.stat().st_mtime_ns for p in root.rglob(MARKER)}


def test_second_run_redoes_nothing(tmp_path, fake) -> None:
    cfg = _cfg(tmp_path)
    runner.run_study(cfg)
    # 2 datasets (train, greenscreen appearance), 4 trainings, 4 evals (both conditions in one call each)
    assert sorted(w.split()[0] for w in fake.calls) == ["eval"] * 4 + ["generate"] * 2 + ["train"] * 4
    before = _markers(tmp_path / "work")
    assert len(before) == 2 + 4 + 4 * 2
    fake.calls.clear()
    out = runner.run_study(cfg)
    assert fake.calls == []
    assert _markers(tmp_path / "work") == before
    assert "100% [" in out["markdown"].read_text()


def test_only_unfinished_steps_are_redone(tmp_path, fake) -> None:
    cfg = _cfg(tmp_path)
    cfg.reuse_report = True  # a cell with a trace in the work directory is resumed, never carried
    runner.run_study(cfg)
    work = tmp_path / "work"
    late_aug = work / "train" / "plug_in_socket" / "late-aug" / "seed0"
    os.remove(late_aug / MARKER)  # as if training was killed after its last checkpoint
    os.remove(work / "eval" / "plug_in_socket" / "rgb-noaug" / "seed0" / "heldout" / MARKER)
    fake.calls.clear()
    runner.run_study(cfg)
    assert sorted(fake.calls) == sorted(
        [
            "train plug_in_socket/late-aug/seed0",
            "eval plug_in_socket/rgb-noaug/seed0 on ['heldout']",
        ]
    )
    spec = json.loads((late_aug / "train_spec.json").read_text())
    assert "--resume=true" in spec["argv"]  # resumed from the checkpoint, not restarted


def test_unfinished_dataset_is_regenerated_from_scratch(tmp_path, fake) -> None:
    cfg = _cfg(tmp_path)
    cfg.grid.augs = [False]
    cfg.grid.fusions = ["rgb"]
    runner.run_study(cfg)
    data_dir = next((tmp_path / "work" / "data").iterdir())
    os.remove(data_dir / MARKER)
    (data_dir / "dataset" / "half_written").write_text("")
    fake.calls.clear()
    runner.run_study(cfg)
    assert [w.split()[0] for w in fake.calls] == ["generate"]
    assert not (data_dir / "dataset" / "half_written").exists()


def test_changed_settings_are_refused_not_silently_reused(tmp_path, fake) -> None:
    cfg = _cfg(tmp_path)
    cfg.grid.augs, cfg.grid.fusions = [False], ["rgb"]
    runner.run_study(cfg)
    cfg.train.steps = cfg.train.steps + 1
    cfg.fail_fast = True
    with pytest.raises(ValueError, match="other settings"):
        runner.run_study(cfg)
    cfg.train.steps -= 1
    cfg.eval.n_episodes += 1
    with pytest.raises(ValueError, match="episodes"):
        runner.run_study(cfg)


def test_a_fixed_scene_study_uses_one_scene_for_demos_and_training_scene_and_is_not_mixed(
    tmp_path, fake
) -> None:
    cfg = _cfg(tmp_path)
    cfg.scene = "fixed"
    cfg.grid.augs, cfg.grid.fusions = [False], ["rgb"]
    cfg.eval.conditions = ["train", "heldout", "geometry_shift"]
    out = runner.run_study(cfg)
    work = tmp_path / "work"
    assert [d.name.split("_ep")[0] for d in (work / "data").iterdir()] == ["plug_in_socket_fixed"]
    spec = json.loads(
        (work / "eval" / "plug_in_socket" / "rgb-noaug" / "seed0" / "_spec" / "eval_spec.json").read_text()
    )
    assert [j["env"]["appearance"] for j in spec["jobs"]] == ["fixed", "heldout", "fixed"]
    assert all(j["env"]["normals"] is False for j in spec["jobs"])  # normals estimated live, as in training
    assert "Training scene: `fixed`" in out["markdown"].read_text()
    cfg.scene, cfg.fail_fast = "randomized", True
    with pytest.raises(ValueError, match="other settings"):
        runner.run_study(cfg)


def test_a_varied_placement_study_generates_shifted_demos_evaluates_shifted_and_is_not_mixed(
    tmp_path, fake, monkeypatch
) -> None:
    commands: list[list[str]] = []

    def recording(cmd, log_path, *, what):
        commands.append(list(cmd))
        return fake(cmd, log_path, what=what)

    monkeypatch.setattr(data, "run_logged", recording)
    cfg = _cfg(tmp_path)
    cfg.placement = "varied"
    cfg.grid.augs, cfg.grid.fusions = [False], ["rgb"]
    cfg.eval.conditions = ["train", "heldout"]
    out = runner.run_study(cfg)
    work = tmp_path / "work"
    assert [d.name.split("_ep")[0] for d in (work / "data").iterdir()] == ["plug_in_socket_train_varied"]
    assert "--geometry_shift=true" in commands[0]
    spec = json.loads(
        (work / "eval" / "plug_in_socket" / "rgb-noaug" / "seed0" / "_spec" / "eval_spec.json").read_text()
    )
    assert [(j["env"]["appearance"], j["env"]["geometry_shift"]) for j in spec["jobs"]] == [
        ("train", True),
        ("heldout", True),
    ]
    assert "Fixture placement: `varied`" in out["markdown"].read_text()
    assert "frozen randomly initialised ResNet-18" in out["markdown"].read_text()
    assert json.loads(out["json"].read_text())["settings"]["placement"] == "varied"
    cfg.placement, cfg.fail_fast = "nominal", True
    with pytest.raises(ValueError, match="other settings"):
        runner.run_study(cfg)


def test_a_trained_encoder_study_says_so_and_is_not_mixed_with_a_frozen_one(tmp_path, fake) -> None:
    cfg = _cfg(tmp_path)
    cfg.grid.augs, cfg.grid.fusions = [False], ["rgb"]
    cfg.train.freeze_encoder = False
    out = runner.run_study(cfg)
    assert "ResNet-18 trained end to end (not frozen" in out["markdown"].read_text()
    assert json.loads(out["json"].read_text())["settings"]["freeze_encoder"] is False
    cfg.train.freeze_encoder, cfg.fail_fast = True, True
    with pytest.raises(ValueError, match="other settings"):
        runner.run_study(cfg)


def _train_argv(work: Path, cell_id: str) -> list[str]:
    return json.loads((work / "train" / cell_id / "train_spec.json").read_text())["argv"]


def test_a_pretrained_encoder_study_pretrains_each_encoder_once_and_trains_on_it(tmp_path, fake) -> None:
    cfg = _cfg(tmp_path)
    cfg.grid.fusions = ["rgb", "late", "early"]
    cfg.train.pretrain, cfg.train.pretrain_steps = "byol", 7
    out = runner.run_study(cfg)
    work = Path(cfg.work_dir)
    pretrains = [c for c in fake.calls if c.startswith("pretrain")]
    # per data (noaug, aug): rgb (shared by rgb and late fusion), normal (late), early
    assert len(pretrains) == 6 and len(set(pretrains)) == 6
    encoders = sorted(
        p.parent.relative_to(work / "pretrain").as_posix() for p in work.rglob("encoder.safetensors")
    )
    assert [e.split("/", 1)[1] for e in encoders] == [
        "byol-early/seed0/run",
        "byol-normal/seed0/run",
        "byol-rgb/seed0/run",
    ] * 2
    late = _train_argv(work, "plug_in_socket/late-noaug/seed0")
    assert "--policy.encoder_init=path" in late and "--policy.encoder_init=random" not in late
    rgb_path = next(a.split("=", 1)[1] for a in late if a.startswith("--policy.rgb_encoder_path="))
    assert rgb_path == next(
        a.split("=", 1)[1]
        for a in _train_argv(work, "plug_in_socket/rgb-noaug/seed0")
        if a.startswith("--policy.rgb_encoder_path=")
    )
    assert "byol-rgb" in rgb_path and any(
        "byol-normal" in a for a in late if a.startswith("--policy.normal_encoder_path=")
    )
    assert any(
        "byol-early" in a
        for a in _train_argv(work, "plug_in_socket/early-aug/seed0")
        if a.startswith("--policy.rgb_encoder_path=")
    )
    # the pretraining flags: normals recomputed as the policy computes them; aug rows key out the green
    markers = {
        d.relative_to(work / "pretrain").as_posix(): json.loads((d / MARKER).read_text())
        for d in (work / "pretrain").glob("*/*/seed0")
    }
    early_aug = next(
        m["argv"] for k, m in markers.items() if "greenscreen" in k and k.endswith("byol-early/seed0")
    )
    assert "--recompute_normals=true" in early_aug and "--steps=7" in early_aug and "--seed=1000" in early_aug
    assert '"greenscreen_p": 0.5' in next(a for a in early_aug if a.startswith("--method_options="))
    rgb_noaug = next(
        m["argv"] for k, m in markers.items() if "greenscreen" not in k and k.endswith("byol-rgb/seed0")
    )
    assert not any(a.startswith(("--normal_estimator", "--intrinsics")) for a in rgb_noaug)
    assert "greenscreen_p" not in next(a for a in rgb_noaug if a.startswith("--method_options="))

    report = out["markdown"].read_text()
    assert (
        "frozen ResNet-18 pretrained with BYOL on each cell's own demos (7 steps at batch 32, seeded by the "
        "cell; two augmented views of a frame, spatial only for normals)"
    ) in report
    assert "encoder pretraining 12.0" in report  # 6 encoders x 120 s
    assert json.loads(out["json"].read_text())["settings"]["pretrain"]["method"] == "byol"

    fake.calls.clear()
    runner.run_study(cfg)
    assert fake.calls == []  # nothing redone
    cfg.train.pretrain_steps, cfg.fail_fast = 8, True
    with pytest.raises(ValueError, match="other settings"):
        runner.run_study(cfg)


def test_an_interrupted_pretraining_resumes(tmp_path, fake, monkeypatch) -> None:
    cfg = _cfg(tmp_path)
    cfg.grid.fusions, cfg.grid.augs = ["normal"], [False]
    cfg.train.pretrain = "byol"
    cfg.reuse_report = True  # its encoder's run directory is a trace: resumed, not carried
    runner.run_study(cfg)
    work = Path(cfg.work_dir)
    (encoder_dir,) = (work / "pretrain").glob("*/byol-normal/seed0")
    # killed while pretraining: its run directory is there, its marker and the cell's training are not
    (encoder_dir / MARKER).unlink()
    shutil.rmtree(work / "train")
    seen = []

    def record(cmd, log_path, *, what):
        seen.append(cmd)
        return fake(cmd, log_path, what=what)

    monkeypatch.setattr(study_pretrain, "run_logged", record)
    runner.run_study(cfg)
    assert [("--resume=true" in c, "--resume=false" in c) for c in seen] == [(True, False)]
    assert json.loads((encoder_dir / MARKER).read_text())["resumed"] is True


#: small networks, so that the config's check (it builds each method once) stays quick
SMALL_METHODS = {
    "byol": {"hidden_dim": 64, "projection_dim": 32},
    "dynamo": {"dim": 24, "n_layers": 1, "n_heads": 2},
}


def test_the_papers_recipe_pretrains_rgb_with_dynamo_and_normals_with_byol(tmp_path, fake) -> None:
    """``--train.pretrain=byol --train.pretrain_by_modality='{rgb: dynamo}'``: each encoder with its own method
    and only that method's options."""
    cfg = StudyConfig(
        preset="quick",
        work_dir=str(tmp_path / "work"),
        results_root=str(tmp_path / "results"),
        grid=GridOptions(tasks=["plug_in_socket"], fusions=["rgb", "late"], augs=[False], seeds=[0]),
        train=TrainOptions(
            pretrain="byol",
            pretrain_by_modality={"rgb": "dynamo"},
            pretrain_options={**SMALL_METHODS, "greenscreen_p": 0.0},
        ),
    )
    out = runner.run_study(cfg)
    work = Path(cfg.work_dir)
    markers = {
        d.parent.name: json.loads((d / MARKER).read_text())["argv"]
        for d in (work / "pretrain").glob("*/*/seed0")
    }
    assert sorted(markers) == [
        "byol-normal",
        "dynamo-rgb",
    ]  # rgb and late fusion share the DynaMo RGB encoder
    options = {
        k: json.loads(next(a.split("=", 1)[1] for a in v if a.startswith("--method_options=")))
        for k, v in markers.items()
    }
    assert options == {
        "dynamo-rgb": {**SMALL_METHODS["dynamo"], "greenscreen_p": 0.0},
        "byol-normal": {**SMALL_METHODS["byol"], "greenscreen_p": 0.0},
    }
    assert "--method=dynamo" in markers["dynamo-rgb"] and "--method=byol" in markers["byol-normal"]
    late = _train_argv(work, "plug_in_socket/late-noaug/seed0")
    assert any("dynamo-rgb" in a for a in late if a.startswith("--policy.rgb_encoder_path="))
    assert any("byol-normal" in a for a in late if a.startswith("--policy.normal_encoder_path="))
    report = out["markdown"].read_text()
    assert (
        "frozen ResNet-18s pretrained with DynaMo (the RGB encoder; windows of consecutive frames, no augmentation) and BYOL "
        "(the normal encoder; two augmented views of a frame, spatial only for normals) on each cell's own demos"
    ) in report
    assert "encoder pretraining 4.0" in report  # 2 encoders x 120 s
    assert json.loads(out["json"].read_text())["settings"]["pretrain"]["modality_methods"] == {
        "rgb": "dynamo"
    }
    fake.calls.clear()
    runner.run_study(cfg)
    assert fake.calls == []


@pytest.mark.parametrize(
    ("train", "message"),
    [
        ({"pretrain_by_modality": {"rgb": "dynamo"}}, r"needs --train.pretrain .*got 'none'"),
        (
            {"pretrain": "byol", "pretrain_by_modality": {"depth": "dynamo"}},
            r"unknown modality 'depth'; valid: \['rgb'",
        ),
        (
            {"pretrain": "byol", "pretrain_by_modality": {"rgb": "mae"}},
            r"unknown method 'mae' for 'rgb'; valid: \['byol'",
        ),
        (
            {
                "pretrain": "byol",
                "pretrain_by_modality": {"rgb": "dynamo"},
                "pretrain_options": {"dynamo": {"hidden_dim": 8}},
            },
            r"train.pretrain_options: .*not options of 'dynamo'",
        ),
        (
            {"pretrain": "byol", "pretrain_options": {"byol": {"augmentation": {"crop_p": 2.0}}}},
            r"crop_p: expected a probability",
        ),
    ],
)
def test_bad_per_modality_pretraining_is_refused(tmp_path, train, message) -> None:
    with pytest.raises(ValueError, match=message):
        StudyConfig(preset="quick", work_dir=str(tmp_path), train=TrainOptions(**train))


def test_an_unknown_fusion_with_pretraining_is_refused_by_name(tmp_path) -> None:
    cfg = StudyConfig(
        preset="quick",
        work_dir=str(tmp_path),
        grid=GridOptions(fusions=["rgbd"]),
        train=TrainOptions(pretrain="byol", pretrain_options=SMALL_METHODS),
    )
    with pytest.raises(ValueError, match=r"unknown fusion\(s\) \['rgbd'\]"):
        runner.run_study(cfg)


def test_unknown_pretraining_method_is_refused(tmp_path) -> None:
    with pytest.raises(
        ValueError, match=r"train.pretrain: unknown method 'simclr'; valid: \['none', 'byol', 'dynamo'\]"
    ):
        StudyConfig(preset="quick", work_dir=str(tmp_path), train=TrainOptions(pretrain="simclr"))


def test_max_hours_stops_new_cells_and_reports_the_rest_as_not_run(tmp_path, fake, monkeypatch) -> None:
    cfg = _cfg(tmp_path)
    cfg.grid.augs = [False]  # two cells: rgb-noaug, late-noaug
    clock = iter([0.0, 10.0, 7200.0])  # start, before cell 1, before cell 2
    monkeypatch.setattr(runner, "_now", lambda: next(clock))
    cfg.max_hours = 1.0
    out = runner.run_study(cfg)
    assert [w.split()[0] for w in fake.calls] == ["generate", "train", "eval"]  # only the first cell ran
    md = out["markdown"].read_text()
    assert "Partial run: 1 of 2 cells finished" in md and "`plug_in_socket/late-noaug/seed0`" in md
    report = json.loads(out["json"].read_text())
    assert report["settings"]["not_run_cells"] == ["plug_in_socket/late-noaug/seed0"]

    # Past the budget, a finished cell still counts (reusing it costs nothing); rerunning goes on.
    monkeypatch.setattr(runner, "_now", lambda: 0.0)
    fake.calls.clear()
    out = runner.run_study(cfg)
    assert [w.split()[0] for w in fake.calls] == ["train", "eval"]
    assert "Partial run" not in out["markdown"].read_text()
    clock = iter([0.0, 7200.0, 7200.0])  # past the budget at once: both cells are finished, both count
    monkeypatch.setattr(runner, "_now", lambda: next(clock))
    fake.calls.clear()
    out = runner.run_study(cfg)
    assert fake.calls == [] and "Partial run" not in out["markdown"].read_text()


def test_time_of_a_study_run_in_pieces_sums_every_piece(tmp_path, fake, monkeypatch) -> None:
    cfg = _cfg(tmp_path)
    cfg.grid.augs = [False]  # two cells sharing one dataset, two conditions each
    clock = iter([0.0, 10.0, 7200.0])
    monkeypatch.setattr(runner, "_now", lambda: next(clock))
    cfg.max_hours = 1.0
    first = json.loads(runner.run_study(cfg)["json"].read_text())["settings"]["compute_s"]
    assert first == {"data": 60.0, "pretrain": 0.0, "train": 300.0, "eval": 80.0, "total": 440.0}
    monkeypatch.setattr(runner, "_now", lambda: 0.0)
    out = runner.run_study(cfg)
    total = json.loads(out["json"].read_text())["settings"]["compute_s"]
    # the dataset counts once; each cell's training and its two conditions' rollouts count
    assert total == {"data": 60.0, "pretrain": 0.0, "train": 600.0, "eval": 160.0, "total": 820.0}
    assert "summed over every run that made them: 13.7 min" in out["markdown"].read_text()


def test_report_names_the_code_each_cell_was_trained_with(tmp_path, fake, monkeypatch) -> None:
    cfg = _cfg(tmp_path)
    cfg.grid.augs, cfg.grid.fusions = [False], ["rgb"]
    monkeypatch.setattr(train, "source_commit", lambda: "abc1234-dirty")
    runner.run_study(cfg)
    cfg.grid.fusions = ["rgb", "late"]
    monkeypatch.setattr(train, "source_commit", lambda: "def5678")
    out = runner.run_study(cfg)
    commits = json.loads(out["json"].read_text())["settings"]["train_commits"]
    assert commits == {
        "abc1234-dirty": ["plug_in_socket/rgb-noaug/seed0"],
        "def5678": ["plug_in_socket/late-noaug/seed0"],
    }
    md = out["markdown"].read_text()
    assert "`abc1234-dirty` (1 cell); `def5678` (1 cell)" in md


def test_data_and_cells_made_with_an_older_state_encoding_are_not_reused(tmp_path, fake) -> None:
    cfg = _cfg(tmp_path)
    cfg.grid.augs, cfg.grid.fusions = [False], ["rgb"]
    cfg.fail_fast = True
    runner.run_study(cfg)
    work = tmp_path / "work"
    data_marker = next((work / "data").iterdir()) / MARKER
    train_marker = work / "train" / "plug_in_socket" / "rgb-noaug" / "seed0" / MARKER
    for marker, field in ((data_marker, "state_convention"), (train_marker, "settings")):
        payload = json.loads(marker.read_text())
        if field == "settings":
            payload["settings"].pop("state_convention")  # as written before the encoding was recorded
        else:
            payload.pop(field)
        original = marker.read_text()
        marker.write_text(json.dumps(payload))
        with pytest.raises(ValueError, match="state encoding" if field != "settings" else "other settings"):
            runner.run_study(cfg)
        marker.write_text(original)
    runner.run_study(cfg)  # both markers restored: reused again


def test_data_and_cells_from_before_the_fisheye_camera_model_are_not_reused(tmp_path, fake) -> None:
    """Old data: nearest-remapped depth and no recorded camera; old cells: pinhole back-projection."""
    cfg = _cfg(tmp_path)
    cfg.grid.augs, cfg.grid.fusions = [False], ["late"]
    cfg.fail_fast = True
    runner.run_study(cfg)
    work = tmp_path / "work"
    data_marker = next((work / "data").iterdir()) / MARKER
    train_marker = work / "train" / "plug_in_socket" / "late-noaug" / "seed0" / MARKER
    for marker, match in (
        (data_marker, "wrist depth is a .nearest-neighbour remap"),
        (train_marker, "other settings"),
    ):
        original = marker.read_text()
        payload = json.loads(original)
        (payload["settings"] if marker == train_marker else payload).pop(
            "camera_convention" if marker == train_marker else "depth_convention"
        )
        marker.write_text(json.dumps(payload))
        with pytest.raises(ValueError, match=match):
            runner.run_study(cfg)
        marker.write_text(original)
    runner.run_study(cfg)  # both markers restored: reused again


def test_source_commit_is_dirty_only_for_changes_to_the_package(monkeypatch) -> None:
    import subprocess

    from lerobot_normals.study import subproc

    calls = []

    def fake_run(cmd, **kwargs):
        calls.append((cmd, kwargs["cwd"]))
        out = "abc1234\n" if "rev-parse" in cmd else status
        return subprocess.CompletedProcess(cmd, 0, stdout=out, stderr="")

    monkeypatch.setattr(subproc.subprocess, "run", fake_run)
    status = ""
    assert subproc.source_commit() == "abc1234"
    status = " M lerobot_normals/study/grid.py\n"
    assert subproc.source_commit() == "abc1234-dirty"
    package = Path(subproc.__file__).resolve().parents[1]
    assert all(cwd == package for _, cwd in calls) and calls[-1][0][-2:] == [
        "--",
        ".",
    ]  # scoped to the package


def _rewrite_marker(path: Path, edit) -> None:
    payload = json.loads(path.read_text())
    edit(payload)
    path.write_text(json.dumps(payload))


def test_encoders_and_cells_of_an_older_pretraining_recipe_are_refused_not_reused(tmp_path, fake) -> None:
    """A DynaMo encoder made with the old covariance term (recipe 1, which recorded no recipe) is not
    this code's DynaMo: neither it nor a cell trained on it is reused."""
    cfg = _cfg(tmp_path)
    cfg.grid.augs, cfg.grid.fusions = [False], ["rgb"]
    cfg.train.pretrain, cfg.fail_fast = "dynamo", True
    runner.run_study(cfg)
    work = tmp_path / "work"
    (encoder_marker,) = (work / "pretrain").rglob(MARKER)
    assert json.loads(encoder_marker.read_text())["recipe"] == 2
    train_marker = work / "train" / "plug_in_socket" / "rgb-noaug" / "seed0" / MARKER
    assert json.loads(train_marker.read_text())["settings"]["pretrain"]["recipes"] == {"dynamo": 2}
    fake.calls.clear()
    runner.run_study(cfg)
    assert fake.calls == []  # same recipe: all reused

    # as the markers of a study run before recipes were recorded read
    _rewrite_marker(encoder_marker, lambda m: m.pop("recipe"))
    _rewrite_marker(train_marker, lambda m: m["settings"]["pretrain"].pop("recipes"))
    with pytest.raises(ValueError, match="other settings"):  # the trained cell
        runner.run_study(cfg)
    shutil.rmtree(train_marker.parent)  # no trained cell: the cached encoder itself is refused
    with pytest.raises(ValueError, match=r"its encoder is dynamo recipe 1, this code pretrains recipe 2"):
        runner.run_study(cfg)
    assert not any("pretrain" in call for call in fake.calls)  # and not silently redone over either


def test_pretraining_takes_the_policy_s_input_normalization() -> None:
    from lerobot_normals.study.grid import Cell

    cell = Cell(task="plug_in_socket", fusion="late", aug=False, seed=0)
    pretrain = {"method": "byol", "steps": 2, "batch_size": 2, "lr": 1e-3, "method_options": {}}

    def options(**kwargs) -> dict:
        s = train.TrainSettings(steps=1, batch_size=2, pretrain=pretrain, **kwargs)
        argv = study_pretrain.pretrain_argv(cell, "normal", "/d/dataset", "/o", s)
        return json.loads(next(a.split("=", 1)[1] for a in argv if a.startswith("--method_options=")))

    assert options() == {}  # unset: the flags of studies from before the option
    assert options(policy_options={"input_normalization": "paper"}) == {"input_normalization": "paper"}
    pretrain["method_options"] = {"input_normalization": "none"}
    with pytest.raises(ValueError, match=r"the encoders must be pretrained with the policy's"):
        options(policy_options={"input_normalization": "paper"})


def test_the_kitchen_study_runs_through_the_same_steps_and_resumes(tmp_path, fake) -> None:
    """``env=franka_kitchen`` through the runner (its backend's cells, data step and report), fake steps."""
    cfg = StudyConfig(
        preset="kitchen_quick", work_dir=str(tmp_path / "work"), results_root=str(tmp_path / "results")
    )
    out = runner.run_study(cfg)
    kinds = sorted(w.split()[0] for w in fake.calls)
    n_cells = len(cfg.grid.rows) * len(cfg.grid.seeds)
    # one kitchen dataset for every cell, one training and one evaluation per cell
    assert kinds.count("generate") == 1 and kinds.count("train") == kinds.count("eval") == n_cells
    report = json.loads(out["json"].read_text())
    assert report["settings"]["env"] == "franka_kitchen"
    # the demos' task set is recorded and passed to generate explicitly (the expert's, declared once)
    assert report["settings"]["demo_tasks"] == list(EXPERT_TASKS) and len(EXPERT_TASKS) == 7
    assert f"--kitchen.tasks=[{','.join(EXPERT_TASKS)}]" in fake.commands[0]
    assert "fixed camera" in report["settings"]["estimator_note"]
    assert "4.00" in out["markdown"].read_text()  # every fake rollout completed 4 tasks
    fake.calls.clear()
    runner.run_study(cfg)
    assert fake.calls == []
    # demos drawn from other tasks (a marker from before the hinge cabinet joined: no "tasks") are refused
    marker = next((tmp_path / "work" / "data").iterdir()) / MARKER
    payload = json.loads(marker.read_text())
    payload.pop("tasks")
    marker.write_text(json.dumps(payload))
    with pytest.raises(ValueError, match="'tasks': None"):
        runner.run_study(cfg)


def _report(cfg: StudyConfig) -> dict:
    return json.loads((Path(cfg.results_root) / cfg.name / "study.json").read_text())


def test_a_new_work_directory_goes_on_from_the_committed_report(tmp_path, fake, monkeypatch) -> None:
    """The work directory lost (or another machine): the report's cells are carried, only new ones run."""
    cfg = _cfg(tmp_path)
    cfg.reuse_report = True
    cfg.grid.augs, cfg.grid.fusions = [False], ["rgb"]
    monkeypatch.setattr(train, "source_commit", lambda: "abc1234")
    runner.run_study(cfg)
    first = _report(cfg)
    shutil.rmtree(tmp_path / "work")
    fake.calls.clear()
    out = runner.run_study(cfg)  # nothing to run: the one cell is carried, records and cost unchanged
    assert fake.calls == []
    again = _report(cfg)
    assert again["records"] == first["records"]
    assert again["settings"]["carried_cells"] == ["plug_in_socket/rgb-noaug/seed0"]
    assert again["settings"]["compute_s"] == first["settings"]["compute_s"]
    assert again["settings"]["train_commits"] == {"abc1234": ["plug_in_socket/rgb-noaug/seed0"]}
    assert "1 of the cells is carried over" in out["markdown"].read_text()

    cfg.grid.fusions = ["rgb", "late"]  # a new cell: its dataset is generated again here
    monkeypatch.setattr(train, "source_commit", lambda: "def5678")
    runner.run_study(cfg)
    assert [w.split()[0] for w in fake.calls] == ["generate", "train", "eval"]
    s = _report(cfg)["settings"]
    assert s["carried_cells"] == ["plug_in_socket/rgb-noaug/seed0"]
    # each dataset made counts (here twice, once per machine), each cell's training and rollouts once
    assert s["compute_s"] == {"data": 120.0, "pretrain": 0.0, "train": 600.0, "eval": 160.0, "total": 880.0}
    assert s["train_commits"] == {
        "def5678": ["plug_in_socket/late-noaug/seed0"],
        "abc1234": ["plug_in_socket/rgb-noaug/seed0"],
    }
    assert len(_report(cfg)["records"]) == 4  # two cells x two conditions

    fake.calls.clear()  # the next run carries the first cell again and reuses the second from disk
    runner.run_study(cfg)
    assert fake.calls == [] and _report(cfg)["settings"]["compute_s"]["total"] == 880.0


def test_a_report_written_before_cost_blocks_carries_its_cost_whole(tmp_path, fake) -> None:
    cfg = _cfg(tmp_path)
    cfg.reuse_report = True
    cfg.grid.augs = [False]
    runner.run_study(cfg)
    path = Path(cfg.results_root) / cfg.name / "study.json"
    report = json.loads(path.read_text())
    del report["settings"]["compute_blocks"], report["settings"]["carried_cells"]
    path.write_text(json.dumps(report))
    shutil.rmtree(tmp_path / "work")
    fake.calls.clear()
    runner.run_study(cfg)
    assert fake.calls == []
    s = _report(cfg)["settings"]
    assert s["compute_s"] == report["settings"]["compute_s"]
    assert s["compute_blocks"] == [
        {
            "cells": ["plug_in_socket/late-noaug/seed0", "plug_in_socket/rgb-noaug/seed0"],
            "seconds": {"data": 60.0, "pretrain": 0.0, "train": 600.0, "eval": 160.0},
        }
    ]


def test_cells_are_not_carried_when_settings_or_conditions_differ(tmp_path, fake, caplog) -> None:
    cfg = _cfg(tmp_path)
    cfg.reuse_report = True
    cfg.grid.augs, cfg.grid.fusions = [False], ["rgb"]
    runner.run_study(cfg)
    shutil.rmtree(tmp_path / "work")
    fake.calls.clear()
    cfg.eval.conditions = ["train", "heldout", "greenscreen"]  # the report lacks greenscreen: run again
    runner.run_study(cfg)
    assert [w.split()[0] for w in fake.calls] == ["generate", "train", "eval"]
    assert _report(cfg)["settings"]["carried_cells"] == []

    shutil.rmtree(tmp_path / "work")
    fake.calls.clear()
    cfg.train.steps += 1  # a result setting differs: nothing is carried, the warning names it
    with caplog.at_level("WARNING", logger="lerobot_normals.study.carry"):
        runner.run_study(cfg)
    assert [w.split()[0] for w in fake.calls] == ["generate", "train", "eval"]
    assert "made with other settings (steps:" in caplog.text

    shutil.rmtree(tmp_path / "work")
    fake.calls.clear()
    caplog.clear()
    cfg.reuse_report = False  # same settings now, but reuse off (the default): redone, silently
    with caplog.at_level("WARNING"):
        runner.run_study(cfg)
    assert [w.split()[0] for w in fake.calls] == ["generate", "train", "eval"]
    assert _report(cfg)["settings"]["carried_cells"] == [] and caplog.text == ""

    shutil.rmtree(tmp_path / "work")
    fake.calls.clear()
    cfg.max_hours = 10.0  # a run in pieces would overwrite the report with fewer cells: it warns first
    with caplog.at_level("WARNING", logger="lerobot_normals.study.runner"):
        runner.run_study(cfg)
    assert [w.split()[0] for w in fake.calls] == ["generate", "train", "eval"]
    assert "holds 1 cell(s) made with these settings" in caplog.text and "--reuse_report=true" in caplog.text


def test_an_unreadable_earlier_report_is_not_carried(tmp_path, fake, caplog) -> None:
    cfg = _cfg(tmp_path)
    cfg.reuse_report = True
    cfg.grid.augs, cfg.grid.fusions = [False], ["rgb"]
    path = Path(cfg.results_root) / cfg.name / "study.json"
    path.parent.mkdir(parents=True)
    path.write_text("{not json")
    with caplog.at_level("WARNING", logger="lerobot_normals.study.carry"):
        runner.run_study(cfg)
    assert f"earlier report {path} cannot be read" in caplog.text
    assert [w.split()[0] for w in fake.calls] == ["generate", "train", "eval"]


def test_the_report_lists_each_dataset_by_content_digest_with_its_cells(tmp_path, fake) -> None:
    cfg = _cfg(tmp_path)
    out = runner.run_study(cfg)
    datasets = _report(cfg)["settings"]["datasets"]
    work = tmp_path / "work" / "data"
    assert sorted(datasets) == sorted(p.name for p in work.iterdir())  # the train and greenscreen demos
    for name, entries in datasets.items():
        (entry,) = entries
        assert entry["digest"] == dataset_digest(work / name / "dataset")
        assert len(entry["cells"]) == 2 and all(
            ("-aug/" in c) == ("greenscreen" in name) for c in entry["cells"]
        )
    assert len({e[0]["digest"] for e in datasets.values()}) == 1  # the fake demos hold equal frames
    text = out["markdown"].read_text()
    assert "Demos the cells were trained on, by content digest" in text and "two contents" not in text


def test_a_marker_written_before_digests_gets_one_and_keeps_its_time(tmp_path, fake) -> None:
    cfg = _cfg(tmp_path)
    cfg.grid.augs, cfg.grid.fusions = [False], ["rgb"]
    runner.run_study(cfg)
    marker = next((tmp_path / "work" / "data").iterdir()) / MARKER
    payload = json.loads(marker.read_text())
    digest = payload.pop("digest")
    marker.write_text(json.dumps(payload))
    fake.calls.clear()
    runner.run_study(cfg)
    assert fake.calls == []  # nothing redone
    again = json.loads(marker.read_text())
    assert again == {**payload, "digest": digest}  # finished_at unchanged: normal images stay valid


def test_carried_cells_on_demos_regenerated_differently_are_flagged(tmp_path, fake, caplog) -> None:
    """The work directory lost; a new cell regenerates the same dataset: equal frames join the carried
    cells' entry, different frames make a second entry, a warning and a flag in the report."""
    cfg = _cfg(tmp_path)
    cfg.reuse_report = True
    cfg.grid.augs, cfg.grid.fusions = [False], ["rgb"]
    runner.run_study(cfg)
    (name,) = _report(cfg)["settings"]["datasets"]
    first = _report(cfg)["settings"]["datasets"][name][0]["digest"]
    shutil.rmtree(tmp_path / "work")
    cfg.grid.fusions = ["rgb", "late"]
    runner.run_study(cfg)  # regenerated with the same content
    assert _report(cfg)["settings"]["datasets"] == {
        name: [
            {"digest": first, "cells": ["plug_in_socket/late-noaug/seed0", "plug_in_socket/rgb-noaug/seed0"]}
        ]
    }

    shutil.rmtree(tmp_path / "work")
    fake.content = 7  # the demos come out differently on this machine
    cfg.grid.fusions = ["rgb", "late", "early"]
    with caplog.at_level("WARNING", logger="lerobot_normals.study.carry"):
        out = runner.run_study(cfg)
    entries = _report(cfg)["settings"]["datasets"][name]
    assert [e["cells"] for e in entries] == [
        ["plug_in_socket/early-noaug/seed0"],
        ["plug_in_socket/late-noaug/seed0", "plug_in_socket/rgb-noaug/seed0"],
    ]
    assert entries[0]["digest"] != first == entries[1]["digest"]
    assert f"dataset {name}: its cells were trained on demos with 2 different contents" in caplog.text
    assert "two contents: these cells were not trained on the same demos" in out["markdown"].read_text()


def test_the_device_reaches_every_step_and_cells_are_reused_on_another_device(
    tmp_path, fake, monkeypatch
) -> None:
    """--device goes to pretraining, training (a resumed one too) and the eval rollouts; each training
    marker records it and the report lists it, but it is not a setting: a cell finished on a GPU is
    reused by a CPU run, which adds its own cells beside it."""
    cfg = _cfg(tmp_path)
    cfg.grid.fusions, cfg.grid.augs = ["rgb"], [False]
    cfg.train.pretrain = "byol"
    cfg.device = "cuda:1"  # resolve_device ran in __post_init__ (on "cpu"); this machine has no GPU
    monkeypatch.setattr(runner, "_machine", lambda device="cpu": f"test machine on {device}")
    out = runner.run_study(cfg)
    work = Path(cfg.work_dir)
    cell = "plug_in_socket/rgb-noaug/seed0"
    assert "--policy.device=cuda:1" in _train_argv(work, cell)
    pretrain_cmd = next(c for c in fake.commands if "pretrain" in c)
    assert pretrain_cmd[-1] == "--device=cuda:1"
    pretrain_marker = json.loads(next((work / "pretrain").rglob(MARKER)).read_text())
    assert not any(a.startswith("--device") for a in pretrain_marker["argv"])  # not a recorded flag
    eval_spec = json.loads(next(work.rglob("eval_spec.json")).read_text())
    assert eval_spec["device"] == "cuda:1"
    assert json.loads((work / "train" / cell / MARKER).read_text())["device"] == "cuda:1"
    settings = json.loads(out["json"].read_text())["settings"]
    assert settings["train_devices"] == {"cuda:1": [cell]}
    assert settings["machine"] == "test machine on cuda:1"
    assert "Devices the cells were trained on: `cuda:1` (1 cell)." in out["markdown"].read_text()

    fake.calls.clear()
    cfg.device = "cpu"
    cfg.grid.fusions = ["rgb", "normal"]
    out = runner.run_study(cfg)
    assert not any(c.endswith(cell) or c.startswith(f"eval {cell}") for c in fake.calls)  # reused
    assert "train plug_in_socket/normal-noaug/seed0" in fake.calls
    assert "--policy.device=cpu" in _train_argv(work, "plug_in_socket/normal-noaug/seed0")
    devices = json.loads(out["json"].read_text())["settings"]["train_devices"]
    assert devices == {"cpu": ["plug_in_socket/normal-noaug/seed0"], "cuda:1": [cell]}
    assert "`cpu` (1 cell); `cuda:1` (1 cell)" in out["markdown"].read_text()

    # a training killed after its last checkpoint resumes on the device of the run that takes it up
    os.remove(work / "train" / cell / MARKER)
    cfg.device = "cuda"
    runner.run_study(cfg)
    resumed = _train_argv(work, cell)
    assert "--resume=true" in resumed and resumed[-1] == "--policy.device=cuda"


def test_a_cpu_only_report_has_no_device_line_and_old_cells_count_as_cpu(tmp_path, fake) -> None:
    cfg = _cfg(tmp_path)
    cfg.grid.fusions, cfg.grid.augs = ["rgb"], [False]
    runner.run_study(cfg)
    marker = Path(cfg.work_dir) / "train" / "plug_in_socket" / "rgb-noaug" / "seed0" / MARKER
    recorded = json.loads(marker.read_text())
    del recorded["device"]  # as written before the study's --device
    marker.write_text(json.dumps(recorded))
    out = runner.run_study(cfg)
    assert json.loads(out["json"].read_text())["settings"]["train_devices"] == {
        "cpu": ["plug_in_socket/rgb-noaug/seed0"]
    }
    assert "Devices the cells were trained on" not in out["markdown"].read_text()
