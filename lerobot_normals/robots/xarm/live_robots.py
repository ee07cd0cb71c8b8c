"""The live xArm robot instances of this process (connected ones, keyed by robot id).

Not a registry of classes like :mod:`lerobot_normals.registry` (hence the name): it holds objects
with open connections, and only between ``connect`` and ``disconnect``.

Why: LeRobot's record/teleoperate loops never hand the robot to the teleoperator (``send_feedback``
is not called for third-party robots), yet the scripted expert needs the robot's simulator and the VR
teleoperator needs the current tool orientation to express motions in the tool frame. A robot
registers itself on connect and leaves on disconnect; teleoperators look it up lazily.
"""

from __future__ import annotations

import threading
from typing import Any

_lock = threading.Lock()
_robots: dict[str | None, Any] = {}


def register(robot: Any) -> None:
    with _lock:
        _robots[robot.id] = robot


def unregister(robot: Any) -> None:
    with _lock:
        if _robots.get(robot.id) is robot:
            del _robots[robot.id]


def lookup(robot_id: str | None = None) -> Any | None:
    """The connected robot with this id; with ``robot_id=None``, the only one connected (else None)."""
    with _lock:
        if robot_id is not None:
            return _robots.get(robot_id)
        if len(_robots) == 1:
            return next(iter(_robots.values()))
        return None


def connected_ids() -> list[str | None]:
    with _lock:
        return list(_robots)
