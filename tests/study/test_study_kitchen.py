"""The kitchen study's pieces without running it: presets, cells, shared encoders, eval jobs, the report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lerobot_normals.envs.franka_kitchen import TASK_NAMES
from lerobot_normals.study.config import StudyConfig
from lerobot_normals.study.evaluate import kitchen_env_kwargs
from lerobot_normals.study.grid import KITCHEN_ROWS, expand_kitchen_grid
from lerobot_normals.study.kitchen_report import kitchen_json, render_kitchen_markdown, write_kitchen_report
from lerobot_normals.study.pretrain import cell_encoders
from lerobot_normals.study.report import EvalRecord, StudyResults


def test_kitchen_presets_set_the_issue_sizes_and_the_vqbet_head() -> None:
    full = StudyConfig(preset="kitchen")
    assert full.env == "franka_kitchen"
    assert full.grid.rows == list(KITCHEN_ROWS) and full.grid.seeds == [0, 1, 2]
    assert full.eval.n_episodes >= 50 and full.eval.conditions == ["train"]
    assert full.data.image_size == 128 and full.data.episodes == 566
    assert full.train.chunk_size == 1 and full.train.policy_options["head"] == "vqbet"
    assert full.train.policy_options["camera"] == "front" and full.train.pretrain != "none"
    quick = StudyConfig(preset="kitchen_quick")
    assert len(quick.grid.rows) == 2 and quick.eval.n_episodes == 2 and quick.data.episodes == 1
    # the xArm presets keep their defaults for the fields the kitchen presets set
    xarm = StudyConfig(preset="quick")
    assert (xarm.env, xarm.train.chunk_size, xarm.train.lr, xarm.train.pretrain) == (
        "xarm_insertion",
        10,
        1e-4,
        "none",
    )


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"grid": {"rows": ["rgb_imagenet"]}}, "unknown kitchen row"),
        ({"grid": {"tasks": ["plug_in_socket"]}}, "apply to the xArm study only"),
        ({"train": {"pretrain": "none"}}, "--train.pretrain must name a method"),
        ({"eval": {"conditions": ["heldout"]}}, "the kitchen has one scene"),
        ({"data": {"image_size": 8}}, "data.image_size"),
    ],
)
def test_kitchen_config_errors_name_the_argument(overrides: dict, match: str) -> None:
    from lerobot_normals.study.config import DataOptions, EvalOptions, GridOptions, TrainOptions

    classes = {"grid": GridOptions, "train": TrainOptions, "eval": EvalOptions, "data": DataOptions}
    kwargs = {k: classes[k](**v) for k, v in overrides.items()}
    with pytest.raises(ValueError, match=match):
        StudyConfig(preset="kitchen_quick", **kwargs)


def test_kitchen_rows_outside_the_kitchen_are_refused() -> None:
    from lerobot_normals.study.config import GridOptions

    with pytest.raises(ValueError, match="need --env=franka_kitchen"):
        StudyConfig(preset="quick", grid=GridOptions(rows=["rgb_dynamo"]))


def test_kitchen_cells_take_their_rows_methods_and_share_encoders(tmp_path: Path) -> None:
    cells = expand_kitchen_grid(["rgb_dynamo", "late_dynamo_byol", "late_dynamo_dynamo"], [0, 1])
    assert [c.id for c in cells[:2]] == ["kitchen/rgb_dynamo/seed0", "kitchen/rgb_dynamo/seed1"]
    root = tmp_path / "data" / "kitchen_expert_ep1_px32" / "dataset"
    pretrain = {"method": "byol", "steps": 2, "batch_size": 4, "lr": 1e-4, "method_options": {}}
    dirs = {
        c.row: {m: d for _, m, d in cell_encoders(c, tmp_path, root, pretrain)} for c in cells if c.seed == 0
    }
    # the row's method wins over the study's (byol): the RGB encoder is DynaMo's in every row, one directory
    assert dirs["rgb_dynamo"]["rgb"] == dirs["late_dynamo_byol"]["rgb"] == dirs["late_dynamo_dynamo"]["rgb"]
    assert dirs["rgb_dynamo"]["rgb"].parent.name == "dynamo-rgb"
    assert dirs["late_dynamo_byol"]["normal"].parent.name == "byol-normal"
    assert dirs["late_dynamo_dynamo"]["normal"].parent.name == "dynamo-normal"
    with pytest.raises(ValueError, match="--grid.rows"):
        expand_kitchen_grid(["nope"], [0])


def test_kitchen_eval_env_gives_rgb_and_depth_only() -> None:
    from lerobot_normals.envs.configs import FrankaKitchenEnvConfig

    env = kitchen_env_kwargs(32, episode_length=6, robot_mesh_cell_mm=10.0)
    cfg = FrankaKitchenEnvConfig(**env)
    assert (cfg.normals, cfg.depth, cfg.episode_length, cfg.image_size) == (False, True, 6, 32)
    assert kitchen_env_kwargs(128) == {"image_size": 128, "depth": True, "normals": False}


def _records() -> list[EvalRecord]:
    scores = {
        "rgb_dynamo": {0: (3, 4, 2, 3), 1: (4, 4, 3, 2)},
        "late_dynamo_byol": {0: (4, 4, 3, 3), 1: (4, 4, 4, 2)},
        "normal_dynamo": {0: (1, 0, 2, 1), 1: (0, 1, 1, 2)},
    }
    return [
        EvalRecord(
            "kitchen",
            KITCHEN_ROWS[row].fusion,
            False,
            seed,
            "train",
            tuple(v >= 4 for v in done),
            row=row,
            tasks_completed=done,
        )
        for row, per_seed in scores.items()
        for seed, done in per_seed.items()
    ]


def test_kitchen_report_has_the_paper_column_and_paired_comparisons(tmp_path: Path) -> None:
    settings = {"preset": "kitchen", "episodes": 566, "n_episodes": 4, "seeds": [0, 1], "estimator": "depth"}
    results = StudyResults("k", _records(), settings)
    md = render_kitchen_markdown(results)
    assert "reduced run" in md  # 4 rollouts, 2 seeds
    assert "Scripted demos are cleaner than the paper's 566 human VR demos" in md
    # rgb_dynamo pools 3, 4, 2, 3, 4, 4, 3, 2 -> 3.125; the paper's 3.28 beside it
    assert "| RGB, DynaMo (`rgb_dynamo`) | RGB: DynaMo | 3.12 [" in md and "| 3.28 |" in md
    assert "| Normals, DynaMo (`normal_dynamo`) |" in md and "| 1.32 |" in md
    # paired: late - rgb = (1, 0, 1, 0, 0, 0, 1, 0) -> +0.38; the paper's 3.39 - 3.28 = +0.11
    assert "| `late_dynamo_byol` − `rgb_dynamo` | do BYOL normals added to DynaMo RGB help? | +0.38 [" in md
    assert "| +0.11 |" in md
    assert "## Per training seed" in md
    assert "each doing 4 tasks drawn from the scripted expert's tasks (not recorded)" in md
    six = [t for t in TASK_NAMES if t != "hinge cabinet"]
    for tasks, phrase in (
        (six, "from the 6 the expert does (not the hinge cabinet)"),
        (TASK_NAMES, "from all 7 tasks"),
    ):
        assert phrase in render_kitchen_markdown(
            StudyResults("k", _records(), {**settings, "demo_tasks": list(tasks)})
        )
    js = kitchen_json(results)
    rows = {r["row"]: r for r in js["rows"]}
    assert rows["rgb_dynamo"]["mean"] == pytest.approx(3.125) and rows["rgb_dynamo"]["paper"] == 3.28
    assert rows["late_dynamo_byol"]["at_least_4"]["successes"] == 5
    assert js["records"][0]["tasks_completed"] == [3, 4, 2, 3]
    out = write_kitchen_report(results, tmp_path / "k")
    assert json.loads(out["json"].read_text())["comparisons"][0]["n"] == 8
    assert out["plot"].stat().st_size > 0


def test_every_study_env_has_one_backend_and_the_runner_asks_it() -> None:
    from lerobot_normals.study import envs
    from lerobot_normals.study.grid import STUDY_ENVS

    assert set(envs.STUDY_ENV_BACKENDS) == set(STUDY_ENVS)
    xarm, kitchen = envs.backend("xarm_insertion"), envs.backend("franka_kitchen")
    assert "equidistant fisheye" in xarm.estimator_note("depth")
    assert "fixed camera" in kitchen.estimator_note("depth") and "DSINE" in kitchen.estimator_note("depth")
    assert xarm.estimator_note("dsine") == (
        "learned estimator `dsine` run live on the wrist RGB at training and evaluation"
    )
    assert "fixed camera's RGB" in kitchen.estimator_note("dsine")
    with pytest.raises(ValueError, match=r"unknown study env 'gym'.*franka_kitchen"):
        envs.backend("gym")
    # the runner holds no per-sim branch of its own
    import inspect

    from lerobot_normals.study import runner

    assert "franka_kitchen" not in inspect.getsource(runner).split('"""', 2)[2]


