"""Franka Kitchen (gymnasium-robotics' ``FrankaKitchen-v1``) with the camera, score and observations
DynaMo and the paper evaluated with: ``--env.type=franka_kitchen``.

Kept import-light: the names below need neither MuJoCo nor gymnasium-robotics.
"""

from __future__ import annotations

#: the 7 tasks of ``KitchenAllV0``, allowed in any order (gymnasium-robotics' task names)
TASK_NAMES: tuple[str, ...] = (
    "microwave",
    "kettle",
    "bottom burner",
    "top burner",
    "light switch",
    "slide cabinet",
    "hinge cabinet",
)
#: ``observation.state``: the robot's joint positions (qpos[0:9]) as the env observes them: the 7 arm
#: angles in rad, then the two finger slides in m
STATE_NAMES: tuple[str, ...] = tuple(f"panda0_joint{i}" for i in range(1, 8)) + (
    "r_gripper_finger_joint",
    "l_gripper_finger_joint",
)
#: ``action``: joint velocity commands in [-1, 1] for the same 9 joints (the original action space)
ACTION_NAMES: tuple[str, ...] = tuple(f"{name}.vel" for name in STATE_NAMES)
CAMERA_NAME = "front"
#: the env's task string (``FrankaKitchenEnv.task_description``), also that of generated datasets
TASK_DESCRIPTION = f"complete as many of: {', '.join(TASK_NAMES)} (any order)"
#: DynaMo's and the paper's score: a rollout is a success with this many tasks done
SUCCESS_TASKS = 4
#: DynaMo's rollout length (and gymnasium-robotics' default ``max_episode_steps``)
DEFAULT_EPISODE_STEPS = 280

__all__ = [
    "TASK_NAMES",
    "STATE_NAMES",
    "ACTION_NAMES",
    "CAMERA_NAME",
    "TASK_DESCRIPTION",
    "SUCCESS_TASKS",
    "DEFAULT_EPISODE_STEPS",
]
