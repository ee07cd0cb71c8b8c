"""xarm_keyboard key mapping (events injected, no display needed) and plugin registration."""

from __future__ import annotations

import subprocess
import sys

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


def test_plugin_import_registers_robot_and_teleops():
    """What LeRobot's CLIs do: import the lerobot_policy_* distribution, then look the types up."""
    code = (
        "import lerobot_policy_normals\n"
        "from lerobot.robots.config import RobotConfig\n"
        "from lerobot.teleoperators.config import TeleoperatorConfig\n"
        "print(RobotConfig.get_choice_class('xarm').__name__)\n"
        "print(*[TeleoperatorConfig.get_choice_class(n).__name__ for n in ('vr', 'xarm_keyboard', 'xarm_expert')])\n"
        "import sys; print('xarm' in sys.modules, 'mujoco' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.split("\n")
    assert lines[0] == "XArmConfig"
    assert lines[1] == "VRTeleopConfig XArmKeyboardTeleopConfig XArmExpertTeleopConfig"
    assert lines[2].split()[0] == "False"  # the SDK is imported lazily, on connect only
