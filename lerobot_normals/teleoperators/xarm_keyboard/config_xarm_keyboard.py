"""``--teleop.type=xarm_keyboard``: hold keys to jog the xArm tool frame (quick tests, no VR needed)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig


@TeleoperatorConfig.register_subclass("xarm_keyboard")
@dataclass
class XArmKeyboardTeleopConfig(TeleoperatorConfig):
    # Tool-frame motion per control step while a key is held.
    translation_step: float = 0.01  # m
    rotation_step: float = 0.05  # rad

    def __post_init__(self):
        if self.translation_step <= 0 or self.rotation_step <= 0:
            raise ValueError(
                f"teleop.translation_step={self.translation_step} and teleop.rotation_step="
                f"{self.rotation_step} must be > 0"
            )
