"""Pose maths shared by the simulator, the xArm robot, its teleoperators, the study and the scripts.

One implementation for all of them, below every consumer: ``envs/`` (the simulator) and ``robots/``
(which runs the simulator as a backend) both import it, neither imports the other for it. Importing
this module loads numpy only; :class:`lerobot.utils.rotation.Rotation` is imported on first use, because
``lerobot.utils``'s ``__init__`` imports torch (4.4 s cold on the development machine).

Conventions
- A pose is ``(p, R)``: position in metres (3,) and rotation matrix (3, 3), base frame.
- Roll/pitch/yaw follow the xArm controller: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
- Observed orientations (``ee_roll/pitch/yaw.pos``) are wrapped into ``center ± pi`` with
  ``center = STATE_RPY_CENTER`` (roll pi: the tool pointing down), see :func:`state_rpy`.
- An end-effector-frame (tool-frame) delta ``(dp, dR)`` is applied by right-multiplication:
  ``p' = p + R @ dp``, ``R' = R @ dR``. Its rotation part travels as roll/pitch/yaw of ``dR``
  (the action keys ``delta_roll/pitch/yaw.pos``), the same convention as the simulator.
- Quaternions are ``(x, y, z, w)``; axis-angle vectors have their angle in [0, pi].

Which formula where (``Rotation`` where it is exact, ours where it is not). Largest error against a
50-digit reference (mpmath) over 2,000 random axes per angle range (``benchmarks/bench_pose_accuracy.py``):
rotation vectors in radians (and relative to the angle), matrices and quaternions per entry. "before" is
the formula this module replaced (``robots/xarm/transforms.py``: the angle from arccos of the trace
everywhere), "here" is this module:

================  ==========================  =================  ==================  ========================
angle (rad)       matrix->rotvec              matrix->rotvec     rotvec->matrix      matrix->quaternion
                  before / Rotation / here    relative Rot/here  Rotation / here     before / Rotation / here
================  ==========================  =================  ==================  ========================
1e-12 .. 1e-8     2e-24 / 2e-24 / 2e-24       2e-16 / 2e-16      9.7e-9 (I) / 2e-24  8e-25 / 8e-25 / 8e-25
1e-8 .. 1e-4      3e-20 / 3.1e-14 / 3e-20     3.1e-10 / 1.7e-15  4e-20 / 4e-20       1e-20 / 1e-16 / 1e-16
1e-4 .. 0.1       3e-17 / 4.5e-13 / 3e-17     1.9e-9 / 4e-16     1e-16 / 1e-16       1e-17 / 1e-16 / 1e-16
0.1 .. pi - 1e-4  5.8e-11 / 1e-15 / 9e-16     1e-14 / 4e-16      8e-16 / 8e-16       2.9e-11 / 2e-16 / 2e-16
pi - 1e-4 .. pi   1.5e-8 / 1.1e-15 / 1.1e-15  4e-16 / 4e-16      8e-16 / 8e-16       7.5e-9 / 2e-16 / 2e-16
================  ==========================  =================  ==================  ========================

(1e-16 on a quaternion near the identity is one unit in the last place of w, about 1.)

- :func:`matrix_to_rotvec`: the old formula below pi/2, ``Rotation`` from pi/2 up. The old
  ``w / (2 sin theta) * theta`` loses precision towards pi (sin of an arccos-derived angle: 1.5e-8
  off just below pi); ``Rotation.as_rotvec`` divides by ``sqrt(1 - qw**2)`` with qw near 1 for small
  angles (1.9e-9 relative). The two cross near 2 rad and are both exact at pi/2.
- :func:`rotvec_to_matrix`: ``Rotation`` from 1e-8 rad; below, where ``Rotation`` returns the identity,
  the series ``I + K + K**2 / 2`` (the next term is under 2e-25).
- :func:`matrix_to_quat_xyzw`: ``Rotation`` (Shepperd's method; the old route through the rotation
  vector inherited its error near pi), sign fixed to ``w >= 0``. :func:`quat_xyzw_to_matrix`:
  ``Rotation`` (the same formula as before), with this module's zero-norm error.
- Roll/pitch/yaw: ours; ``Rotation`` has no Euler angles and the xArm order is fixed above.

Non-finite input gives an all-NaN result, as before this module used ``Rotation`` (which raises on it):
the simulator and the robot reject NaN actions themselves, with their own messages.

Hot loops (the sim's controller: 20 IK ticks and 14 interpolated targets per 1/6 s step) use
:func:`rotvec_to_matrix_unchecked` and :func:`matrix_to_rotvec_unchecked`: the same float64 operations
in the same order as the checked functions (``Rotation.from_rotvec(..).as_matrix()`` spelled out, without
its object and input checks), so bit-identical results for finite input of the right shape
(tests/geometry/test_pose.py compares them over random inputs in every angle range), at 0.53-0.58 of
the time for rotvec -> matrix (64-70 against 120 us on the shared 2-core VM, same process) and
0.8-0.9 for matrix -> rotvec near pi (its ``Rotation`` branch), less where its own branch runs.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "STATE_CONVENTION",
    "STATE_RPY_CENTER",
    "clip_norm",
    "compose_ee_delta",
    "interpolate_pose",
    "matrix_to_quat_xyzw",
    "matrix_to_rotvec",
    "matrix_to_rotvec_unchecked",
    "matrix_to_rpy",
    "quat_xyzw_to_matrix",
    "relative_ee_delta",
    "rotvec_to_matrix",
    "rotvec_to_matrix_unchecked",
    "rpy_to_matrix",
    "state_rpy",
    "wrap_angles",
]

_EPS = 1e-12
#: below this angle (rad) ``Rotation.from_rotvec`` returns the identity; the series is exact there
_ROTVEC_SERIES_BELOW = 1e-8


def _rotation():
    """``lerobot.utils.rotation.Rotation``, imported on first use (``lerobot.utils`` imports torch)."""
    from lerobot.utils.rotation import Rotation

    return Rotation


def _as_array(value, shape: tuple[int, ...], func: str, arg: str, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{func}: {arg} must be {what} of shape {shape}, got shape {arr.shape}")
    return arr


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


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
    """Axis-angle vector (3,) -> rotation matrix (see the module docstring for the formula used)."""
    rv = _as_array(rv, (3,), "rotvec_to_matrix", "rv", "an axis-angle vector (rad)")
    theta = float(np.linalg.norm(rv))
    if not np.isfinite(theta):
        return np.full((3, 3), np.nan)
    if theta < _ROTVEC_SERIES_BELOW:
        K = _skew(rv)
        return np.eye(3) + K + 0.5 * (K @ K)
    return _rotation().from_rotvec(rv).as_matrix()


def rotvec_to_matrix_unchecked(rv: np.ndarray) -> np.ndarray:
    """:func:`rotvec_to_matrix` of a finite float64 (3,) array, bit for bit, without the checks (hot loops).

    Above the series' range it is ``Rotation.from_rotvec(rv).as_matrix()`` with the object left out:
    quaternion from axis and half angle, normalised, then the matrix, each with the same numpy calls.
    """
    angle = np.linalg.norm(rv)
    if float(angle) < _ROTVEC_SERIES_BELOW:
        K = _skew(rv)
        return np.eye(3) + K + 0.5 * (K @ K)
    axis = rv / angle
    half_angle = angle / 2.0
    sin_half, cos_half = np.sin(half_angle), np.cos(half_angle)
    quat = np.array([axis[0] * sin_half, axis[1] * sin_half, axis[2] * sin_half, cos_half])
    qx, qy, qz, qw = (quat / np.linalg.norm(quat)).tolist()  # Python floats: the same IEEE products, cheaper
    return np.array(
        [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
        ],
        dtype=float,
    )


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> axis-angle vector (angle in [0, pi]), within 1.1e-15 rad at every angle."""
    R = _as_array(R, (3, 3), "matrix_to_rotvec", "R", "a rotation matrix")
    if not np.isfinite(R).all():
        return np.full(3, np.nan)
    return matrix_to_rotvec_unchecked(R)


