from .config_xarm_keyboard import XArmKeyboardTeleopConfig
from .xarm_keyboard import XArmKeyboardTeleop

__all__ = ["XArmKeyboardTeleop", "XArmKeyboardTeleopConfig"]
