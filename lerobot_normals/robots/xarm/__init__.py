"""``--robot.type=xarm``: importing this package registers :class:`XArmConfig` with LeRobot.

``XArm`` is exported here because LeRobot's ``make_device_from_device_class`` looks for the device
class in the config module's parent package first. Neither import pulls in xarm-python-sdk or MuJoCo;
backends import them on connect.
"""

from .config_xarm import ACTION_KEYS, STATE_KEYS, XArmConfig
from .xarm import XArm

__all__ = ["ACTION_KEYS", "STATE_KEYS", "XArm", "XArmConfig"]
