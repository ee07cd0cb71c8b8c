from .config_vr import VRTeleopConfig
from .vr import VRTeleop

__all__ = ["VRTeleop", "VRTeleopConfig"]
