"""Gymnasium wrapper of gymnasium-robotics' ``FrankaKitchen-v1``, scored and seen as DynaMo ran it.

Contract (DynaMo's ``KitchenAllV0`` protocol, /work/shared/research/kitchen.md):

- **Tasks:** all 7 (:data:`TASK_NAMES`) in any order. gymnasium-robotics decides completion: a task is
  done when the L2 distance between its element's joint values and its goal is *below* 0.3
  (``kitchen_env.BONUS_THRESH``, compared with ``<``; the kettle's element is its 7-d free joint, position
  and quaternion), and it is then removed, so it is never counted twice. The threshold is theirs, not
  re-implemented here.
- **Reward:** the number of tasks completed that step (their ``compute_reward``), so an episode's return
  counts completions (LeRobot's ``avg_sum_reward`` is DynaMo's score). ``info["is_success"]`` is true
  once 4 or more are done (:data:`SUCCESS_TASKS`); ``info["n_completed"]`` counts them.
  ``terminated`` when all 7 are done; ``truncated`` at 280 steps (the ``TimeLimit`` of the gym id).
- **Actions:** the original 9-d joint velocities in [-1, 1] (7 arm, 2 fingers); 40 substeps of 2 ms,
  12.5 Hz.
- **Observations** (what ``lerobot.envs.utils.preprocess_observation`` expects):
  ``agent_pos`` float32 (9,) -> ``observation.state``: the robot's joint positions, qpos[0:9]
  (:data:`STATE_NAMES`), with the env's own observation noise (``robot_noise_ratio``, 0.01 by
  default) as the original policies saw them; ``pixels = {"front": uint8 (H,W,3)}`` ->
  ``observation.images.front``; with ``depth``, ``front_depth`` float32 (H,W,1) metres along the
  optical axis, **0 where no surface is hit** (the renderer reads up to 333 m there: the far plane,
  ``zfar * extent``); with ``normals``, ``normal`` uint8 (H,W,3): camera-frame unit normals from that
  depth (``depth_to_normals`` with the camera's exact pinhole intrinsics from ``fovy``) in the
  project's stored form round((n+1)/2*255), invalid = 0, as the xArm suite emits them.
- **Camera:** DynaMo's fixed free camera (:mod:`.camera`), rendered offscreen with the project's
  ``fast`` profile (no shadows, reflections, multisampling) and no skybox, from the kinematics of the
  current qpos (:class:`KitchenCamera`: a frame is a function of qpos alone, so a recorded state
  re-renders bit-identically; until 2026-12-17 the stepped ``MjData`` was drawn, whose body poses lag
  its qpos by one 2 ms substep). The colour and depth
  buffers come from **one** draw (``CameraRenderer``'s one-pass path: identical to two passes in this
  profile except behind the microwave's glass, which the depth then sees through, as the colour does): at 128 px on the 2-core VM (load 2.4-3.8) a colour draw cost 43-53 ms and
  ``mujoco.Renderer``'s depth pass 20 ms more (a second draw of the same geometry, lighting and
  textures off), so one pass leaves the step the colour draw plus physics: 1.5x the two passes per
  CPU-second (benchmarks/RESULTS.md). Most of that draw is the robot: its 10 visual meshes hold 134k of the scene's 142k triangles (the
  colour draw runs 2.2x as fast with them hidden). ``robot_mesh_cell_mm`` (off by default) coarsens
  them for rendering only (:mod:`.meshes`): 10 mm halves the render's CPU time at 0.35/255 mean
  change in the image.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_normals.envs.franka_kitchen import (
    CAMERA_NAME,
    DEFAULT_EPISODE_STEPS,
    STATE_NAMES,
    SUCCESS_TASKS,
    TASK_DESCRIPTION,
    TASK_NAMES,
)

__all__ = [
    "FrankaKitchenEnv",
    "KitchenCamera",
    "make_kitchen",
    "GYM_ID",
    "register_gym_env",
    "MIN_IMAGE_SIZE",
    "MAX_IMAGE_SIZE",
]

GYM_ID = "lerobot_normals/FrankaKitchenAll-v0"
MIN_IMAGE_SIZE = 16
MAX_IMAGE_SIZE = 1024  # the kitchen model's offscreen buffer is 2560 x 1920


def check_image_size(image_size: int) -> int:
    if not MIN_IMAGE_SIZE <= int(image_size) <= MAX_IMAGE_SIZE:
        raise ValueError(
            f"image_size must be in [{MIN_IMAGE_SIZE}, {MAX_IMAGE_SIZE}] pixels, got {image_size}"
        )
    return int(image_size)


def check_robot_mesh_cell_mm(cell_mm: float | None) -> float | None:
    if cell_mm is not None and not (np.isfinite(cell_mm) and 0.0 < float(cell_mm) <= 100.0):
        raise ValueError(
            f"robot_mesh_cell_mm must be None (the full meshes) or in (0, 100] mm, got {cell_mm!r}"
        )
    return None if cell_mm is None else float(cell_mm)


def make_kitchen(robot_noise_ratio: float = 0.01, object_noise_ratio: float = 0.0005):
    """gymnasium-robotics' ``KitchenEnv`` as this env runs it (all 7 tasks, removed once done, terminating
    at 7), without a camera: the physics the env steps and ``generate --env=franka_kitchen`` records."""
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv

    return KitchenEnv(
        tasks_to_complete=list(TASK_NAMES),
        terminate_on_tasks_completed=True,
        remove_task_when_completed=True,
        robot_noise_ratio=float(robot_noise_ratio),
        object_noise_ratio=float(object_noise_ratio),
    )


class KitchenCamera:
    """DynaMo's view of the kitchen as a pure function of the joint positions: :meth:`render` (qpos (30,))
    and :meth:`observation` (the env's image entries).

    Why a function of qpos: after ``mj_step`` the body poses in ``MjData`` are those of the *last
    substep's start* (``mj_step`` computes kinematics before integrating), so rendering the stepped data
    shows the robot 2 ms behind its qpos, and a saved state could not reproduce the frame. Here the
    qpos is copied into a scratch ``MjData`` whose kinematics (``mj_kinematics``, ``mj_comPos``,
    ``mj_camlight``) are computed before the draw: the frame depends on qpos alone (the kitchen model
    has no mocap bodies, tendons, skins or flexes, whose poses would need more), the physics data is
    never touched, and ``generate`` re-renders a recorded state bit-identically
    (tests/envs/test_kitchen_demos.py).
    """

    def __init__(
        self,
        model,
        image_size: int,
        *,
        depth: bool = True,
        normals: bool = True,
        render_profile: str = "fast",
    ) -> None:
        import mujoco

        from lerobot_normals.envs.franka_kitchen.camera import free_camera
        from lerobot_normals.envs.rendering import CameraRenderer

        n = check_image_size(image_size)
        self.model = model
        self.scratch = mujoco.MjData(model)
        self.camera = free_camera()
        self.renderer = CameraRenderer(model, self.camera, n, n, profile=render_profile, skybox=False)
        self.image_size = n
        self.with_depth, self.with_normals = bool(depth), bool(normals)

    @property
    def intrinsics(self) -> np.ndarray:
        return self.renderer.intrinsics

    def camera_info(self):
        """The pinhole camera of the emitted images as a :class:`lerobot_normals.normals.cameras.Camera`."""
        from lerobot_normals.normals.cameras import Camera

        return Camera("pinhole", self.intrinsics, (), self.image_size, self.image_size)

    def render(self, qpos: np.ndarray):
        """The :class:`~lerobot_normals.envs.rendering.RenderedFrame` of the kitchen at ``qpos``."""
        import mujoco

        d = self.scratch
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_comPos(self.model, d)
        mujoco.mj_camlight(self.model, d)
        return self.renderer.render(d)

    def observation(self, qpos: np.ndarray) -> dict[str, np.ndarray]:
        """``{"front": rgb, "front_depth": (H,W,1) m, "normal": stored-form}`` (as enabled) at ``qpos``."""
        frame = self.render(qpos)
        out = {CAMERA_NAME: frame.rgb}
        if self.with_depth:
            out[f"{CAMERA_NAME}_depth"] = frame.depth[..., None]
        if self.with_normals:
            out["normal"] = encoded_normals(frame.depth, frame.intrinsics)
        return out

    def close(self) -> None:
        self.renderer.close()


class FrankaKitchenEnv(gym.Env):
    """All 7 kitchen tasks, any order; reward = completions that step, success at 4 (module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 12}

    def __init__(
        self,
        image_size: int = 224,
        depth: bool = True,
        normals: bool = True,
        render_profile: str = "fast",
        render_mode: str | None = "rgb_array",
        robot_noise_ratio: float = 0.01,
        object_noise_ratio: float = 0.0005,
        robot_mesh_cell_mm: float | None = None,
    ) -> None:
        super().__init__()
        n = check_image_size(image_size)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        self.kitchen = make_kitchen(robot_noise_ratio, object_noise_ratio)
        self.model, self.data = self.kitchen.model, self.kitchen.data
        from lerobot_normals.envs.franka_kitchen.meshes import coarsen_robot

        self.robot_triangles = coarsen_robot(self.model, robot_mesh_cell_mm)  # before the renderer
        self.view = KitchenCamera(self.model, n, depth=depth, normals=normals, render_profile=render_profile)
        self.camera, self.renderer = self.view.camera, self.view.renderer
        self.image_size = n
        self.with_depth = bool(depth)
        self.with_normals = bool(normals)
        self.render_mode = render_mode
        spaces_: dict[str, spaces.Space] = {
            "pixels": spaces.Dict({CAMERA_NAME: spaces.Box(0, 255, (n, n, 3), dtype=np.uint8)}),
            "agent_pos": spaces.Box(-np.inf, np.inf, (len(STATE_NAMES),), dtype=np.float32),
        }
        if self.with_depth:
            spaces_[f"{CAMERA_NAME}_depth"] = spaces.Box(0.0, np.inf, (n, n, 1), dtype=np.float32)
        if self.with_normals:
            spaces_["normal"] = spaces.Box(0, 255, (n, n, 3), dtype=np.uint8)
        self.observation_space = spaces.Dict(spaces_)
        self.action_space = spaces.Box(-1.0, 1.0, (9,), dtype=np.float32)
        self.task = "all"
        self.task_description = TASK_DESCRIPTION
        self._last_rgb: np.ndarray | None = None

    # ------------------------------------------------------------------ observation
    @property
    def completed(self) -> list[str]:
        """Tasks completed so far this episode, in the order they were done."""
        return list(self.kitchen.episode_task_completions)

    def _obs(self, kitchen_obs: dict) -> dict[str, Any]:
        images = self.view.observation(self.data.qpos)
        self._last_rgb = images.pop(CAMERA_NAME)
        return {
            "pixels": {CAMERA_NAME: self._last_rgb},
            "agent_pos": kitchen_obs["observation"][: len(STATE_NAMES)].astype(np.float32),
            **images,
        }

    def _info(self) -> dict[str, Any]:
        done = len(self.kitchen.episode_task_completions)
        return {"is_success": done >= SUCCESS_TASKS, "n_completed": done}

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31))
        kitchen_obs, _ = self.kitchen.reset(seed=seed)
        return self._obs(kitchen_obs), self._info()

    def step(self, action: np.ndarray):
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (9,):
            raise ValueError(f"action: expected 9 joint velocities in [-1, 1], got shape {action.shape}")
        kitchen_obs, reward, terminated, truncated, _ = self.kitchen.step(action)
        return self._obs(kitchen_obs), float(reward), bool(terminated), bool(truncated), self._info()

    def render(self) -> np.ndarray:
        if self._last_rgb is None:
            self._last_rgb = self.view.render(self.data.qpos).rgb
        return self._last_rgb

    def close(self) -> None:
        self.view.close()
        self.kitchen.close()


def encoded_normals(depth: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """Stored-form normals uint8 (H,W,3) from z-depth (H,W) metres (0 = invalid) and 3x3 intrinsics."""
    import torch

    from lerobot_normals.envs.rendering import one_torch_thread
    from lerobot_normals.normals import depth_to_normals, encode_normals

    with one_torch_thread():  # the same bytes, without two OpenMP threads spin-waiting on a shared CPU
        n, valid = depth_to_normals(torch.from_numpy(depth)[None, None], torch.from_numpy(intrinsics))
        q = encode_normals(n[0], valid[0])  # channel-first: torch's channel-last reduction is far slower
        return np.ascontiguousarray(q.permute(1, 2, 0).numpy())


def register_gym_env() -> None:
    """Register :data:`GYM_ID` with gymnasium, with its 280-step ``TimeLimit`` (idempotent)."""
    if GYM_ID in gym.registry:
        return
    gym.register(
        id=GYM_ID,
        entry_point="lerobot_normals.envs.franka_kitchen.gym_env:FrankaKitchenEnv",
        max_episode_steps=DEFAULT_EPISODE_STEPS,
        disable_env_checker=True,
    )
