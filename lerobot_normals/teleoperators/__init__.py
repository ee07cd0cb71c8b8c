"""Teleoperators for the xArm; importing this package registers every config with LeRobot.

- ``--teleop.type=vr``: VR controller / tracker over UDP (or ZMQ), clutch, watchdog;
- ``--teleop.type=xarm_keyboard``: held keys jog the tool frame (pynput);
- ``--teleop.type=xarm_expert``: the simulator's scripted expert (``--robot.backend=sim``).
All emit exactly the xarm robot's action keys (``delta_*.pos`` + ``gripper.pos``).
"""

from .vr import VRTeleop, VRTeleopConfig
from .xarm_expert import XArmExpertTeleop, XArmExpertTeleopConfig
from .xarm_keyboard import XArmKeyboardTeleop, XArmKeyboardTeleopConfig

__all__ = [
    "VRTeleop",
    "VRTeleopConfig",
    "XArmExpertTeleop",
    "XArmExpertTeleopConfig",
    "XArmKeyboardTeleop",
    "XArmKeyboardTeleopConfig",
]
