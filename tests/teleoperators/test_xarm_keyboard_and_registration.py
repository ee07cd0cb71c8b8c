"""xarm_keyboard key mapping (events injected, no display needed).

Registration of the robot and the teleoperators (the names, their config classes, no SDK import) is
checked in a fresh interpreter by tests/test_plugin.py, in the same subprocess as the plugin scan.
"""

from __future__ import annotations

import pytest

from lerobot_normals.robots.xarm import ACTION_KEYS
from lerobot_normals.teleoperators import XArmKeyboardTeleop, XArmKeyboardTeleopConfig


def test_keys_map_to_tool_frame_steps(tmp_path):
    teleop = XArmKeyboardTeleop(
        XArmKeyboardTeleopConfig(translation_step=0.01, rotation_step=0.05, calibration_dir=tmp_path)
    )
    teleop.connect()  # headless here: warns, still connected, zero motion
    try:
        a = teleop.get_action()
        assert list(a) == list(ACTION_KEYS) and all(v == 0.0 for v in a.values())
        teleop.press("w")
        teleop.press("f")
        teleop.press("q")
        teleop.press("c")
        a = teleop.get_action()
        assert a["delta_x.pos"] == pytest.approx(0.01)
        assert a["delta_z.pos"] == pytest.approx(0.01)
        assert a["delta_yaw.pos"] == pytest.approx(0.05)
        assert a["gripper.pos"] == 1.0
        teleop.press("s")  # opposite keys cancel
        assert teleop.get_action()["delta_x.pos"] == pytest.approx(0.0)
        for k in "wsfq":
            teleop.release(k)
        teleop.press("o")
        a = teleop.get_action()
        assert all(a[k] == 0.0 for k in ACTION_KEYS[:6]) and a["gripper.pos"] == 0.0
    finally:
        teleop.disconnect()


def test_step_validation():
    with pytest.raises(ValueError, match="translation_step"):
        XArmKeyboardTeleopConfig(translation_step=0.0)
