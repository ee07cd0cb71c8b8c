"""Simulated xArm 7 wrist-camera insertion suite (MuJoCo).

Kept import-light: ``from lerobot_normals.envs.xarm_insertion import XArmInsertionSim`` loads MuJoCo only
when the name is touched.
"""

from __future__ import annotations

import os

# Headless rendering by default (before any submodule imports mujoco); export MUJOCO_GL=glfw to override.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

TASK_NAMES: tuple[str, ...] = ("plug_in_socket", "usb_insertion", "card_swipe")
APPEARANCE_NAMES: tuple[str, ...] = ("train", "heldout", "greenscreen")

__all__ = ["TASK_NAMES", "APPEARANCE_NAMES", "XArmInsertionSim"]


def __getattr__(name: str):
    if name == "XArmInsertionSim":
        from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim

        return XArmInsertionSim
    raise AttributeError(name)
