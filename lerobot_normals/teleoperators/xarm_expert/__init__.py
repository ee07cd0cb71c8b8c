from .config_xarm_expert import XArmExpertTeleopConfig
from .xarm_expert import XArmExpertTeleop

__all__ = ["XArmExpertTeleop", "XArmExpertTeleopConfig"]
