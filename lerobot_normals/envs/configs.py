"""LeRobot ``EnvConfig``s of the project's sims: ``lerobot-eval --env.type=xarm_insertion`` (the insertion
suite) and ``--env.type=franka_kitchen`` (Franka Kitchen as DynaMo scored it).

Importing this module registers the gym ids (``lerobot_normals/XArm*-v0``,
``lerobot_normals/FrankaKitchenAll-v0``) and the configs. The ``package_name`` override points LeRobot
at this module instead of a ``gym_<type>`` package. The env preprocessor moves the float depth from
``observation.<camera>_depth`` (B,H,W,1) to ``observation.images.<camera>_depth`` (B,1,H,W) metres, and
the stored-form normals from ``observation.normal`` (B,H,W,3) in 0..255 to (B,3,H,W) in [0, 1]: the
keys and forms of the generated datasets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.processor import ObservationProcessorStep, PolicyProcessorPipeline, ProcessorStepRegistry
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE, OBS_STR

from lerobot_normals.envs.franka_kitchen import ACTION_NAMES as KITCHEN_ACTION_NAMES
from lerobot_normals.envs.franka_kitchen import CAMERA_NAME as KITCHEN_CAMERA
from lerobot_normals.envs.franka_kitchen import DEFAULT_EPISODE_STEPS as KITCHEN_EPISODE_STEPS
from lerobot_normals.envs.franka_kitchen import STATE_NAMES as KITCHEN_STATE_NAMES
from lerobot_normals.envs.franka_kitchen.gym_env import GYM_ID as KITCHEN_GYM_ID
from lerobot_normals.envs.franka_kitchen.gym_env import check_image_size as check_kitchen_image_size
from lerobot_normals.envs.franka_kitchen.gym_env import check_robot_mesh_cell_mm
from lerobot_normals.envs.franka_kitchen.gym_env import register_gym_env as register_kitchen_gym_env
from lerobot_normals.envs.rendering import check_render_profile
from lerobot_normals.envs.xarm_insertion.gym_env import DEFAULT_EPISODE_STEPS, GYM_IDS, register_gym_envs
from lerobot_normals.envs.xarm_insertion.options import SceneOptions

__all__ = [
    "XArmInsertionEnvConfig",
    "FrankaKitchenEnvConfig",
    "CameraDepthToImageStep",
    "WristDepthToImageStep",
]

register_gym_envs()
register_kitchen_gym_env()

_DEPTH = f"{OBS_IMAGES}.wrist_depth"
_NORMAL = f"{OBS_STR}.normal"
_NORMAL_IMAGE = f"{OBS_IMAGES}.wrist_normal"
_KITCHEN_DEPTH = f"{OBS_IMAGES}.{KITCHEN_CAMERA}_depth"


@dataclass
@ProcessorStepRegistry.register(name="lerobot_normals_camera_depth")
class CameraDepthToImageStep(ObservationProcessorStep):
    """``observation.<camera>_depth`` (B,H,W,1) metres -> ``observation.images.<camera>_depth`` (B,1,H,W);
    ``observation.normal`` (B,H,W,3) in 0..255 -> (B,3,H,W) in [0, 1] (the dataset's stored form)."""

    camera: str = "wrist"

    @property
    def _raw_depth(self) -> str:
        return f"{OBS_STR}.{self.camera}_depth"

    def observation(self, observation: dict) -> dict:
        out = dict(observation)
        if self._raw_depth in out:
            depth = torch.as_tensor(out.pop(self._raw_depth)).float()
            if depth.ndim == 3:  # unbatched (H, W, 1)
                depth = depth.unsqueeze(0)
            out[f"{OBS_IMAGES}.{self.camera}_depth"] = depth.permute(0, 3, 1, 2).contiguous()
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
        if self._raw_depth in obs:
            ft = obs.pop(self._raw_depth)
            h, w = ft.shape[:2]
            obs[f"{OBS_IMAGES}.{self.camera}_depth"] = PolicyFeature(type=FeatureType.VISUAL, shape=(1, h, w))
        return features


@dataclass
@ProcessorStepRegistry.register(name="xarm_insertion_wrist_depth")
class WristDepthToImageStep(CameraDepthToImageStep):
    """:class:`CameraDepthToImageStep` for the xArm suite's ``wrist`` camera (its registered name kept)."""

    camera: str = "wrist"


@EnvConfig.register_subclass("xarm_insertion")
@dataclass
class XArmInsertionEnvConfig(EnvConfig, SceneOptions):
    """Simulated xArm 7 wrist-camera insertion (tasks: plug_in_socket, usb_insertion, card_swipe); the
    scene's settings (appearance, size, geometry shift, clearance, ...) are :class:`SceneOptions`'."""

    task: str | None = "plug_in_socket"
    fps: int = 6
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
        self.check(self.task)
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
            **self.scene_kwargs(),
            "render_mode": self.render_mode,
            "normals": self.normals,
            "max_episode_steps": self.episode_length,
        }

    def get_env_processors(self):
        return PolicyProcessorPipeline(steps=[WristDepthToImageStep()]), PolicyProcessorPipeline(steps=[])