@pytest.mark.parametrize("states_kept", [True, False])
def test_the_kitchen_data_step_hands_a_killed_render_back_to_generate(
    tmp_path: Path, monkeypatch, states_kept: bool
) -> None:
    """A killed render's parts survive the rerun (generate takes them up) while its states file is there;
    without it the leftover is of other states and is removed. The generate subprocess is faked here;
    tests/envs/test_kitchen_demos.py runs the real resume."""
    from lerobot_normals.study import data
    from lerobot_normals.study.grid import kitchen_dataset_dir

    base = kitchen_dataset_dir(tmp_path, 3, 32, None)
    root = base / "dataset"
    partial, states = root.with_name("dataset.partial"), root.with_name("dataset.states.npz")
    (partial / "parts" / "part_0000").mkdir(parents=True)
    if states_kept:
        states.write_bytes(b"states")
    seen = {}

    def fake_generate(cmd, log, *, what):
        seen["cmd"], seen["partial_there"] = list(cmd), partial.exists()
        root.mkdir(parents=True)
        return 1.0

    monkeypatch.setattr(data, "run_logged", fake_generate)
    monkeypatch.setattr(data, "dataset_digest", lambda r: "digest")
    assert data.ensure_kitchen_dataset(tmp_path, 3, 32) == root
    assert seen["partial_there"] is states_kept
    assert (f"--kitchen.states_from={states}" in seen["cmd"]) is states_kept
    assert data.read_marker(base)["resumed"] is states_kept
