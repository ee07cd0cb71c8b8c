"""xArm 7 kinematic data (UFACTORY's published link offsets) and the elementary rotations the suite uses.

Roll/pitch/yaw and axis-angle conversions live in :mod:`lerobot_normals.geometry.pose`, one
implementation for the sim and the real robot.

The joint origins below are the xArm 7 link offsets as UFACTORY publishes them (the xarm_ros URDF joint
origins: translation in the parent link frame, then a rotation about the parent x axis). They are the
same numbers as the modified-DH table in UFACTORY's kinematics note (d1=267, d3=293, a4=52.5,
a5=77.5, d5=342.5, a7=76, d7=97 mm); the tests check one against the other. The tool centre point
(TCP) of the xArm Gripper is 172 mm along the flange z axis, with the flange's orientation, which is
what the real controller reports after ``set_tcp_offset([0, 0, 172, 0, 0, 0])``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "JOINT_ORIGINS",
    "JOINT_LIMITS",
    "JOINT_TORQUE_LIMITS",
    "HOME_QPOS",
    "TCP_OFFSET",
    "rot_x",
    "rot_y",
    "rot_z",
    "quat_from_matrix",
    "matrix_from_quat",
    "pose_matrix",
]

#: (translation in the parent frame [m], rotation about the parent x axis [rad]) for joint1..joint7.
JOINT_ORIGINS: tuple[tuple[tuple[float, float, float], float], ...] = (
    ((0.0, 0.0, 0.267), 0.0),
    ((0.0, 0.0, 0.0), -math.pi / 2),
    ((0.0, -0.293, 0.0), math.pi / 2),
    ((0.0525, 0.0, 0.0), math.pi / 2),
    ((0.0775, -0.3425, 0.0), math.pi / 2),
    ((0.0, 0.0, 0.0), math.pi / 2),
    ((0.076, 0.097, 0.0), -math.pi / 2),
)

#: Joint position limits [rad] of the xArm 7 (joints 1, 3, 5, 7 are +-2 pi).
JOINT_LIMITS: tuple[tuple[float, float], ...] = (
    (-2 * math.pi, 2 * math.pi),
    (-2.059, 2.0944),
    (-2 * math.pi, 2 * math.pi),
    (-0.19198, 3.927),
    (-2 * math.pi, 2 * math.pi),
    (-1.69297, math.pi),
    (-2 * math.pi, 2 * math.pi),
)

#: Peak joint torques [N m] used as actuator force limits (size classes of the xArm 7 joints).
JOINT_TORQUE_LIMITS: tuple[float, ...] = (50.0, 50.0, 32.0, 32.0, 32.0, 20.0, 20.0)

#: A comfortable tool-down configuration, TCP about (0.40, 0, 0.23) m; used to seed the IK.
HOME_QPOS: tuple[float, ...] = (0.0, -0.247, 0.0, 0.909, 0.0, 1.15644, 0.0)

#: TCP of the xArm Gripper in the flange (link7) frame [m].
TCP_OFFSET: tuple[float, float, float] = (0.0, 0.0, 0.172)


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_from_matrix(rot: np.ndarray) -> np.ndarray:
    """(w, x, y, z) unit quaternion, MuJoCo's order."""
    import mujoco

    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot, dtype=np.float64).reshape(9))
    return q


def matrix_from_quat(quat: np.ndarray) -> np.ndarray:
    import mujoco

    m = np.empty(9)
    mujoco.mju_quat2Mat(m, np.asarray(quat, dtype=np.float64))
    return m.reshape(3, 3)


def pose_matrix(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = pos
    return out
