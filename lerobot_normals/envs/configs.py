"""LeRobot ``EnvConfig`` for the sim insertion suite: ``lerobot-eval --env.type=xarm_insertion``.

Importing this module registers the gym ids (``lerobot_normals/XArm*-v0``) and the config. The
``package_name`` override points LeRobot at this module instead of a ``gym_xarm_insertion`` package.
The env preprocessor moves the float depth from ``observation.wrist_depth`` (B,H,W,1) to
``observation.images.wrist_depth`` (B,1,H,W) metres, and the stored-form normals from
``observation.normal`` (B,H,W,3) in 0..255 to (B,3,H,W) in [0, 1]: the keys and forms of the
generated datasets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.processor import ObservationProcessorStep, PolicyProcessorPipeline, ProcessorStepRegistry
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE, OBS_STR

from lerobot_normals.envs.xarm_insertion import APPEARANCE_NAMES, TASK_NAMES
from lerobot_normals.envs.xarm_insertion.fisheye import MAX_IMAGE_SIZE, MIN_IMAGE_SIZE
from lerobot_normals.envs.xarm_insertion.gym_env import DEFAULT_EPISODE_STEPS, GYM_IDS, register_gym_envs
from lerobot_normals.envs.xarm_insertion.sim import check_shift_range, check_start_frame
from lerobot_normals.envs.xarm_insertion.tasks import get_task

__all__ = ["XArmInsertionEnvConfig", "WristDepthToImageStep"]

register_gym_envs()

_RAW_DEPTH = f"{OBS_STR}.wrist_depth"
_DEPTH = f"{OBS_IMAGES}.wrist_depth"
_NORMAL = f"{OBS_STR}.normal"
_NORMAL_IMAGE = f"{OBS_IMAGES}.wrist_normal"


@dataclass
@ProcessorStepRegistry.register(name="xarm_insertion_wrist_depth")
class WristDepthToImageStep(ObservationProcessorStep):
    """``observation.wrist_depth`` (B,H,W,1) metres -> ``observation.images.wrist_depth`` (B,1,H,W);
    ``observation.normal`` (B,H,W,3) in 0..255 -> (B,3,H,W) in [0, 1] (the dataset's stored form)."""

    def observation(self, observation: dict) -> dict:
        out = dict(observation)
        if _RAW_DEPTH in out:
            depth = torch.as_tensor(out.pop(_RAW_DEPTH)).float()
            if depth.ndim == 3:  # unbatched (H, W, 1)
                depth = depth.unsqueeze(0)
            out[_DEPTH] = depth.permute(0, 3, 1, 2).contiguous()
        normal = out.get(_NORMAL)
        if normal is not None and normal.shape[-1] == 3 and normal.shape[-3] != 3:
            normal = torch.as_tensor(normal).float()
            if normal.ndim == 3:
                normal = normal.unsqueeze(0)
            out[_NORMAL] = normal.permute(0, 3, 1, 2).div(255.0).contiguous()
        return out

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        obs = features.get(PipelineFeatureType.OBSERVATION, {})
        if _RAW_DEPTH in obs:
            ft = obs.pop(_RAW_DEPTH)
            h, w = ft.shape[:2]
            obs[_DEPTH] = PolicyFeature(type=FeatureType.VISUAL, shape=(1, h, w))
        return features


@EnvConfig.register_subclass("xarm_insertion")
@dataclass
class XArmInsertionEnvConfig(EnvConfig):
    """Simulated xArm 7 wrist-camera insertion (tasks: plug_in_socket, usb_insertion, card_swipe)."""

    task: str | None = "plug_in_socket"
    fps: int = 6
    appearance: str = "train"
    image_size: int = 128
    render_profile: str = "fast"
    geometry_shift: bool = False
    # the geometry shift draws each component's magnitude in [lo, hi] x the task's shift range: [0, 1] is
    # the whole range, [1, 1.5] strictly beyond it (every component at once)
    shift_range: list[float] = field(default_factory=lambda: [0.0, 1.0])
    # the start box's frame: "fixture" (follows a shifted fixture, so the start state tells where it is) or
    # "nominal" (the nominal fixture's frame: only the image can tell a shift)
    start_frame: str = "fixture"
    # half range of the fixture's x/y offset under the geometry shift, in mm (None: the task's own, 15)
    shift_xy_mm: float | None = None
    # gap between the held object and its opening, per side, in mm (None: the task's own, 0.9 / 0.5 / 1.12)
    clearance_mm: float | None = None
    distractors: bool = False
    # also expose the wrist normals (from the rendered depth) as observation.normal, as generated datasets hold
    normals: bool = True
    # declare observation.images.wrist_normal among the env's features, which the env does not render: a
    # policy that takes it as a camera (LeRobot's ACT trained on `annotate --normal_image_keys=true` data)
    # gets it from the normal_estimation step (image_keys) in its saved preprocessor, from the wrist
    # depth. Without it, lerobot-eval's feature check (make_policy) refuses such a policy: its cameras,
    # wrist and wrist_normal, and the env's, wrist and wrist_depth, are neither a subset of the other.
    normal_image: bool = False
    episode_length: int = DEFAULT_EPISODE_STEPS
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "wrist": f"{OBS_IMAGES}.wrist",
            "wrist_depth": _DEPTH,
            "normal": _NORMAL,
            "wrist_normal": _NORMAL_IMAGE,
        }
    )

    def __post_init__(self) -> None:
        if self.task not in TASK_NAMES:
            raise ValueError(f"unknown task {self.task!r}; valid tasks are {list(TASK_NAMES)}")
        if self.appearance not in APPEARANCE_NAMES:
            raise ValueError(
                f"unknown appearance {self.appearance!r}; valid appearances are {list(APPEARANCE_NAMES)}"
            )
        if not MIN_IMAGE_SIZE <= int(self.image_size) <= MAX_IMAGE_SIZE:
            raise ValueError(
                f"image_size must be in [{MIN_IMAGE_SIZE}, {MAX_IMAGE_SIZE}], got {self.image_size}"
            )
        if self.render_profile not in ("fast", "default"):
            raise ValueError(
                f"unknown render_profile {self.render_profile!r}; valid profiles are ['fast', 'default']"
            )
        check_shift_range(self.shift_range)
        check_start_frame(self.start_frame)
        get_task(  # refuses a clearance or an offset range out of range, naming it
            self.task,
            None if self.clearance_mm is None else self.clearance_mm / 1000.0,
            None if self.shift_xy_mm is None else self.shift_xy_mm / 1000.0,
        )
        if self.fps != 6:
            raise ValueError(
                f"the suite runs at 6 Hz (the real robot's policy rate); fps must be 6, got {self.fps}"
            )
        n = int(self.image_size)
        if not self.features:
            self.features = {
                ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(7,)),
                "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(7,)),
                "wrist": PolicyFeature(type=FeatureType.VISUAL, shape=(n, n, 3)),
                "wrist_depth": PolicyFeature(type=FeatureType.VISUAL, shape=(n, n, 1)),
            }
            if self.normals:
                self.features["normal"] = PolicyFeature(type=FeatureType.VISUAL, shape=(n, n, 3))
            if self.normal_image:
                self.features["wrist_normal"] = PolicyFeature(type=FeatureType.VISUAL, shape=(n, n, 3))

    @property
    def package_name(self) -> str:
        return "lerobot_normals.envs.configs"

    @property
    def gym_id(self) -> str:
        return GYM_IDS[self.task]

    @property
    def gym_kwargs(self) -> dict:
        return {
            "task": self.task,
            "appearance": self.appearance,
            "image_size": int(self.image_size),
            "render_profile": self.render_profile,
            "geometry_shift": self.geometry_shift,
            "shift_range": list(self.shift_range),
            "start_frame": self.start_frame,
            "clearance_mm": self.clearance_mm,
            "shift_xy_mm": self.shift_xy_mm,
            "distractors": self.distractors,
            "render_mode": self.render_mode,
            "normals": self.normals,
            "max_episode_steps": self.episode_length,
        }

    def get_env_processors(self):
        return PolicyProcessorPipeline(steps=[WristDepthToImageStep()]), PolicyProcessorPipeline(steps=[])
