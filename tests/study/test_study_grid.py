"""Grid expansion, artefact paths, eval seeding and preset resolution."""

from __future__ import annotations

import draccus
import pytest
from draccus.utils import ParsingError

from lerobot_normals.study.config import (
    PRESETS,
    DataOptions,
    EvalOptions,
    GridOptions,
    StudyConfig,
    TrainOptions,
    coerce_policy_options,
)
from lerobot_normals.study.evaluate import eval_seed
from lerobot_normals.study.grid import (
    ACT_FUSIONS,
    CONDITIONS,
    FUSIONS,
    PLACEMENTS,
    TASKS,
    Cell,
    condition_env_kwargs,
    data_appearance,
    dataset_dir,
    expand_grid,
)


def test_full_grid_is_the_product() -> None:
    cells = expand_grid(TASKS, FUSIONS, [False, True], [0, 1, 2])
    # the blind fusion sees no image and ACT has no green-screen step: neither has an augmented cell
    assert len(cells) == 3 * (4 * 2 + 1 + 2) * 3
    assert len({c.id for c in cells}) == len(cells)
    assert {c.fusion for c in cells} == set(FUSIONS)
    assert {(c.aug, c.appearance) for c in cells} == {(False, "train"), (True, "greenscreen")}
    assert not [c for c in cells if c.fusion in ("none", *ACT_FUSIONS) and c.aug]
    # asked for alone, the augmented blind cell is kept (the grid would be empty otherwise)
    assert [c.aug for c in expand_grid(["plug_in_socket"], ["none"], [True], [0])] == [True]


def test_act_rows_are_plain_cells_with_their_own_ids() -> None:
    cells = expand_grid(["plug_in_socket"], ["rgb", "act", "act_normal"], [False, True], [0])
    assert [c.id for c in cells] == [
        "plug_in_socket/rgb-noaug/seed0",
        "plug_in_socket/act-noaug/seed0",
        "plug_in_socket/act_normal-noaug/seed0",
        "plug_in_socket/rgb-aug/seed0",
    ]
    assert len({c.train_dir("w") for c in cells}) == len(cells)
    # augmented rows only: an ACT row would have no cell at all, which is refused with the fix
    with pytest.raises(ValueError, match=r"\['act_normal'\] have no augmented row.*add false to --grid.augs"):
        expand_grid(["plug_in_socket"], ["rgb", "act_normal"], [True], [0])


def test_normal_images_sit_beside_their_demos_keyed_by_estimator(tmp_path) -> None:
    from lerobot_normals.study.grid import normal_images_dir

    data = dataset_dir(tmp_path, "plug_in_socket", "train", 50, 64)
    depth, dsine = normal_images_dir(data, "depth"), normal_images_dir(data, "dsine")
    assert depth.parent == data.parent and depth.name.startswith(data.name) and depth != dsine