def matrix_to_rotvec_unchecked(R: np.ndarray) -> np.ndarray:
    """:func:`matrix_to_rotvec` of a finite float64 (3, 3) array, bit for bit, without the checks (hot loops)."""
    c = (np.trace(R) - 1.0) / 2.0
    cos = -1.0 if c < -1.0 else 1.0 if c > 1.0 else float(c)  # np.clip's value, without its dispatch
    if cos <= 0.0:  # angle >= pi/2: Rotation (Shepperd's method) stays exact up to and at pi
        return _rotation().from_matrix(R).as_rotvec()
    theta = float(np.arccos(cos))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-7:
        return 0.5 * w  # first order: R ~ I + [w/2]x
    return w / (2.0 * np.sin(theta)) * theta  # theta / sin(theta) is insensitive to theta's error here


def quat_xyzw_to_matrix(q) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> rotation matrix; the quaternion is normalised first."""
    q = _as_array(q, (4,), "quat_xyzw_to_matrix", "q", "an (x, y, z, w) quaternion")
    n = float(np.linalg.norm(q))
    if not np.isfinite(n):
        return np.full((3, 3), np.nan)
    if n < _EPS:
        raise ValueError(
            f"quat_xyzw_to_matrix: quaternion q={q.tolist()} has zero norm; pass a unit (x, y, z, w) "
            "quaternion ((0, 0, 0, 1) is the identity)"
        )
    return _rotation().from_quat(q).as_matrix()


def matrix_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (x, y, z, w) with w >= 0."""
    R = _as_array(R, (3, 3), "matrix_to_quat_xyzw", "R", "a rotation matrix")
    if not np.isfinite(R).all():
        return np.full(4, np.nan)
    q = _rotation().from_matrix(R).as_quat()
    return -q if q[3] < 0 else q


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
