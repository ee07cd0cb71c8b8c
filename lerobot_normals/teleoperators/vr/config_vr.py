"""``--teleop.type=vr``: VR controller / tracker teleoperation of the xArm over UDP or ZMQ."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from lerobot.teleoperators.config import TeleoperatorConfig

_AXES = {"x": 0, "y": 1, "z": 2}


def axis_map_matrix(axis_map: tuple[str, str, str] | list[str]) -> np.ndarray:
    """("-z", "-x", "y") -> the 3x3 matrix A with robot_vector = A @ vr_vector.

    Entry i names the VR axis (with sign) that becomes robot-base axis i.
    """
    if len(axis_map) != 3:
        raise ValueError(f"teleop.axis_map={axis_map!r} must have 3 entries such as ('-z', '-x', 'y')")
    A = np.zeros((3, 3))
    for i, spec in enumerate(axis_map):
        s = str(spec).strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        name = s.lstrip("+-")
        if name not in _AXES:
            raise ValueError(f"teleop.axis_map entry {spec!r} must be one of x, y, z with an optional sign")
        A[i, _AXES[name]] = sign
    if not np.allclose(np.abs(A).sum(axis=0), 1.0):
        raise ValueError(f"teleop.axis_map={tuple(axis_map)} must use each of x, y, z exactly once")
    if np.linalg.det(A) < 0:
        raise ValueError(
            f"teleop.axis_map={tuple(axis_map)} is a mirror (determinant -1); flip the sign of one entry "
            "so that it is a rotation"
        )
    return A


@TeleoperatorConfig.register_subclass("vr")
@dataclass
class VRTeleopConfig(TeleoperatorConfig):
    # "udp" (no dependency; the teleop binds host:port) or "zmq" (SUB connecting to zmq_address; pyzmq).
    transport: str = "udp"
    host: str = "0.0.0.0"
    port: int = 5555
    zmq_address: str = "tcp://127.0.0.1:5556"
    zmq_topic: str = ""
    # The controller/tracker to follow (the packet's "device" field).
    device: str = "right"
    # Robot-base axis i = signed VR axis axis_map[i]. Default: SteamVR standing frame (x right, y up,
    # -z forward) with the operator facing the robot's +x: forward -> +x, left -> +y, up -> +z.
    axis_map: tuple[str, str, str] = ("-z", "-x", "y")
    translation_scale: float = 1.0
    rotation_scale: float = 1.0
    # Per-step limits of the emitted deltas (match the robot's; the robot clips again).
    max_translation: float = 0.02
    max_rotation: float = 0.1
    # Watchdog: no packet for this long -> zero motion and disengage (re-press the clutch to go on).
    # 0.15 s is 13 packets at the sender's 90 Hz (Wi-Fi jitter rides through it) and keeps the teleop's
    # zero motion within 200 ms of the stream's loss. A packet older than the newest is taken as a
    # restarted sender once max(1 s, 4 * timeout_s) has passed since the newest.
    timeout_s: float = 0.15
    # None: analog trigger -> gripper in [0, 1]; a number: gripper = 1 if trigger > threshold else 0.
    gripper_threshold: float | None = None
    # Which connected xarm robot provides the current tool pose (None: the only one in this process).
    robot_id: str | None = None
    # Without a robot in this process the teleop integrates its own estimate starting at this
    # tool orientation (tool pointing down), to express motions in the tool frame.
    assumed_tool_rpy: tuple[float, float, float] = (math.pi, 0.0, 0.0)

    def __post_init__(self):
        if self.transport not in ("udp", "zmq"):
            raise ValueError(f"teleop.transport={self.transport!r} must be 'udp' or 'zmq'")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"teleop.port={self.port} must be in 0..65535")
        axis_map_matrix(self.axis_map)
        for name in ("translation_scale", "rotation_scale", "max_translation", "max_rotation", "timeout_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"teleop.{name}={getattr(self, name)} must be > 0")
        if self.gripper_threshold is not None and not 0.0 <= self.gripper_threshold <= 1.0:
            raise ValueError(f"teleop.gripper_threshold={self.gripper_threshold} must be in [0, 1]")
