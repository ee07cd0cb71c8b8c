"""Simulated xArm 7 wrist-camera insertion suite (MuJoCo).

Kept import-light: ``from lerobot_normals.envs.xarm_insertion import XArmInsertionSim`` loads MuJoCo only
when the name is touched.
"""

from __future__ import annotations

# (The headless MUJOCO_GL=egl default is set by lerobot_normals/__init__.py, which always runs first.)

TASK_NAMES: tuple[str, ...] = ("plug_in_socket", "usb_insertion", "card_swipe")
APPEARANCE_NAMES: tuple[str, ...] = ("train", "fixed", "heldout", "greenscreen")

__all__ = ["TASK_NAMES", "APPEARANCE_NAMES", "XArmInsertionSim"]


def __getattr__(name: str):
    if name == "XArmInsertionSim":
        from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim

        return XArmInsertionSim
    raise AttributeError(name)
