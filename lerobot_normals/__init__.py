"""lerobot-normals: surface normals as a perception input for LeRobot.

Convention (fixed for the whole project): normals are unit vectors in the OpenCV camera frame
(x right, y down, z forward) and face the camera (n . ray < 0). Invalid pixels are (0, 0, 0).
"""

from __future__ import annotations

import os
import sys

__version__ = "0.1.0"

# Headless MuJoCo rendering by default on Linux machines without a display (servers, CI).
# Must happen before anything imports mujoco; an explicit MUJOCO_GL always wins.
if sys.platform.startswith("linux") and not os.environ.get("DISPLAY") and not os.environ.get("MUJOCO_GL"):
    os.environ["MUJOCO_GL"] = "egl"
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def register_all() -> None:
    """Import every module that registers something with LeRobot (configs, steps, envs, robots).

    Kept lazy so ``import lerobot_normals.normals`` stays light (no lerobot import).
    """
    import importlib

    for module in _REGISTERING_MODULES:
        importlib.import_module(module)


# Every module whose import registers a LeRobot config, processor step or gym env.
_REGISTERING_MODULES: list[str] = [
    "lerobot_normals.processor",  # live normal-estimation ProcessorStep
    "lerobot_normals.optim",  # --optimizer.type=fused_adamw
    "lerobot_normals.policies.visuo_normal.configuration_visuo_normal",  # --policy.type=visuo_normal
    "lerobot_normals.policies.visuo_normal.processor_visuo_normal",
    "lerobot_normals.envs.configs",  # --env.type=xarm_insertion / franka_kitchen (+ gym registration)
    "lerobot_normals.augment.processor",  # green-screen ProcessorStep
    "lerobot_normals.robots.xarm",  # --robot.type=xarm
    "lerobot_normals.teleoperators",  # --teleop.type=vr / xarm_keyboard / xarm_expert
]


def __getattr__(name: str) -> object:
    """Lazy top-level exports, so ``import lerobot_normals`` stays light (no torch/lerobot import)."""
    if name == "NormalEstimationTransform":
        from lerobot_normals.transforms import NormalEstimationTransform

        return NormalEstimationTransform
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
