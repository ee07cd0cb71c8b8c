"""The one interface the :class:`~lerobot_normals.robots.xarm.XArm` robot talks to.

Backends are small classes (real arm through the SDK, MuJoCo simulator) so that the robot class holds
the LeRobot-facing logic (features, key validation, clipping) once, with no backend-specific branches.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class EEState:
    """Measured end-effector state in the robot base frame."""

    position: np.ndarray  # (3,) metres
    rotation: np.ndarray  # (3, 3)
    gripper: float  # 0 open .. 1 closed


class XArmBackend(Protocol):
    # Resolved per-step limits and workspace box (base frame, metres); None box = no host-side fence.
    max_translation: float
    max_rotation: float
    workspace: tuple[np.ndarray, np.ndarray] | None

    @property
    def is_connected(self) -> bool: ...

    def connect(self) -> None: ...

    def read_state(self) -> EEState: ...

    def read_images(self) -> dict[str, np.ndarray]:
        """Images the backend produces itself (the simulator's wrist render); {} for the real arm."""
        ...

    def reference_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The pose the next EE-frame delta is composed onto (position, rotation)."""
        ...

    def send_ee_delta(
        self, dp: np.ndarray, dR: np.ndarray, gripper: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """Execute one control step; returns the (dp, dR, gripper) actually applied."""
        ...

    def disconnect(self) -> None:
        """Stop the arm and release it; must succeed after any earlier exception."""
        ...

    def recover(self) -> None:
        """Clear errors and make the arm ready to move again."""
        ...