def test_grid_subsets_dedupe_and_keep_order() -> None:
    cells = expand_grid(["card_swipe"], ["late", "rgb", "late"], [True, True], [1, 0, 1])
    assert [(c.fusion, c.seed) for c in cells] == [("late", 1), ("late", 0), ("rgb", 1), ("rgb", 0)]
    assert all(c.task == "card_swipe" and c.aug for c in cells)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"tasks": ["peg_in_hole"], "fusions": ["rgb"]},
        {"tasks": ["card_swipe"], "fusions": ["mid"]},
        {"tasks": [], "fusions": ["rgb"]},
    ],
)
def test_grid_rejects_unknown_or_empty(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        expand_grid(kwargs["tasks"], kwargs["fusions"], [False], [0])


def test_cell_paths_separate_everything(tmp_path) -> None:
    a = Cell("usb_insertion", "early", False, 0)
    b = Cell("usb_insertion", "early", True, 0)
    assert a.train_dir(tmp_path) != b.train_dir(tmp_path)
    assert a.eval_dir(tmp_path, "heldout") != a.eval_dir(tmp_path, "train")
    assert data_appearance(True) == "greenscreen" and data_appearance(False) == "train"


def test_eval_seeds_pair_rows_and_never_hit_demo_seeds() -> None:
    seeds = {(c, s): eval_seed(c, s) for c in CONDITIONS for s in range(3)}
    assert len(set(seeds.values())) == len(seeds)
    assert min(seeds.values()) >= 100_000  # demos use seeds 0, 1, 2, ...
    # a condition added later leaves the earlier conditions' episodes (and finished results) as they were
    assert [eval_seed(c, 2) for c in ("train", "heldout", "geometry_shift")] == [102_000, 112_000, 122_000]


def test_green_background_condition_is_opt_in_for_the_paper_preset() -> None:
    assert condition_env_kwargs("greenscreen") == {"appearance": "greenscreen", "geometry_shift": False}
    assert condition_env_kwargs("greenscreen", "fixed")["appearance"] == "greenscreen"
    assert StudyConfig(preset="paper").eval.conditions == ["train", "heldout", "geometry_shift"]
    assert StudyConfig(preset="full").eval.conditions == list(CONDITIONS)
    assert (
        "greenscreen"
        in StudyConfig(
            preset="paper", eval=EvalOptions(conditions=["heldout", "greenscreen"])
        ).eval.conditions
    )


def test_presets_fill_unset_fields_and_flags_win() -> None:
    cfg = draccus.parse(
        config_class=StudyConfig, args=["--preset=quick", "--train.steps=33", "--grid.seeds=[4,5]"]
    )
    assert cfg.train.steps == 33
    assert cfg.grid.seeds == [4, 5]
    assert cfg.train.batch_size == PRESETS["quick"]["train"]["batch_size"]
    assert cfg.data.episodes == PRESETS["quick"]["data"]["episodes"]
    assert cfg.name == "quick" and cfg.work_dir == "outputs/study/quick"
    full = StudyConfig()
    assert full.preset == "full" and full.eval.n_episodes >= 50 and full.data.episodes == 50
    assert len(expand_grid(full.grid.tasks, full.grid.fusions, full.grid.augs, full.grid.seeds)) == 72


def test_demo_preset_is_the_issue_s_demo() -> None:
    cfg = StudyConfig(preset="demo")
    assert cfg.grid.tasks == ["plug_in_socket"] and cfg.grid.fusions == ["rgb", "late"]
    assert cfg.grid.augs == [True] and cfg.eval.conditions == ["heldout"]


def test_bad_preset_or_condition_is_rejected() -> None:
    with pytest.raises(ValueError):
        StudyConfig(preset="huge")
    # draccus wraps the config's ValueError; its chained cause names the bad condition
    with pytest.raises(ParsingError) as err:
        draccus.parse(config_class=StudyConfig, args=["--preset=quick", "--eval.conditions=[night]"])
    assert "night" in str(err.value.__cause__ or err.value)


def test_policy_options_parse_from_the_command_line_and_typos_are_refused() -> None:
    cfg = draccus.parse(
        config_class=StudyConfig,
        args=["--preset=quick", "--train.policy_options={n_layers: 2, dim_feedforward: 512}"],
    )
    assert cfg.train.policy_options == {"n_layers": 2, "dim_feedforward": 512}
    with pytest.raises(ValueError, match=r"\['n_layer'\] are not visuo_normal options"):
        StudyConfig(preset="quick", train=TrainOptions(policy_options={"n_layer": 2}))


def test_policy_options_numbers_given_as_yaml_strings_become_numbers() -> None:
    # YAML 1.1 reads `1e-4` (an exponent without a decimal point) as a string; the preset's value is the
    # float 0.0001, and both must give the same recorded settings, or a cell trained from the command line
    # is refused by the preset's run as "other settings"
    cfg = draccus.parse(
        config_class=StudyConfig,
        args=["--preset=vision", "--train.policy_options={optimizer_lr_encoder: 1e-4, spatial_layer: 2}"],
    )
    assert cfg.train.policy_options == {"optimizer_lr_encoder": 1e-4, "spatial_layer": 2}
    assert type(cfg.train.policy_options["optimizer_lr_encoder"]) is float
    preset = StudyConfig(preset="vision").train.policy_options
    assert cfg.train.policy_options["optimizer_lr_encoder"] == preset["optimizer_lr_encoder"]
    opts = coerce_policy_options({"spatial_layer": "3", "dropout": "0.2", "pooling": "spatial_softmax"})
    assert opts == {"spatial_layer": 3, "dropout": 0.2, "pooling": "spatial_softmax"}
    assert type(opts["spatial_layer"]) is int
    with pytest.raises(ValueError, match=r"optimizer_lr_encoder='fast' is not a number.*a float"):
        coerce_policy_options({"optimizer_lr_encoder": "fast"})
    with pytest.raises(ValueError, match=r"spatial_layer='2.5' is not a number.*an int"):
        coerce_policy_options({"spatial_layer": "2.5"})


def test_fixed_scene_trains_and_tests_on_one_scene_but_keeps_the_heldout_backgrounds() -> None:
    cells = expand_grid(["plug_in_socket"], ["rgb"], [False, True], [0], scene="fixed")
    assert {(c.aug, c.appearance) for c in cells} == {(False, "fixed"), (True, "greenscreen")}
    assert (
        cells[0].id == Cell("plug_in_socket", "rgb", False, 0).id
    )  # the scene is a study setting, not a cell id
    assert condition_env_kwargs("train", "fixed") == {"appearance": "fixed", "geometry_shift": False}
    assert condition_env_kwargs("geometry_shift", "fixed") == {"appearance": "fixed", "geometry_shift": True}
    assert (
        condition_env_kwargs("heldout", "fixed") == condition_env_kwargs("heldout") == CONDITIONS["heldout"]
    )
    assert condition_env_kwargs("train") == {"appearance": "train", "geometry_shift": False}
    assert data_appearance(False) == "train"
    with pytest.raises(ValueError, match="unknown scene 'lab'.*randomized.*fixed"):
        expand_grid(["plug_in_socket"], ["rgb"], [False], [0], scene="lab")
    with pytest.raises(ValueError, match="unknown scene 'lab'"):
        StudyConfig(preset="quick", scene="lab")


def test_varied_placement_shifts_the_fixture_in_every_condition_and_keys_its_own_data() -> None:
    cells = expand_grid(["plug_in_socket"], ["rgb"], [False], [0], placement="varied")
    assert cells[0].placement == "varied" and cells[0].id == Cell("plug_in_socket", "rgb", False, 0).id
    for cond in CONDITIONS:
        varied = condition_env_kwargs(cond, placement="varied")
        assert varied == {**condition_env_kwargs(cond), "geometry_shift": True}
    assert condition_env_kwargs("train", "fixed", "varied") == {"appearance": "fixed", "geometry_shift": True}
    assert condition_env_kwargs("heldout")["geometry_shift"] is False  # nominal: only geometry_shift moves it
    nominal = dataset_dir("w", "plug_in_socket", "train", 50, 64)
    assert nominal.name == "plug_in_socket_train_ep50_px64"  # unchanged, so earlier work dirs are reused
    assert (
        dataset_dir("w", "plug_in_socket", "train", 50, 64, "varied").name
        == "plug_in_socket_train_varied_ep50_px64"
    )
    with pytest.raises(ValueError, match="unknown placement 'moving'.*nominal.*varied"):
        expand_grid(["plug_in_socket"], ["rgb"], [False], [0], placement="moving")
    with pytest.raises(ValueError, match="unknown placement 'moving'"):
        StudyConfig(preset="quick", placement="moving")


def test_varied_beyond_trains_on_the_range_and_shifts_beyond_it() -> None:
    train = condition_env_kwargs("train", placement="varied_beyond")
    # the same fixture range as varied, but the start box no longer follows the fixture
    assert train == {**condition_env_kwargs("train", placement="varied"), "start_frame": "nominal"}
    assert condition_env_kwargs("heldout", placement="varied_beyond")["geometry_shift"] is True
    shifted = condition_env_kwargs("geometry_shift", placement="varied_beyond")
    assert shifted == {
        "appearance": "train",
        "geometry_shift": True,
        "shift_range": [1.0, 1.5],
        "start_frame": "nominal",
    }
    # other demos, so another dataset
    assert (
        dataset_dir("w", "plug_in_socket", "train", 50, 64, "varied_beyond").name
        == "plug_in_socket_train_varied_beyond_ep50_px64"
    )
    assert PLACEMENTS["varied_beyond"].train == PLACEMENTS["varied"].train


def test_clearance_keys_its_data_and_is_checked_against_every_task() -> None:
    wide = dataset_dir("w", "plug_in_socket", "train", 50, 64, "varied", clearance_mm=3.0)
    assert wide.name == "plug_in_socket_train_varied_c3mm_ep50_px64"
    assert dataset_dir("w", "plug_in_socket", "train", 50, 64, clearance_mm=2.5).name.endswith(
        "_c2.5mm_ep50_px64"
    )
    cfg = StudyConfig(preset="quick", clearance_mm=3.0, train=TrainOptions(n_action_steps=5))
    assert cfg.clearance_mm == 3.0 and cfg.train.n_action_steps == 5
    with pytest.raises(ValueError, match=r"clearance_mm=9.0: clearance: expected a gap per side"):
        StudyConfig(preset="quick", clearance_mm=9.0)
    with pytest.raises(ValueError, match=r"n_action_steps must be in \[1, train.chunk_size=10\], got 11"):
        StudyConfig(preset="quick", train=TrainOptions(n_action_steps=11))


def test_the_vision_preset_sets_its_placement_and_opening_and_flags_still_win() -> None:
    cfg = StudyConfig(preset="vision")
    assert cfg.scene == "fixed" and cfg.placement == "wide" and cfg.clearance_mm == 3.0
    assert "none" in cfg.grid.fusions and set(cfg.eval.conditions) == set(CONDITIONS)
    # sized by the pilots (results/README.md): encoders trained end to end, stage-2 keypoints, 200 demos
    assert cfg.train.freeze_encoder is False and cfg.train.steps == 6000 and cfg.data.episodes == 200
    assert cfg.train.policy_options["pooling"] == "spatial_softmax"
    assert cfg.train.policy_options["spatial_layer"] == 2
    frozen = StudyConfig(preset="vision", train=TrainOptions(freeze_encoder=True, policy_options={}))
    assert frozen.train.freeze_encoder is True and frozen.train.policy_options == {}
    mine = StudyConfig(preset="vision", scene="randomized", placement="varied", clearance_mm=2.0)
    assert mine.scene == "randomized" and mine.placement == "varied" and mine.clearance_mm == 2.0
    # the other presets keep the tasks as designed
    paper = StudyConfig(preset="paper")
    assert paper.scene == "randomized" and paper.placement == "nominal" and paper.clearance_mm is None
    # a preset's values are copied, never shared: editing one config leaves the preset alone
    cfg.grid.fusions.append("x")
    assert "x" not in PRESETS["vision"]["grid"]["fusions"]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"data": DataOptions(episodes=0)}, r"--data\.episodes=0: must be an integer >= 1"),
        (
            {"data": DataOptions(image_size=16)},
            r"--data\.image_size=16: the xArm sim's wrist fisheye takes 32 to 512",
        ),
        ({"train": TrainOptions(steps=0)}, r"--train\.steps=0: must be an integer >= 1"),
        ({"train": TrainOptions(batch_size=0)}, r"--train\.batch_size=0: must be an integer >= 1"),
        ({"train": TrainOptions(chunk_size=0)}, r"--train\.chunk_size=0: must be an integer >= 1"),
        ({"train": TrainOptions(num_workers=-1)}, r"--train\.num_workers=-1: must be an integer >= 0"),
        ({"train": TrainOptions(lr=-1e-4)}, r"--train\.lr=-0\.0001: must be a finite learning rate > 0"),
        ({"train": TrainOptions(lr=float("inf"))}, r"--train\.lr=inf: must be a finite"),
        (
            {"train": TrainOptions(pretrain="byol", pretrain_lr=0.0)},
            r"--train\.pretrain_lr=0\.0: must be a finite learning rate > 0",
        ),
        ({"train": TrainOptions(greenscreen_p=1.5)}, r"--train\.greenscreen_p=1\.5: must be a probability"),
        ({"eval": EvalOptions(n_episodes=0)}, r"--eval\.n_episodes=0: must be an integer >= 1"),
        ({"eval": EvalOptions(batch_size=0)}, r"--eval\.batch_size=0: must be an integer >= 1"),
        ({"eval": EvalOptions(episode_length=0)}, r"--eval\.episode_length=0: must be an integer >= 1"),
        ({"grid": GridOptions(seeds=[0, -2])}, r"--grid\.seeds\[1\]=-2: must be an integer >= 0"),
        ({"max_hours": -0.5}, r"--max_hours=-0\.5: must be >= 0 hours"),
        ({"max_hours": float("nan")}, r"--max_hours=nan: must be >= 0 hours"),
    ],
)
def test_counts_sizes_rates_and_seeds_out_of_range_are_refused_by_flag(overrides, message) -> None:
    """Before anything runs, not hours later in a step's log (or as a 0/0 success rate)."""
    with pytest.raises(ValueError, match=message):
        StudyConfig(preset="quick", **overrides)


def test_the_edges_of_each_range_are_taken() -> None:
    cfg = StudyConfig(
        preset="quick",
        data=DataOptions(episodes=1, image_size=32),
        train=TrainOptions(steps=1, batch_size=1, chunk_size=1, num_workers=0, greenscreen_p=1.0),
        eval=EvalOptions(n_episodes=1, batch_size=1, episode_length=1),
        grid=GridOptions(seeds=[0]),
        max_hours=0.0,
    )
    assert cfg.data.image_size == 32 and cfg.train.greenscreen_p == 1.0 and cfg.max_hours == 0.0
    assert StudyConfig(preset="quick", data=DataOptions(image_size=512)).data.image_size == 512
