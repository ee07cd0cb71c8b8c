"""Gymnasium wrapper of :class:`XArmInsertionSim`, shaped for LeRobot's eval loop.

Observation dict (what ``lerobot.envs.utils.preprocess_observation`` expects):
``pixels = {"wrist": uint8 (H,W,3)}`` -> ``observation.images.wrist``; ``agent_pos`` (7,) ->
``observation.state``; ``wrist_depth`` float32 (H,W,1) metres passes through as
``observation.wrist_depth`` (it must not go under ``pixels``: that path asserts uint8 and divides by
255) and the env preprocessor (``configs.WristDepthToImageStep``) moves it to
``observation.images.wrist_depth`` with shape (B,1,H,W), matching the generated datasets.
``normal`` uint8 (H,W,3) holds the stored form of the wrist normals (round((n+1)/2*255), exactly what
``lerobot-normals generate`` writes); LeRobot passes it through as ``observation.normal`` and the env
preprocessor turns it into the dataset's (B,3,H,W) float image in [0, 1]. So a policy trained on
generated data sees the same normals at evaluation, without estimating them from fisheye depth.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_normals.envs.xarm_insertion.options import SceneOptions
from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim

__all__ = ["XArmInsertionEnv", "GYM_IDS", "register_gym_envs", "DEFAULT_EPISODE_STEPS"]

#: task -> gymnasium id
GYM_IDS: dict[str, str] = {
    "plug_in_socket": "lerobot_normals/XArmPlugInSocket-v0",
    "usb_insertion": "lerobot_normals/XArmUsbInsertion-v0",
    "card_swipe": "lerobot_normals/XArmCardSwipe-v0",
}
DEFAULT_EPISODE_STEPS = 60  # 10 s at 6 Hz


class XArmInsertionEnv(gym.Env):
    """One insertion task; reward 1 and ``terminated`` on success, ``info["is_success"]`` every step."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": XArmInsertionSim.control_hz}

    def __init__(
        self,
        task: str = "plug_in_socket",
        appearance: str = "train",
        image_size: int = 128,
        render_profile: str = "fast",
        geometry_shift: bool = False,
        distractors: bool = False,
        render_mode: str | None = "rgb_array",
        normals: bool = True,
        clearance_mm: float | None = None,
        shift_range: tuple[float, float] = (0.0, 1.0),
        start_frame: str = "fixture",
        shift_xy_mm: float | None = None,
    ) -> None:
        super().__init__()
        scene = SceneOptions(
            appearance=appearance,
            image_size=image_size,
            render_profile=render_profile,
            geometry_shift=geometry_shift,
            shift_range=list(shift_range),
            start_frame=start_frame,
            shift_xy_mm=shift_xy_mm,
            clearance_mm=clearance_mm,
            distractors=distractors,
        )
        self.sim = XArmInsertionSim(task, **scene.sim_kwargs())
        self.render_mode = render_mode
        self.with_normals = normals
        n = self.sim.image_size
        spaces_ = {
            "pixels": spaces.Dict({"wrist": spaces.Box(0, 255, (n, n, 3), dtype=np.uint8)}),
            "wrist_depth": spaces.Box(0.0, np.inf, (n, n, 1), dtype=np.float32),
            "agent_pos": spaces.Box(-np.inf, np.inf, (7,), dtype=np.float32),
        }
        if normals:
            spaces_["normal"] = spaces.Box(0, 255, (n, n, 3), dtype=np.uint8)
        self.observation_space = spaces.Dict(spaces_)
        lim = np.array([self.sim.max_translation] * 3 + [self.sim.max_rotation] * 3 + [1.0], dtype=np.float32)
        low = -lim.copy()
        low[6] = 0.0
        self.action_space = spaces.Box(low, lim, dtype=np.float32)
        self.task = task
        self.task_description = self.sim.task_description
        self._last_rgb: np.ndarray | None = None

    def _obs(self) -> dict[str, Any]:
        o = self.sim.observation()
        self._last_rgb = o["wrist"]
        obs = {"pixels": {"wrist": o["wrist"]}, "wrist_depth": o["wrist_depth"], "agent_pos": o["state"]}
        if self.with_normals:
            obs["normal"] = self.sim.encoded_normals()
        return obs

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31))
        self.sim.reset(seed=seed)
        return self._obs(), {"is_success": False}

    def step(self, action: np.ndarray):
        self.sim.apply_action(np.asarray(action, dtype=np.float64))
        obs = self._obs()
        success = self.sim.is_success()
        return obs, float(success), success, False, {"is_success": success}

    def render(self) -> np.ndarray:
        if self._last_rgb is None:
            self._last_rgb = self.sim.observation()["wrist"]
        return self._last_rgb

    def close(self) -> None:
        self.sim.close()


def register_gym_envs() -> None:
    """Register the three tasks with gymnasium (idempotent)."""
    for task, gym_id in GYM_IDS.items():
        if gym_id in gym.registry:
            continue
        gym.register(
            id=gym_id,
            entry_point="lerobot_normals.envs.xarm_insertion.gym_env:XArmInsertionEnv",
            max_episode_steps=DEFAULT_EPISODE_STEPS,
            kwargs={"task": task},
            disable_env_checker=True,
        )
