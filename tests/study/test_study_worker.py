"""The study worker's hooks on a real visuo_normal processor pipeline, and the training flags."""

from __future__ import annotations

import types
from dataclasses import asdict

import pytest
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
from lerobot_normals.policies.visuo_normal.processor_visuo_normal import make_visuo_normal_pre_post_processors
from lerobot_normals.processor import NormalEstimationProcessorStep
from lerobot_normals.study.grid import Cell
from lerobot_normals.study.train import (
    CAMERA_CONVENTION,
    HEAD_FIELDS,
    LEGACY_HEAD,
    TrainSettings,
    policy_head,
    train_argv,
)
from lerobot_normals.study.worker import _patch_processor_factory, _set_depth_unit


def _config() -> VisuoNormalConfig:
    return VisuoNormalConfig(
        fusion="late",
        device="cpu",
        normal_estimator="depth",
        normal_estimator_depth_unit="mm",
        input_features={
            "observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
            "observation.images.wrist_depth": PolicyFeature(FeatureType.VISUAL, (1, 32, 32)),
            "observation.normal": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
            "observation.state": PolicyFeature(FeatureType.STATE, (7,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
    )


def _estimator(pipeline) -> NormalEstimationProcessorStep:
    return next(s for s in pipeline.steps if isinstance(s, NormalEstimationProcessorStep))


def test_hook_makes_training_recompute_normals_from_depth() -> None:
    module = types.SimpleNamespace(
        make_pre_post_processors=lambda cfg: make_visuo_normal_pre_post_processors(cfg)
    )
    plain, _ = module.make_pre_post_processors(_config())
    assert _estimator(plain).overwrite is False
    _patch_processor_factory(module, recompute_normals=True)
    pre, _ = module.make_pre_post_processors(_config())
    assert _estimator(pre).overwrite is True and _estimator(pre).get_config()["overwrite"] is True
    # the rebuilt step still estimates: a frame with stored normals gets them replaced
    import torch

    depth = torch.full((1, 1, 32, 32), 500.0)  # a fronto-parallel plane 0.5 m away, in mm
    obs = {"observation.images.wrist_depth": depth, "observation.normal": torch.zeros(1, 3, 32, 32)}
    out = _estimator(pre).observation(obs)
    assert out["observation.normal"][0, 2, 16, 16] < -0.99  # faces the camera: n_z = -1


def test_hook_makes_training_recompute_normals_with_a_learned_estimator_from_rgb(
    tiny_marigold_options,
) -> None:
    import torch

    from lerobot_normals.normals import make_estimator

    cfg = _config()
    cfg.normal_estimator, cfg.normal_estimator_options = "marigold", dict(tiny_marigold_options)
    module = types.SimpleNamespace(make_pre_post_processors=make_visuo_normal_pre_post_processors)
    _patch_processor_factory(module, recompute_normals=True)
    step = _estimator(module.make_pre_post_processors(cfg)[0])
    assert step.overwrite is True and step.estimator == "marigold"
    rgb = torch.rand(1, 3, 32, 32)
    obs = {
        "observation.images.wrist": rgb,
        "observation.images.wrist_depth": torch.full((1, 1, 32, 32), 500.0),
        "observation.normal": torch.zeros(1, 3, 32, 32),
    }
    expected, _ = make_estimator("marigold", **tiny_marigold_options)(rgb)
    torch.testing.assert_close(step.observation(obs)["observation.normal"], expected, atol=1e-5, rtol=0)


def test_train_spec_names_the_recompute_hook_and_old_specs_still_work(tmp_path, monkeypatch) -> None:
    import lerobot_normals.study.worker as worker

    seen = []
    monkeypatch.setattr(worker, "_patch_processor_factory", lambda module, recompute: seen.append(recompute))
    import lerobot.scripts.lerobot_train as lerobot_train

    monkeypatch.setattr(lerobot_train, "main", lambda: None)
    worker.run_train({"argv": [], "recompute_normals": True})
    worker.run_train({"argv": [], "normals_from_depth": True})  # a spec written before the rename
    worker.run_train({"argv": []})
    assert seen == [True, True, False]


def test_eval_switches_the_live_estimator_to_metres() -> None:
    pre, _ = make_visuo_normal_pre_post_processors(_config())
    assert _estimator(pre).depth_unit == "mm"
    _set_depth_unit(pre, "m")
    assert _estimator(pre).depth_unit == "m" and _estimator(pre).get_config()["depth_unit"] == "m"


def test_train_flags_per_cell(tmp_path) -> None:
    s = TrainSettings(steps=5, batch_size=2, image_size=64)
    rgb = train_argv(Cell("plug_in_socket", "rgb", False, 0), tmp_path, tmp_path / "o", s)
    late_aug = train_argv(Cell("plug_in_socket", "late", True, 1), tmp_path, tmp_path / "o", s)
    assert "--policy.fusion=rgb" in rgb and not any("normal_estimator" in a for a in rgb)
    assert not any("greenscreen_p" in a for a in rgb) and "--policy.feature_cache=true" in rgb
    assert "--policy.normal_estimator=depth" in late_aug and "--policy.feature_cache=false" in late_aug
    assert f"--policy.greenscreen_p={s.greenscreen_p}" in late_aug and "--seed=1001" in late_aug
    normal_aug = train_argv(Cell("plug_in_socket", "normal", True, 0), tmp_path, tmp_path / "o", s)
    assert not any("greenscreen_p" in a for a in normal_aug)  # visuo_normal rejects it without RGB
    # no camera flags: the policy takes the camera that generate recorded with the data (CAMERA_CONVENTION)
    assert not any(
        a.startswith(("--policy.normal_estimator_intrinsics", "--policy.normal_estimator_camera"))
        for a in late_aug
    )
    assert s.camera_convention == CAMERA_CONVENTION
    assert "--num_workers=0" in rgb
    assert "--num_workers=2" in train_argv(
        Cell("plug_in_socket", "rgb", False, 0), tmp_path, tmp_path / "o", s, 2
    )


def test_blind_cells_get_no_image_flags_and_n_action_steps_is_passed(tmp_path) -> None:
    s = TrainSettings(steps=5, batch_size=2, image_size=64, n_action_steps=3)
    blind_aug = train_argv(Cell("plug_in_socket", "none", True, 0), tmp_path, tmp_path / "o", s)
    assert "--policy.fusion=none" in blind_aug
    assert not any("normal_estimator" in a or "greenscreen" in a for a in blind_aug)
    assert "--policy.n_action_steps=3" in blind_aug and "--policy.chunk_size=10" in blind_aug
    default = train_argv(
        Cell("plug_in_socket", "rgb", False, 0), tmp_path, tmp_path / "o", TrainSettings(5, 2)
    )
    assert "--policy.n_action_steps=10" in default  # the whole chunk, as every earlier study
    # a cell trained before the options existed matches settings that leave them unset
    recorded = {
        k: v for k, v in asdict(TrainSettings(5, 2)).items() if k not in ("n_action_steps", "clearance_mm")
    }
    assert TrainSettings(5, 2).matches(recorded)
    assert not TrainSettings(5, 2, clearance_mm=3.0).matches(recorded)


def test_policy_options_become_lerobot_train_flags_and_the_study_s_own_flags_are_refused(tmp_path) -> None:
    s = TrainSettings(
        steps=5,
        batch_size=2,
        image_size=64,
        policy_options={"n_layers": 2, "use_state": False, "late_fusion_hidden_dim": 256},
    )
    argv = train_argv(Cell("plug_in_socket", "late", False, 0), tmp_path, tmp_path / "o", s)
    assert {"--policy.n_layers=2", "--policy.use_state=false", "--policy.late_fusion_hidden_dim=256"} <= set(
        argv
    )
    s.policy_options = {"fusion": "rgb"}
    with pytest.raises(ValueError, match="--policy.fusion is set by the study"):
        train_argv(Cell("plug_in_socket", "late", False, 0), tmp_path, tmp_path / "o", s)


def test_recorded_settings_match_when_only_newer_fields_are_missing() -> None:
    s = TrainSettings(steps=5, batch_size=2, image_size=64)
    recorded = asdict(s)
    assert s.matches(recorded)
    older = {k: v for k, v in recorded.items() if k != "policy_options"}  # made before the field existed
    assert s.matches(older)
    assert not s.matches({k: v for k, v in older.items() if k != "state_convention"})  # raw angles back then
    assert not s.matches({k: v for k, v in older.items() if k != "camera_convention"})  # pinhole back then
    assert not s.matches({**recorded, "policy_options": {"n_layers": 2}})
    assert not s.matches({**recorded, "steps": 6})
    # a cell trained from the command line recorded the YAML string '1e-4' for the preset's float 0.0001
    lr = TrainSettings(steps=5, batch_size=2, image_size=64, policy_options={"optimizer_lr_encoder": 1e-4})
    assert lr.matches({**asdict(lr), "policy_options": {"optimizer_lr_encoder": "1e-4"}})
    assert not lr.matches({**asdict(lr), "policy_options": {"optimizer_lr_encoder": "1e-3"}})


def test_each_cell_records_its_head_so_a_change_of_the_policy_defaults_is_never_reused() -> None:
    current = TrainSettings(steps=5, batch_size=2, image_size=64)
    # the head's resolved defaults (fields the config leaves None take the transformer head's), so the
    # cells trained before the head registry still match
    resolved = VisuoNormalConfig()
    assert current.head == {k: getattr(resolved, k) for k in HEAD_FIELDS} == LEGACY_HEAD
    assert policy_head({"n_layers": 2}, LEGACY_HEAD) == {**LEGACY_HEAD, "n_layers": 2}

    # a marker written before the head was recorded: the policy's defaults of that time
    unrecorded = {k: v for k, v in asdict(current).items() if k != "head"}
    assert current.matches(unrecorded) == (current.head == LEGACY_HEAD)
    assert TrainSettings(steps=5, batch_size=2, image_size=64, head=dict(LEGACY_HEAD)).matches(unrecorded)

    # an ablation's options are part of the head, recorded or not
    small = TrainSettings(
        steps=5, batch_size=2, image_size=64, policy_options={"n_layers": 2, "dim_feedforward": 512}
    )
    assert (small.head["n_layers"], small.head["dim_feedforward"]) == (2, 512)
    assert small.matches({k: v for k, v in asdict(small).items() if k != "head"})
    assert not small.matches({**asdict(small), "head": dict(LEGACY_HEAD)})
    assert not current.matches({**asdict(current), "head": {**current.head, "dim_model": 128}})


@pytest.mark.parametrize(("setting", "value"), [("scene", "fixed"), ("placement", "varied")])
def test_scene_and_placement_are_settings_and_older_cells_had_the_defaults(setting, value) -> None:
    """Cells made before the setting existed were randomised and nominal, so they match only those."""
    default = TrainSettings(steps=5, batch_size=2, image_size=64)
    other = TrainSettings(steps=5, batch_size=2, image_size=64, **{setting: value})
    unrecorded = {k: v for k, v in asdict(default).items() if k != setting}
    assert default.matches(unrecorded)
    assert not other.matches(unrecorded)
    assert other.matches(asdict(other)) and not default.matches(asdict(other))


def test_a_trained_encoder_is_a_setting_and_never_uses_the_feature_cache(tmp_path) -> None:
    frozen = TrainSettings(steps=5, batch_size=2, image_size=64)
    trained = TrainSettings(steps=5, batch_size=2, image_size=64, freeze_encoder=False)
    argv = train_argv(Cell("plug_in_socket", "early", False, 0), tmp_path, tmp_path / "o", trained)
    assert "--policy.freeze_encoder=false" in argv and "--policy.feature_cache=false" in argv
    argv = train_argv(Cell("plug_in_socket", "early", False, 0), tmp_path, tmp_path / "o", frozen)
    assert "--policy.freeze_encoder=true" in argv and "--policy.feature_cache=true" in argv
    unrecorded = {k: v for k, v in asdict(frozen).items() if k != "freeze_encoder"}
    assert frozen.matches(unrecorded) and not trained.matches(unrecorded)
    with pytest.raises(ValueError, match="freeze_encoder is set by the study"):
        train_argv(
            Cell("plug_in_socket", "rgb", False, 0),
            tmp_path,
            tmp_path / "o",
            TrainSettings(steps=5, batch_size=2, policy_options={"freeze_encoder": False}),
        )


def test_pretrained_encoders_are_a_setting_and_load_through_encoder_init_path(tmp_path) -> None:
    random_init = TrainSettings(steps=5, batch_size=2, image_size=64)
    byol = TrainSettings(
        steps=5,
        batch_size=2,
        image_size=64,
        pretrain={"method": "byol", "steps": 10, "batch_size": 4, "lr": 3e-4, "method_options": {}},
    )
    unrecorded = {k: v for k, v in asdict(random_init).items() if k != "pretrain"}
    assert random_init.matches(unrecorded) and not byol.matches(unrecorded)
    paths = {
        "rgb_encoder_path": tmp_path / "rgb.safetensors",
        "normal_encoder_path": tmp_path / "n.safetensors",
    }
    argv = train_argv(Cell("plug_in_socket", "late", False, 0), tmp_path, tmp_path / "o", byol, 0, paths)
    assert "--policy.encoder_init=path" in argv and "--policy.encoder_init=random" not in argv
    assert f"--policy.rgb_encoder_path={paths['rgb_encoder_path']}" in argv
    assert f"--policy.normal_encoder_path={paths['normal_encoder_path']}" in argv
    with pytest.raises(ValueError, match="rgb_encoder_path is set by the study"):
        train_argv(
            Cell("plug_in_socket", "rgb", False, 0),
            tmp_path,
            tmp_path / "o",
            TrainSettings(steps=5, batch_size=2, policy_options={"rgb_encoder_path": "x"}),
        )
