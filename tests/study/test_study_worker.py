"""The training hooks of the study worker on a real visuo_normal processor pipeline."""

from __future__ import annotations

import types

from lerobot.configs import FeatureType, PolicyFeature

from lerobot_normals.augment.processor import GreenScreenAugmentStep
from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
from lerobot_normals.policies.visuo_normal.processor_visuo_normal import make_visuo_normal_pre_post_processors
from lerobot_normals.processor import NormalEstimationProcessorStep
from lerobot_normals.study.worker import _patch_processor_factory, _set_depth_unit


def _config() -> VisuoNormalConfig:
    return VisuoNormalConfig(
        fusion="late",
        device="cpu",
        normal_estimator="depth",
        input_features={
            "observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
            "observation.images.wrist_depth": PolicyFeature(FeatureType.VISUAL, (1, 32, 32)),
            "observation.normal": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
            "observation.state": PolicyFeature(FeatureType.STATE, (7,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
    )


def _names(pipeline) -> list[str]:
    return [type(s).__name__ for s in pipeline.steps]


def test_hooks_insert_greenscreen_before_normalizer_and_recompute_normals() -> None:
    module = types.SimpleNamespace(make_pre_post_processors=lambda cfg: make_visuo_normal_pre_post_processors(cfg))
    plain, _ = module.make_pre_post_processors(_config())
    est = next(s for s in plain.steps if isinstance(s, NormalEstimationProcessorStep))
    assert est.overwrite is False and "GreenScreenAugmentStep" not in _names(plain)

    _patch_processor_factory(module, {"camera_keys": ["wrist"], "p": 0.5, "seed": 1}, normals_from_depth=True)
    pre, _ = module.make_pre_post_processors(_config())
    names = _names(pre)
    assert names.index("GreenScreenAugmentStep") == names.index("NormalizerProcessorStep") - 1
    assert names.index("NormalEstimationProcessorStep") < names.index("GreenScreenAugmentStep")
    est = next(s for s in pre.steps if isinstance(s, NormalEstimationProcessorStep))
    assert est.overwrite is True and est.get_config()["overwrite"] is True


def test_hooks_do_not_duplicate_a_step_already_in_a_resumed_pipeline() -> None:
    plain, post = make_visuo_normal_pre_post_processors(_config())
    plain.steps.insert(len(plain.steps) - 1, GreenScreenAugmentStep(camera_keys=["wrist"]))
    module = types.SimpleNamespace(make_pre_post_processors=lambda *a, **k: (plain, post))
    _patch_processor_factory(module, {"camera_keys": ["wrist"]}, normals_from_depth=False)
    pre, _ = module.make_pre_post_processors()
    assert _names(pre).count("GreenScreenAugmentStep") == 1


def test_eval_switches_the_live_estimator_to_metres() -> None:
    pre, _ = make_visuo_normal_pre_post_processors(_config())
    est = next(s for s in pre.steps if isinstance(s, NormalEstimationProcessorStep))
    assert est.depth_unit == "mm"
    _set_depth_unit(pre, "m")
    assert est.depth_unit == "m" and est.get_config()["depth_unit"] == "m"