@EnvConfig.register_subclass("franka_kitchen")
@dataclass
class FrankaKitchenEnvConfig(EnvConfig):
    """Franka Kitchen, all 7 tasks in any order, DynaMo's camera and score
    (:mod:`lerobot_normals.envs.franka_kitchen.gym_env`).

    ``observation.state`` is the robot's 9 joint positions (7 arm angles, 2 finger slides); ``action``
    the 9 joint velocities in [-1, 1]. The return counts completed tasks; success is 4 or more.
    """

    task: str | None = "all"
    fps: int = 12  # 40 substeps of 2 ms: 12.5 Hz, which gymnasium-robotics rounds to 12
    image_size: int = 224  # DynaMo's and the paper's; 128 for the cheaper runs
    depth: bool = True
    # also expose normals from the rendered depth as observation.normal (stored form, as datasets hold)
    normals: bool = True
    render_profile: str = "fast"
    robot_noise_ratio: float = 0.01  # gymnasium-robotics' observation noise, kept as the original ran
    object_noise_ratio: float = 0.0005
    # render the robot from meshes clustered in cells of this size (None: the full meshes, as DynaMo's
    # images were made); 10 halves the render's cost at 128 px (envs/franka_kitchen/meshes.py)
    robot_mesh_cell_mm: float | None = None
    episode_length: int = KITCHEN_EPISODE_STEPS
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            KITCHEN_CAMERA: f"{OBS_IMAGES}.{KITCHEN_CAMERA}",
            f"{KITCHEN_CAMERA}_depth": _KITCHEN_DEPTH,
            "normal": _NORMAL,
        }
    )

    def __post_init__(self) -> None:
        if self.task != "all":
            raise ValueError(
                f"task must be 'all' (the 7 kitchen tasks in any order, DynaMo's protocol), got {self.task!r}"
            )
        check_kitchen_image_size(self.image_size)
        check_render_profile(self.render_profile)
        if self.fps != 12:
            raise ValueError(
                f"the kitchen steps at 12 Hz (40 substeps of 2 ms); fps must be 12, got {self.fps}"
            )
        if int(self.episode_length) < 1:
            raise ValueError(f"episode_length must be >= 1 step (DynaMo's is 280), got {self.episode_length}")
        for name in ("robot_noise_ratio", "object_noise_ratio"):
            if not float(getattr(self, name)) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.render_mode != "rgb_array":
            raise ValueError(f"render_mode must be 'rgb_array', got {self.render_mode!r}")
        check_robot_mesh_cell_mm(self.robot_mesh_cell_mm)
        n = int(self.image_size)
        if not self.features:
            self.features = {
                ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(len(KITCHEN_ACTION_NAMES),)),
                "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(len(KITCHEN_STATE_NAMES),)),
                KITCHEN_CAMERA: PolicyFeature(type=FeatureType.VISUAL, shape=(n, n, 3)),
            }
            if self.depth:
                self.features[f"{KITCHEN_CAMERA}_depth"] = PolicyFeature(
                    type=FeatureType.VISUAL, shape=(n, n, 1)
                )
            if self.normals:
                self.features["normal"] = PolicyFeature(type=FeatureType.VISUAL, shape=(n, n, 3))

    @property
    def package_name(self) -> str:
        return "lerobot_normals.envs.configs"

    @property
    def gym_id(self) -> str:
        return KITCHEN_GYM_ID

    @property
    def gym_kwargs(self) -> dict:
        return {
            "image_size": int(self.image_size),
            "depth": self.depth,
            "normals": self.normals,
            "render_profile": self.render_profile,
            "render_mode": self.render_mode,
            "robot_noise_ratio": float(self.robot_noise_ratio),
            "object_noise_ratio": float(self.object_noise_ratio),
            "robot_mesh_cell_mm": self.robot_mesh_cell_mm,
            "max_episode_steps": int(self.episode_length),
        }

    def get_env_processors(self):
        return PolicyProcessorPipeline(
            steps=[CameraDepthToImageStep(camera=KITCHEN_CAMERA)]
        ), PolicyProcessorPipeline(steps=[])
