"""The live normal-estimation ProcessorStep (record, rollout, eval, and training pipelines).

Registered as ``normal_estimation``, so a ``PolicyProcessorPipeline`` that contains it saves and
reloads with ``save_pretrained``/``from_pretrained`` (its JSON holds only the dataclass fields; the
estimator is rebuilt lazily and never serialized).

Observation layouts accepted per camera ``<cam>``:

* RGB ``observation.images.<cam>``: (B, 3, H, W) float in [0, 1] (the policy layout), or unbatched
  (3, H, W) / (H, W, 3); uint8 is divided by 255.
* depth ``observation.images.<cam>_depth``: (B, 1, H, W), or unbatched (1, H, W) / (H, W, 1) / (H, W);
  float in ``depth_unit`` (metres by default; set "mm" for LeRobot datasets read with their default
  ``depth_output_unit``), integer dtypes are millimetres.

Output: ``observation.normal`` (one camera) or ``observation.normal.<cam>`` (several), float32
(B, 3, H, W) in [-1, 1] for batched input, (3, H, W) for unbatched input; invalid pixels are 0.
With ``image_keys=True`` also ``observation.images.<cam>_normal`` per camera, float32 in [0, 1] in the
same layout: the storage encoding round((n + 1) / 2 * 255) / 255 with invalid pixels 0, exactly what
LeRobot reads from a dataset annotated with ``lerobot-normals annotate --normal_image_keys=true``. It is
how LeRobot's own image policies (ACT, Diffusion Policy, VQ-BeT, SmolVLA), which take any
``observation.images.<name>`` as a camera, get normals live (record, rollout, eval) as in training.

LeRobot's CLIs cannot add a step to a built-in policy's pipeline, but they load any registered step
from a checkpoint's ``policy_preprocessor.json``: :func:`insert_preprocessor_step` puts the step there,
before ``normalizer_processor`` (the normal image must exist before it is normalised with the
dataset's stats of that key).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry

from lerobot_normals.normals.estimators import NormalEstimationSettings
from lerobot_normals.transforms import IMAGE_PREFIX, NormalAnnotator, camera_names, image_key

__all__ = ["NormalEstimationProcessorStep", "insert_preprocessor_step", "PREPROCESSOR_FILE"]

#: the file LeRobot saves a policy's preprocessor pipeline to, in its ``pretrained_model`` directory
PREPROCESSOR_FILE = "policy_preprocessor.json"


@ProcessorStepRegistry.register("normal_estimation")
@dataclass
class NormalEstimationProcessorStep(ObservationProcessorStep, NormalEstimationSettings):
    """Adds surface normals estimated from each configured camera to the observation.

    Fields: the estimation settings, inherited from
    :class:`~lerobot_normals.normals.estimators.NormalEstimationSettings` (``estimator``,
    ``estimator_options``, ``intrinsics``, ``fovy_deg``, ``camera_model``, ``distortion``: declared and
    checked there, so the saved JSON keeps these flat names), and the step's own: ``cameras`` (None =
    every ``observation.images.<cam>`` that is not a depth key or a ``_normal`` image), ``overwrite``
    (recompute an existing normal key), ``depth_unit`` ("m" | "mm", for float depth), ``image_keys``
    (also add ``observation.images.<cam>_normal``, see the module docstring).
    """

    cameras: list[str] | None = None
    overwrite: bool = False
    depth_unit: str = "m"
    image_keys: bool = False

    def __post_init__(self) -> None:
        # Validates every field now, so a bad config fails at construction, not at the first frame.
        self._annotator = NormalAnnotator.from_settings(
            self,
            self.cameras,
            overwrite=self.overwrite,
            depth_unit=self.depth_unit,
            image_keys=self.image_keys,
        )

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        return self._annotator.add_normals(observation)

    def get_config(self) -> dict[str, Any]:
        return {
            **self.estimation_settings().to_dict(),
            "cameras": None if self.cameras is None else list(self.cameras),
            "overwrite": self.overwrite,
            "depth_unit": self.depth_unit,
            "image_keys": self.image_keys,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        """Declare ``observation.normal[.<cam>]`` (and, with ``image_keys``, ``observation.images.<cam>_normal``)
        as VISUAL (3, H, W), H and W taken from the key the estimator reads (RGB for RGB estimators, depth
        for ``depth``)."""
        obs = dict(features.get(PipelineFeatureType.OBSERVATION, {}))
        cameras = self.cameras if self.cameras is not None else camera_names(list(obs))
        if not cameras:
            return features
        image_keys = self._annotator.image_output_keys(cameras)
        for cam, key in self._annotator.output_keys(cameras).items():
            # the key the estimator reads (RGB or depth) gives the size; the camera's other image otherwise
            reads = self._annotator.needed_keys(cam)[0]
            source = obs.get(reads) or obs.get(image_key(cam)) or obs.get(image_key(cam) + "_depth")
            if source is None:
                cams = sorted(k for k in obs if k.startswith(IMAGE_PREFIX))
                raise ValueError(
                    f"normal_estimation: camera {cam!r} has no feature {image_key(cam)!r}; "
                    f"camera features are {cams}"
                )
            shape = tuple(source.shape)
            height, width = (shape[1], shape[2]) if len(shape) == 3 and shape[0] in (1, 3) else shape[:2]
            obs[key] = PolicyFeature(type=FeatureType.VISUAL, shape=(3, int(height), int(width)))
            if cam in image_keys:
                obs[image_keys[cam]] = PolicyFeature(
                    type=FeatureType.VISUAL, shape=(3, int(height), int(width))
                )
        return {**features, PipelineFeatureType.OBSERVATION: obs}


def insert_preprocessor_step(
    pretrained_dir: str | Path,
    step: NormalEstimationProcessorStep,
    before: str = "normalizer_processor",
    config_filename: str = PREPROCESSOR_FILE,
) -> Path:
    """Insert ``step`` into a saved policy preprocessor, just before the step registered as ``before``.

    ``pretrained_dir`` is a checkpoint's ``pretrained_model`` directory (LeRobot's ``make_pre_post_processors``
    with ``pretrained_path`` then loads the step with the others). Idempotent: a file that holds this
    step with this config already is left as it is, so a rerun after a kill is safe; one holding a
    ``normal_estimation`` step with another config is refused (two steps would compute the keys twice).
    Returns the file's path; the file is replaced atomically.
    """
    from lerobot_normals.fileio import atomic_write

    path = Path(pretrained_dir) / config_filename
    if not path.is_file():
        raise ValueError(
            f"insert_preprocessor_step: no {config_filename} in {pretrained_dir}; give a checkpoint's "
            "pretrained_model directory (e.g. outputs/<run>/checkpoints/last/pretrained_model)"
        )
    pipeline = json.loads(path.read_text())
    steps = pipeline.get("steps", [])
    names = [s.get("registry_name") for s in steps]
    entry = {"registry_name": "normal_estimation", "config": json.loads(json.dumps(step.get_config()))}
    if "normal_estimation" in names:
        held = steps[names.index("normal_estimation")]
        if held.get("config") == entry["config"]:
            return path
        raise ValueError(
            f"insert_preprocessor_step: {path} has a normal_estimation step already, with config "
            f"{held.get('config')}; remove it first to insert one with {entry['config']}"
        )
    if before not in names:
        raise ValueError(
            f"insert_preprocessor_step: {path} has no step {before!r} to insert before; its steps are {names}"
        )
    steps.insert(names.index(before), entry)
    pipeline["steps"] = steps
    atomic_write(path, json.dumps(pipeline, indent=4))
    return path
