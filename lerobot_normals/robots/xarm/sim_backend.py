"""Simulator backend: the same robot, features and action semantics against the MuJoCo suite.

``XArmInsertionSim.apply_action`` executes one full control period (1/6 s of sim time, with its own
120 Hz interpolation), so the robot's ``fps`` must equal the simulator's ``control_hz``: stepping it
at another rate would silently change the meaning of an action.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from lerobot_normals.geometry.pose import matrix_to_rpy, rpy_to_matrix

from .backend import EEState
from .config_xarm import WRIST_DEPTH_KEY, WRIST_KEY, XArmConfig

logger = logging.getLogger(__name__)

DEFAULT_SIM_TASK = "plug_in_socket"


def import_sim() -> type:
    try:
        from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim
    except ImportError as err:
        raise ImportError(
            f"robot.backend=sim needs the MuJoCo insertion suite (lerobot_normals.envs.xarm_insertion) and "
            f"mujoco: {err}"
        ) from err
    return XArmInsertionSim


class SimBackend:
    def __init__(self, config: XArmConfig):
        self.config = config
        self.sim = None
        sim_cls = import_sim()
        self.max_translation = config.max_translation or float(sim_cls.max_translation)
        self.max_rotation = config.max_rotation or float(sim_cls.max_rotation)
        self.workspace = (
            None
            if config.workspace_min is None
            else (np.asarray(config.workspace_min, float), np.asarray(config.workspace_max, float))
        )
        self.episode = 0
        self._obs: dict | None = None
        self._success_steps = 0
        self._last_send_t: float | None = None
        self._fast_sends = 0

    @property
    def is_connected(self) -> bool:
        return self.sim is not None

    def connect(self) -> None:
        cfg = self.config
        sim_cls = import_sim()
        if cfg.fps != sim_cls.control_hz:
            raise ValueError(
                f"robot.fps={cfg.fps} does not match the simulator's control rate ({sim_cls.control_hz} Hz): "
                f"one sim action is one 1/{sim_cls.control_hz} s step. Use --robot.fps={sim_cls.control_hz} "
                f"and --dataset.fps={sim_cls.control_hz} (or --fps for teleoperate/rollout)."
            )
        self.sim = sim_cls(
            task=cfg.sim_task or DEFAULT_SIM_TASK,
            appearance=cfg.sim_appearance,
            image_size=cfg.image_size,
            render_profile=cfg.sim_render_profile,
            geometry_shift=cfg.sim_geometry_shift,
        )
        self.episode = 0
        self.reset()

    def reset(self) -> None:
        """Start a new scene (seeded sim_seed + episode index when sim_seed is set)."""
        seed = None if self.config.sim_seed is None else self.config.sim_seed + self.episode
        self._obs = self.sim.reset(seed=seed)
        self._success_steps = 0
        self.episode += 1

    def _observation(self) -> dict:
        if self._obs is None:
            self._obs = self.sim.observation()
        return self._obs

    def read_state(self) -> EEState:
        s = np.asarray(self._observation()["state"], dtype=float)
        return EEState(position=s[:3].copy(), rotation=rpy_to_matrix(s[3:6]), gripper=float(s[6]))

    def read_images(self) -> dict[str, np.ndarray]:
        obs = self._observation()
        out = {WRIST_KEY: obs["wrist"]}
        if self.config.depth_enabled:
            out[WRIST_DEPTH_KEY] = obs["wrist_depth"]
        return out

    def reference_pose(self) -> tuple[np.ndarray, np.ndarray]:
        T = np.asarray(self.sim.tcp_pose)
        return T[:3, 3].copy(), T[:3, :3].copy()

    def _check_call_rate(self) -> None:
        """Warn once when the caller loops much faster than the sim's rate (e.g. teleoperate's 60 Hz)."""
        now = time.monotonic()
        if self._last_send_t is not None and now - self._last_send_t < 0.5 / self.sim.control_hz:
            self._fast_sends += 1
            if self._fast_sends == 5:
                logger.warning(
                    "send_action is called faster than the simulator's %d Hz: each call advances 1/%d s of "
                    "sim time, so the sim runs faster than real time. Pass --fps=%d (teleoperate/rollout) or "
                    "--dataset.fps=%d (record).",
                    self.sim.control_hz,
                    self.sim.control_hz,
                    self.sim.control_hz,
                    self.sim.control_hz,
                )
        self._last_send_t = now

    def send_ee_delta(
        self, dp: np.ndarray, dR: np.ndarray, gripper: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        self._check_call_rate()
        action = np.concatenate([np.asarray(dp, float), matrix_to_rpy(dR), [gripper]])
        applied = np.asarray(self.sim.apply_action(action), dtype=float)
        self._obs = None
        hold_steps = self.config.sim_reset_after_success_s * self.sim.control_hz
        if hold_steps > 0:
            self._success_steps = self._success_steps + 1 if self.sim.is_success() else 0
            if self._success_steps >= hold_steps:
                logger.info("sim episode %d solved; resetting the scene", self.episode)
                self.reset()
        return applied[:3], rpy_to_matrix(applied[3:6]), float(applied[6])

    def disconnect(self) -> None:
        if self.sim is not None:
            sim, self.sim = self.sim, None
            sim.close()
        self._obs = None

    def recover(self) -> None:
        """Nothing latches errors in simulation; recovering means a fresh scene."""
        self.reset()
