"""``--teleop.type=xarm_expert``: the simulator's scripted expert as a LeRobot teleoperator."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig


@TeleoperatorConfig.register_subclass("xarm_expert")
@dataclass
class XArmExpertTeleopConfig(TeleoperatorConfig):
    # id of the --robot.type=xarm --robot.backend=sim robot to drive (None: the only one connected).
    robot_id: str | None = None
