"""lerobot-normals: surface normals as a perception input for LeRobot.

Convention (fixed for the whole project): normals are unit vectors in the OpenCV camera frame
(x right, y down, z forward) and face the camera (n . ray < 0). Invalid pixels are (0, 0, 0).
"""

from __future__ import annotations

__version__ = "0.1.0"


def register_all() -> None:
    """Import every module that registers something with LeRobot (configs, steps, envs, robots).

    Kept lazy so ``import lerobot_normals.normals`` stays light (no lerobot import).
    """
    import importlib

    for module in _REGISTERING_MODULES:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as err:
            # Only tolerate modules that are not written yet in this checkout; a missing
            # third-party dependency inside an existing module must surface.
            if err.name is None or not module.startswith(err.name):
                raise


# Every module whose import registers a LeRobot config, processor step or gym env.
_REGISTERING_MODULES: list[str] = [
    "lerobot_normals.processor",  # live normal-estimation ProcessorStep
    "lerobot_normals.policies.visuo_normal.configuration_visuo_normal",  # --policy.type=visuo_normal
    "lerobot_normals.policies.visuo_normal.processor_visuo_normal",
    "lerobot_normals.envs.configs",  # --env.type=xarm_insertion (+ gym registration)
    "lerobot_normals.augment.processor",  # green-screen ProcessorStep
    "lerobot_normals.robots.xarm",  # --robot.type=xarm
    "lerobot_normals.teleoperators",  # --teleop.type=vr / xarm_keyboard / xarm_expert
]
