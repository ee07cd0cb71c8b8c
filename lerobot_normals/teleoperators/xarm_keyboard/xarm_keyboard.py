"""``XArmKeyboardTeleop``: held keys -> tool-frame deltas, same action keys as every xArm teleop.

Keys (letters only: lerobot-record already uses the arrow keys and Esc for episode control):
    w / s   +x / -x (tool)        a / d   +y / -y (tool)
    r / f   -z / +z (tool; +z points out of the gripper, so f approaches)
    j / l   roll -/+              i / k   pitch +/-          q / e   yaw +/-
    c       close gripper         o       open gripper
Key capture uses pynput (a desktop session). Without it the teleop still connects and emits zero
motion, with one clear warning, so scripted tests and headless machines keep working.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import numpy as np
from lerobot.utils.decorators import check_if_already_connected, check_if_not_connected

from lerobot_normals.geometry.pose import rpy_to_matrix

from ..common import XArmActionTeleoperator, delta_to_action
from .config_xarm_keyboard import XArmKeyboardTeleopConfig

logger = logging.getLogger(__name__)

# key -> (axis index in [dx, dy, dz, droll, dpitch, dyaw], sign)
KEYMAP: dict[str, tuple[int, float]] = {
    "w": (0, 1.0),
    "s": (0, -1.0),
    "a": (1, 1.0),
    "d": (1, -1.0),
    "r": (2, -1.0),
    "f": (2, 1.0),
    "j": (3, -1.0),
    "l": (3, 1.0),
    "i": (4, 1.0),
    "k": (4, -1.0),
    "q": (5, 1.0),
    "e": (5, -1.0),
}
GRIPPER_KEYS = {"c": 1.0, "o": 0.0}


class XArmKeyboardTeleop(XArmActionTeleoperator):
    config_class = XArmKeyboardTeleopConfig
    name = "xarm_keyboard"

    def __init__(self, config: XArmKeyboardTeleopConfig):
        super().__init__(config)
        self.config = config
        self._pressed: set[str] = set()
        self._lock = threading.Lock()
        self._gripper = 0.0
        self._listener = None
        self._connected = False
        self.capturing = False  # True when real key events can arrive

    @check_if_already_connected
    def connect(self, calibrate: bool = True) -> None:
        from lerobot.utils.keyboard_input import pynput_can_capture

        if pynput_can_capture():
            from pynput import keyboard

            self._listener = keyboard.Listener(
                on_press=lambda k: self.press(getattr(k, "char", None)),
                on_release=lambda k: self.release(getattr(k, "char", None)),
            )
            self._listener.start()
            self.capturing = True
        else:
            logger.warning(
                "xarm_keyboard: key capture is unavailable here (needs pynput and an X11/macOS/Windows "
                "desktop session; pip install pynput). The teleop will emit zero motion."
            )
        self._connected = True

    @check_if_not_connected
    def disconnect(self) -> None:
        if self._listener is not None:
            self._listener.stop()
            self._listener = None
        self._connected = False
        self.capturing = False

    def press(self, char: str | None) -> None:
        """Key-down event (called by the pynput listener; public so it can be scripted)."""
        if not char:
            return
        char = char.lower()
        with self._lock:
            if char in GRIPPER_KEYS:
                self._gripper = GRIPPER_KEYS[char]
            elif char in KEYMAP:
                self._pressed.add(char)

    def release(self, char: str | None) -> None:
        if not char:
            return
        with self._lock:
            self._pressed.discard(char.lower())

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        pass

    @check_if_not_connected
    def get_action(self) -> dict[str, float]:
        v = np.zeros(6)
        with self._lock:
            for key in self._pressed:
                axis, sign = KEYMAP[key]
                v[axis] += sign
            gripper = self._gripper
        v[:3] *= self.config.translation_step
        v[3:] *= self.config.rotation_step
        return delta_to_action(v[:3], rpy_to_matrix(v[3:]), gripper)
