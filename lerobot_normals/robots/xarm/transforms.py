"""Pose math for the xArm robot and its teleoperators (numpy only, no scipy in the venv).

Conventions
- A pose is ``(p, R)``: position in metres (3,) and rotation matrix (3, 3), base frame.
- Roll/pitch/yaw follow the xArm controller: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
- Observed orientations (``ee_roll/pitch/yaw.pos``) are wrapped into ``center ± pi`` with
  ``center = STATE_RPY_CENTER`` (roll pi: the tool pointing down), see :func:`state_rpy`.
- An end-effector-frame (tool-frame) delta ``(dp, dR)`` is applied by right-multiplication:
  ``p' = p + R @ dp``, ``R' = R @ dR``. Its rotation part travels as roll/pitch/yaw of ``dR``
  (the action keys ``delta_roll/pitch/yaw.pos``), the same convention as the simulator.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def rpy_to_matrix(rpy) -> np.ndarray:
    """Roll/pitch/yaw (rad) -> rotation matrix, ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> roll/pitch/yaw (rad); at gimbal lock (|pitch| = 90 deg) roll is set to 0."""
    R = np.asarray(R, dtype=float)
    sp = -R[2, 0]
    pitch = np.arcsin(np.clip(sp, -1.0, 1.0))
    if abs(sp) < 1.0 - 1e-9:
        roll = np.arctan2(R[2, 1], R[2, 2])
        yaw = np.arctan2(R[1, 0], R[0, 0])
    else:
        roll = 0.0
        yaw = np.arctan2(-R[0, 1], R[1, 1])
    return np.array([roll, pitch, yaw])


#: Orientation around which observed roll/pitch/yaw are continuous: the tool pointing straight down
#: (z axis along -z of the base), the working pose of table-top insertion. There ``matrix_to_rpy``
#: gives roll = +-pi, flipping sign with every tiny tilt, which would make the roll state a random
#: +-pi (a 2 pi jump, several standard deviations after normalisation) in every recorded dataset.
STATE_RPY_CENTER: tuple[float, float, float] = (np.pi, 0.0, 0.0)


#: How observed states encode the pose (the sim's and the robot's at the default center); the study
#: records it so data made with an older encoding is never mixed with new (before it, roll was the raw
#: [-pi, pi) angle, a random +-pi near the working pose).
STATE_CONVENTION = "tcp xyz (m), rpy wrapped into (pi, 0, 0) +- pi (rad), gripper 0..1"


def wrap_angles(angles, center) -> np.ndarray:
    """Angles (rad) moved by multiples of 2 pi into ``[center - pi, center + pi)``, element-wise."""
    angles = np.asarray(angles, dtype=float)
    center = np.broadcast_to(np.asarray(center, dtype=float), angles.shape)
    return center + np.mod(angles - center + np.pi, 2.0 * np.pi) - np.pi


def state_rpy(R: np.ndarray, center=STATE_RPY_CENTER) -> np.ndarray:
    """Roll/pitch/yaw of ``R`` for observations: continuous for orientations within pi of ``center``.

    Same rotation as :func:`matrix_to_rpy` (``rpy_to_matrix`` of either gives ``R``); only the branch
    of each angle differs. Pitch stays in [-pi/2, pi/2] whatever the center's pitch.
    """
    return wrap_angles(matrix_to_rpy(R), center)


def rotvec_to_matrix(rv) -> np.ndarray:
    """Axis-angle vector -> rotation matrix (Rodrigues)."""
    rv = np.asarray(rv, dtype=float)
    theta = float(np.linalg.norm(rv))
    if theta < _EPS:
        return np.eye(3)
    k = rv / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * (K @ K)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> axis-angle vector (angle in [0, pi]), robust near 0 and near pi."""
    R = np.asarray(R, dtype=float)
    cos = float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    theta = float(np.arccos(cos))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-7:
        return 0.5 * w  # first order: R ~ I + [w/2]x
    if np.pi - theta < 1e-4:
        # Near 180 deg the antisymmetric part vanishes: the axis comes from the symmetric part,
        # (R + R^T)/2 = cos(theta) I + (1 - cos(theta)) k k^T, its sign from what is left of w.
        kk = ((R + R.T) / 2.0 - cos * np.eye(3)) / (1.0 - cos)
        i = int(np.argmax(np.diag(kk)))
        axis = kk[:, i] / np.sqrt(max(kk[i, i], _EPS))
        if w @ axis < 0:
            axis = -axis
        return theta * axis / np.linalg.norm(axis)
    return w / (2.0 * np.sin(theta)) * theta


def quat_xyzw_to_matrix(q) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> rotation matrix; the quaternion is normalised first."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q)
    if n < _EPS:
        raise ValueError(f"quaternion {q.tolist()} has zero norm")
    x, y, z, w = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (x, y, z, w) with w >= 0."""
    rv = matrix_to_rotvec(R)
    theta = np.linalg.norm(rv)
    if theta < _EPS:
        return np.array([0.0, 0.0, 0.0, 1.0])
    xyz = rv / theta * np.sin(theta / 2)
    return np.array([*xyz, np.cos(theta / 2)])


def compose_ee_delta(p: np.ndarray, R: np.ndarray, dp: np.ndarray, dR: np.ndarray):
    """Apply a tool-frame delta to a base-frame pose: ``(p + R dp, R dR)``."""
    return np.asarray(p) + np.asarray(R) @ np.asarray(dp), np.asarray(R) @ np.asarray(dR)


def relative_ee_delta(p0, R0, p1, R1):
    """Tool-frame delta that takes pose 0 to pose 1 (inverse of :func:`compose_ee_delta`)."""
    R0 = np.asarray(R0)
    return R0.T @ (np.asarray(p1) - np.asarray(p0)), R0.T @ np.asarray(R1)


def interpolate_pose(p0, R0, p1, R1, alpha: float):
    """Linear position, geodesic (slerp) rotation between two poses; alpha in [0, 1]."""
    alpha = float(np.clip(alpha, 0.0, 1.0))
    p = (1 - alpha) * np.asarray(p0) + alpha * np.asarray(p1)
    R = np.asarray(R0) @ rotvec_to_matrix(alpha * matrix_to_rotvec(np.asarray(R0).T @ np.asarray(R1)))
    return p, R


def clip_norm(v: np.ndarray, max_norm: float) -> np.ndarray:
    """Scale ``v`` down to ``max_norm`` if it is longer (keeps the direction)."""
    n = float(np.linalg.norm(v))
    if n > max_norm > 0:
        return np.asarray(v) * (max_norm / n)
    return np.asarray(v)
