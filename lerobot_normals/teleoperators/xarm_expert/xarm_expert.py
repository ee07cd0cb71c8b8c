"""``XArmExpertTeleop``: demonstrations from the sim's ``expert_action()``, through LeRobot's own loops.

The expert needs the robot's simulator, which LeRobot never passes to a teleoperator; the robot puts
itself in the process-wide table of live robots (``robots/xarm/live_robots.py``, keyed by
``--robot.id``) on connect and the teleop looks it up on every ``get_action`` (lerobot-record connects
the teleop *before* the robot). The expert's action is clipped with the robot's own limits, so what
lerobot-record stores is what the robot executes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from lerobot.utils.decorators import check_if_already_connected, check_if_not_connected

from lerobot_normals.geometry.pose import rpy_to_matrix
from lerobot_normals.robots.xarm import live_robots

from ..common import ACTION_KEYS, XArmActionTeleoperator, delta_to_action, lookup_robot
from .config_xarm_expert import XArmExpertTeleopConfig


class XArmExpertTeleop(XArmActionTeleoperator):
    config_class = XArmExpertTeleopConfig
    name = "xarm_expert"

    def __init__(self, config: XArmExpertTeleopConfig):
        super().__init__(config)
        self.config = config
        self._connected = False

    @check_if_already_connected
    def connect(self, calibrate: bool = True) -> None:
        self._connected = True

    @check_if_not_connected
    def disconnect(self) -> None:
        self._connected = False

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        pass

    def _robot(self):
        robot = lookup_robot(self.config.robot_id)
        sim = getattr(getattr(robot, "backend", None), "sim", None) if robot is not None else None
        if robot is None or not robot.is_connected or sim is None:
            raise RuntimeError(
                "teleop.type=xarm_expert needs a connected --robot.type=xarm --robot.backend=sim in the same "
                f"process (teleop.robot_id={self.config.robot_id!r}; connected xarm robots: "
                f"{live_robots.connected_ids()})"
            )
        return robot, sim

    @check_if_not_connected
    def get_action(self) -> dict[str, float]:
        robot, sim = self._robot()
        a = np.asarray(sim.expert_action(), dtype=float).reshape(-1)
        if a.shape != (7,):
            raise ValueError(
                f"sim.expert_action() returned shape {a.shape}, expected (7,) = {list(ACTION_KEYS)}"
            )
        dp, dR, gripper = robot.clip_delta(a[:3], rpy_to_matrix(a[3:6]), float(a[6]))
        return delta_to_action(dp, dR, gripper)
