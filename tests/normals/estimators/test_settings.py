"""``NormalEstimationSettings``: declared once, checked once, and every user of an estimator takes it from there.

The five users keep the flags and saved keys people already have: the processor step and annotate
inherit the fields under their own names, the policy and pretrain map prefixed names onto them.
"""

from __future__ import annotations

import json
from dataclasses import fields

import pytest

from lerobot_normals.normals.cameras import Camera
from lerobot_normals.normals.estimators import ESTIMATION_FIELDS, NormalEstimationSettings

K = [[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    ("settings", "flags", "message"),
    [
        (dict(estimator="nope"), None, r"unknown normal estimator 'nope'; available"),
        (dict(estimator_options={"fov": 1}), None, r"estimator 'depth': bad options \['fov'\]"),
        (
            dict(fovy_deg=190.0),
            None,
            r"fovy_deg=190.0: expected a vertical field of view in degrees, in \(0, 180\)",
        ),
        (dict(fovy_deg=0.0), {"fovy_deg": "--fovy_deg"}, r"--fovy_deg=0.0: expected"),
        (
            dict(intrinsics=[[1.0, 0.0], [0.0, 1.0]]),
            None,
            r"intrinsics: expected a 3x3 matrix, got shape \(2, 2\)",
        ),
        (
            dict(intrinsics=[[-4, 0, 1], [0, 4, 1], [0, 0, 1]]),
            {"intrinsics": "--x.k"},
            r"--x.k: focal lengths",
        ),
        (dict(camera_model="fish"), None, r"camera_model='fish' / distortion: unknown camera model 'fish'"),
        (
            dict(camera_model="opencv_fisheye", distortion=[0.1], intrinsics=K),
            {"camera_model": "--cm", "distortion": "--d"},
            r"--cm=opencv_fisheye / --d: camera model 'opencv_fisheye' takes 4 \(k1..k4\) distortion coefficients",
        ),
        (dict(camera_model="equidistant"), None, r"camera_model='equidistant' needs intrinsics \(that model"),
        (
            dict(camera_model="equidistant"),
            {
                "camera_model": "--policy.normal_estimator_camera_model",
                "intrinsics": "--policy.normal_estimator_intrinsics",
            },
            r"--policy.normal_estimator_camera_model=equidistant needs --policy.normal_estimator_intrinsics",
        ),
    ],
)
def test_each_bad_setting_is_named_as_its_user_spells_it(settings, flags, message) -> None:
    with pytest.raises(ValueError, match=message):
        NormalEstimationSettings(**settings).check(flags)


def test_without_the_registry_only_the_camera_is_checked() -> None:
    NormalEstimationSettings("not_registered_yet").check(
        registry=False
    )  # a config may load before its plugin
    NormalEstimationSettings("depth", intrinsics=K, camera_model="equidistant").check()


def test_the_camera_rule_intrinsics_then_recorded_then_fov() -> None:
    recorded = Camera("equidistant", K, (), 48, 64)
    explicit = NormalEstimationSettings(intrinsics=K, fovy_deg=60.0)
    assert explicit.camera_for(48, 64, recorded).model == "pinhole"  # the user's intrinsics win
    assert NormalEstimationSettings(fovy_deg=60.0).camera_for(48, 64, recorded) == recorded
    fov = NormalEstimationSettings(fovy_deg=60.0).camera_for(48, 64)
    assert fov.model == "pinhole" and fov.intrinsics[1][1] == pytest.approx(24 / 0.5773502691896258, rel=1e-3)
    assert NormalEstimationSettings().camera_for(48, 64) is None  # the estimator assumes 60 degrees
    with pytest.raises(ValueError, match="intrinsics are for 64x48"):
        NormalEstimationSettings().camera_for(96, 128, recorded, where="observation.images.wrist")
    with pytest.raises(ValueError, match="principal point .* outside image's 30x20 image"):
        explicit.camera_for(20, 30)


def test_every_user_declares_the_same_settings() -> None:
    """The step and annotate inherit the fields; the policy and pretrain map every one of them."""
    from lerobot_normals.datasets.annotate import AnnotateOptions
    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import NORMAL_ESTIMATOR_FLAGS
    from lerobot_normals.processor import NormalEstimationProcessorStep
    from lerobot_normals.scripts import pretrain
    from lerobot_normals.scripts.annotate import AnnotateConfig

    for cls in (NormalEstimationProcessorStep, AnnotateOptions, AnnotateConfig):
        assert issubclass(cls, NormalEstimationSettings)
        assert set(ESTIMATION_FIELDS) <= {f.name for f in fields(cls)}
    assert set(NORMAL_ESTIMATOR_FLAGS) == set(ESTIMATION_FIELDS) == set(pretrain._ESTIMATOR_FLAGS)
    policy_fields = {f"--policy.{f.name}" for f in fields(_policy_config_class())}
    assert set(NORMAL_ESTIMATOR_FLAGS.values()) <= policy_fields
    pretrain_fields = {f"--{f.name}" for f in fields(pretrain.PretrainConfig)}
    assert set(pretrain._ESTIMATOR_FLAGS.values()) <= pretrain_fields


def _policy_config_class():
    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

    return VisuoNormalConfig


def test_the_flags_users_type_still_parse() -> None:
    import draccus

    from lerobot_normals.scripts.annotate import AnnotateConfig
    from lerobot_normals.scripts.pretrain import PretrainConfig

    cfg = draccus.parse(
        AnnotateConfig, args=["--estimator=marigold", "--estimator_options={device: cpu}", "--fovy_deg=50"]
    )
    assert cfg.estimation_settings() == NormalEstimationSettings("marigold", {"device": "cpu"}, fovy_deg=50.0)
    cfg = draccus.parse(PretrainConfig, args=["--normal_estimator=depth", f"--intrinsics={json.dumps(K)}"])
    assert cfg.normal_estimation() == NormalEstimationSettings("depth", intrinsics=K)
    assert draccus.parse(PretrainConfig, args=[]).normal_estimation() is None
    with pytest.raises(ValueError, match="--camera_model=equidistant needs --intrinsics"):
        draccus.parse(
            PretrainConfig, args=["--normal_estimator=depth", "--camera_model=equidistant"]
        ).normal_estimation()


def test_policy_settings_come_from_its_flat_fields_and_saved_configs_load(tmp_path) -> None:
    """``--policy.normal_estimator*`` stay flat; a config.json written with them (as every checkpoint has) loads."""
    from lerobot.configs import PreTrainedConfig

    import lerobot_policy_normals  # noqa: F401  (registers visuo_normal)

    cfg = _policy_config_class()(
        normal_estimator="depth", normal_estimator_intrinsics=K, normal_estimator_camera_model="equidistant"
    )
    assert cfg.normal_estimation == NormalEstimationSettings(
        "depth", intrinsics=K, camera_model="equidistant"
    )
    assert _policy_config_class()().normal_estimation is None
    cfg._save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["normal_estimator"] == "depth" and saved["normal_estimator_camera_model"] == "equidistant"
    assert not any(key.startswith("normal_estimation") for key in saved)  # no new key in checkpoints
    loaded = PreTrainedConfig.from_pretrained(tmp_path)
    assert loaded.normal_estimation == cfg.normal_estimation


def test_a_step_saved_by_the_earlier_version_loads(tmp_path) -> None:
    """The JSON a ``normal_estimation`` step wrote before the settings were shared (its exact keys)."""
    from lerobot.processor import PolicyProcessorPipeline

    from lerobot_normals.processor import NormalEstimationProcessorStep

    earlier = {
        "estimator": "depth",
        "estimator_options": {},
        "cameras": ["wrist"],
        "intrinsics": K,
        "fovy_deg": None,
        "overwrite": False,
        "depth_unit": "m",
        "image_keys": False,
        "camera_model": "equidistant",
        "distortion": None,
    }
    pipeline = {
        "name": "policy_preprocessor",
        "steps": [{"registry_name": "normal_estimation", "config": earlier}],
    }
    (tmp_path / "policy_preprocessor.json").write_text(json.dumps(pipeline))
    loaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    step = loaded.steps[0]
    assert isinstance(step, NormalEstimationProcessorStep)
    assert step.get_config() == earlier
    assert step.estimation_settings() == NormalEstimationSettings(
        "depth", intrinsics=K, camera_model="equidistant"
    )
