"""Helpers the xArm teleoperators share: action keys, the robot lookup, delta <-> dict."""

from __future__ import annotations

from functools import cached_property

import numpy as np
from lerobot.teleoperators.teleoperator import Teleoperator

from lerobot_normals.geometry.pose import matrix_to_rpy
from lerobot_normals.robots.xarm import live_robots
from lerobot_normals.robots.xarm.config_xarm import ACTION_KEYS

__all__ = ["ACTION_KEYS", "XArmActionTeleoperator", "delta_to_action", "zero_action", "lookup_robot"]


class XArmActionTeleoperator(Teleoperator):
    """Base of the xArm teleoperators: they emit exactly the robot's action keys, take no feedback
    and need no calibration. Subclasses implement connect, disconnect and get_action."""

    @cached_property
    def action_features(self) -> dict[str, type]:
        return dict.fromkeys(ACTION_KEYS, float)

    @cached_property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass


def delta_to_action(dp, dR, gripper: float) -> dict[str, float]:
    """(tool-frame translation, rotation matrix, gripper) -> the robot's action dict."""
    values = [*np.asarray(dp, dtype=float), *matrix_to_rpy(dR), float(gripper)]
    return {k: float(v) for k, v in zip(ACTION_KEYS, values, strict=True)}


def zero_action(gripper: float) -> dict[str, float]:
    return delta_to_action(np.zeros(3), np.eye(3), gripper)


def lookup_robot(robot_id: str | None):
    """The connected ``XArm`` with this id (or the only one); None when there is none in this process."""
    return live_robots.lookup(robot_id)
