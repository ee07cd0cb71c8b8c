"""Pre/post-processing pipelines of the visuo-normal policy.

Pre:  rename_observations_processor -> to_batch_processor -> device_processor -> normal_decode
      [-> normal_estimation, when ``config.normal_estimator`` is set]
      [-> greenscreen_augment, when ``config.greenscreen_p > 0``; training batches only] -> normalizer_processor
Post: unnormalizer_processor -> device_processor

Normal conventions in the pipeline are fixed:
- stored normals (dataset PNG images, robot frames) arrive encoded, q = round((n+1)/2*255), as LeRobot's
  float images in [0, 1] or as uint8; ``normal_decode`` turns every normal key present into unit vectors
  in [-1, 1] (invalid = 0);
- the live ``normal_estimation`` step runs after it, only fills keys that are still missing, and emits
  [-1, 1] directly;
- the normalizer skips normal (and depth) keys, so normals are never normalised as RGB, whatever
  ``normalization_mapping['VISUAL']`` or ``--dataset.use_imagenet_stats`` say.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    ObservationProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStepRegistry,
)
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines
from lerobot.processor.normalize_processor import NormalizerProcessorStep

from lerobot_normals.normals import decode_normals
from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import (
    VisuoNormalConfig,
    is_depth_key,
    is_normal_key,
)


@ProcessorStepRegistry.register("normal_decode")
@dataclass
class NormalDecodeProcessorStep(ObservationProcessorStep):
    """Decode stored normal images (float [0, 1] = q/255, or uint8) to unit normals in [-1, 1].

    ``keys=None`` decodes every ``observation.normal[.<camera>]`` present, ``[]`` none (policies that read no
    normals). Accepts ``(..., 3, H, W)`` and,
    for uint8 robot frames, ``(..., H, W, 3)``. Float input outside [0, 1] raises a ValueError: it is
    either already decoded or not a stored normal image.
    """

    keys: list[str] | None = None

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        out = dict(observation)
        for key in [k for k in observation if is_normal_key(k) and (self.keys is None or k in self.keys)]:
            value = torch.as_tensor(observation[key])
            if (
                value.dtype == torch.uint8
                and value.ndim >= 3
                and value.shape[-3] != 3
                and value.shape[-1] == 3
            ):
                value = value.movedim(-1, -3)
            try:
                normals, _ = decode_normals(value)
            except ValueError as err:
                raise ValueError(
                    f"{key}: expected a stored normal image (float in [0, 1] or uint8, shape (..., 3, H, W)); {err}"
                ) from err
            out[key] = normals
        return out

    def get_config(self) -> dict[str, Any]:
        return {"keys": self.keys}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


def _make_normal_estimation_step(config: VisuoNormalConfig):
    """The live estimator (``lerobot_normals.processor``), imported lazily: it pulls in estimator code."""
    try:
        from lerobot_normals.processor import NormalEstimationProcessorStep
    except ImportError as err:
        raise ImportError(
            f"normal_estimator={config.normal_estimator!r} needs lerobot_normals.processor."
            f"NormalEstimationProcessorStep, which could not be imported: {err}"
        ) from err
    cam = config.camera_name
    return NormalEstimationProcessorStep(
        **config.normal_estimation.to_dict(),
        cameras=None if cam is None else [cam],
        overwrite=False,
        depth_unit=config.normal_estimator_depth_unit,
    )


def make_visuo_normal_pre_post_processors(
    config: VisuoNormalConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """LeRobot's default steps (registry names kept for CLI overrides) plus normal decoding/estimation."""
    s = make_default_policy_processor_steps(config, dataset_stats, normalizer_device=config.device)
    features = {**config.input_features, **config.output_features}
    normalize = NormalizerProcessorStep(
        features=features,
        norm_map=config.normalization_mapping,
        stats=dataset_stats,
        device=config.device,
        # Normals and depth are never normalised (not as RGB, not with ImageNet stats).
        normalize_observation_keys={
            k for k in config.input_features if not (is_normal_key(k) or is_depth_key(k))
        },
    )
    # a policy that reads no normals decodes none (keys=[]): the rgb and blind fusions spent ~20 ms of a
    # ~70 ms training step decoding normal images they ignore (profiled 2026-12-17, batch 16, 64 px)
    steps = [
        s.rename_observations,
        s.add_batch_dim,
        s.to_device,
        NormalDecodeProcessorStep(keys=None if config.uses_normals else []),
    ]
    if config.normal_estimator is not None:
        steps.append(_make_normal_estimation_step(config))
    if config.greenscreen_p > 0:
        if not config.uses_rgb or config.rgb_key is None:
            raise ValueError(
                f"greenscreen_p={config.greenscreen_p} needs an RGB camera, but fusion={config.fusion!r} has none"
            )
        from lerobot_normals.augment.processor import GreenScreenAugmentStep

        steps.append(
            GreenScreenAugmentStep(
                camera_keys=[config.rgb_key],
                p=config.greenscreen_p,
                backgrounds=config.greenscreen_backgrounds,
                background_dir=config.greenscreen_background_dir,
            )
        )
    steps.append(normalize)
    return make_policy_processor_pipelines(input_steps=steps, output_steps=[s.unnormalize, s.to_cpu])
