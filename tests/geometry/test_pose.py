"""lerobot_normals.geometry.pose: the xArm roll/pitch/yaw convention, axis-angle and quaternion
conversions (exact against a 50-digit reference at every angle), state wrapping, tool-frame deltas,
and a light import (numpy only).

Moved here from tests/envs/test_xarm_kinematics.py with the module (robots/xarm/transforms.py); the
exact checks are unchanged, the reference-accuracy, error and import checks are new.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import mpmath as mp
import numpy as np
import pytest

from lerobot_normals.geometry.pose import (
    STATE_CONVENTION,
    STATE_RPY_CENTER,
    clip_norm,
    compose_ee_delta,
    interpolate_pose,
    matrix_to_quat_xyzw,
    matrix_to_rotvec,
    matrix_to_rotvec_unchecked,
    matrix_to_rpy,
    quat_xyzw_to_matrix,
    relative_ee_delta,
    rotvec_to_matrix,
    rotvec_to_matrix_unchecked,
    rpy_to_matrix,
    state_rpy,
    wrap_angles,
)


def test_rpy_roundtrip() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        rpy = rng.uniform([-3, -1.4, -3], [3, 1.4, 3])
        np.testing.assert_allclose(matrix_to_rpy(rpy_to_matrix(rpy)), rpy, atol=1e-9)


def test_rotvec_to_matrix_inverts_matrix_to_rotvec() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        rot = rpy_to_matrix(rng.uniform(-3.0, 3.0, 3))
        np.testing.assert_allclose(rotvec_to_matrix(matrix_to_rotvec(rot)), rot, atol=1e-9)
    np.testing.assert_allclose(
        rotvec_to_matrix(np.array([0.0, 0.0, np.pi / 2])) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12
    )
    np.testing.assert_array_equal(rotvec_to_matrix(np.zeros(3)), np.eye(3))


@pytest.mark.parametrize("angle", [1e-9, 1e-5, 0.7, math.pi - 1e-5, math.pi - 1e-8])
def test_matrix_to_rotvec_near_zero_and_pi(angle: float) -> None:
    """The axis keeps its sign just below 180 degrees, where the antisymmetric part nearly vanishes."""
    axis = np.array([0.36, -0.48, 0.8])
    rotvec = angle * axis
    got = matrix_to_rotvec(rotvec_to_matrix(rotvec))
    np.testing.assert_allclose(got, rotvec, atol=1e-7)


def test_wrap_angles_moves_into_center_plus_minus_pi() -> None:
    a = np.array([-math.pi, -3.0, 0.0, 3.0, math.pi, 7.0])
    out = wrap_angles(a, math.pi)
    assert np.all(out >= 0.0) and np.all(out < 2 * math.pi)
    np.testing.assert_allclose(np.cos(out), np.cos(a), atol=1e-12)  # same angles, other branch
    np.testing.assert_allclose(np.sin(out), np.sin(a), atol=1e-12)
    np.testing.assert_allclose(wrap_angles([0.1, -0.1], 0.0), [0.1, -0.1])
    np.testing.assert_allclose(
        wrap_angles([math.pi + 0.1, math.pi - 0.1], 0.0), [-math.pi + 0.1, math.pi - 0.1]
    )


@pytest.mark.parametrize("tilt", [-1e-4, 1e-4, -0.2, 0.2])
def test_state_rpy_is_continuous_through_the_tool_pointing_down(tilt: float) -> None:
    """matrix_to_rpy flips between roll +pi and -pi around the downward pose; state_rpy does not."""
    R = rpy_to_matrix([math.pi + tilt, 0.05, -0.3])
    assert abs(matrix_to_rpy(R)[0]) == pytest.approx(math.pi - abs(tilt), abs=1e-9)  # sign flips with tilt
    rpy = state_rpy(R)
    np.testing.assert_allclose(rpy, [math.pi + tilt, 0.05, -0.3], atol=1e-9)
    np.testing.assert_allclose(rpy_to_matrix(rpy), R, atol=1e-12)  # the same rotation


def test_state_rpy_round_trips_any_rotation_for_any_center() -> None:
    rng = np.random.default_rng(4)
    for _ in range(200):
        R = rpy_to_matrix(rng.uniform([-3.1, -1.5, -3.1], [3.1, 1.5, 3.1]))
        center = rng.uniform(-4.0, 4.0, 3)
        rpy = state_rpy(R, center)
        np.testing.assert_allclose(rpy_to_matrix(rpy), R, atol=1e-9)
        assert np.all(rpy >= center - math.pi - 1e-12) and np.all(rpy < center + math.pi + 1e-12)


def test_rpy_is_rz_ry_rx_the_xarm_order() -> None:
    r, p, y = 0.3, -0.4, 1.1
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(rpy_to_matrix([r, p, y]), rz @ ry @ rx, atol=1e-15)


def test_gimbal_lock_sets_roll_to_zero_and_keeps_the_rotation() -> None:
    R = rpy_to_matrix([0.4, math.pi / 2, -0.2])
    rpy = matrix_to_rpy(R)
    assert rpy[0] == 0.0 and rpy[1] == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(rpy_to_matrix(rpy), R, atol=1e-12)


def test_state_convention_is_unchanged() -> None:
    """The study stores this string with its data and refuses to mix encodings: it must not drift."""
    assert STATE_CONVENTION == "tcp xyz (m), rpy wrapped into (pi, 0, 0) +- pi (rad), gripper 0..1"
    assert (math.pi, 0.0, 0.0) == STATE_RPY_CENTER


# ---------------------------------------------------------------- against a 50-digit reference

RANGES = {  # angle (rad) as a function of u in [0, 1)
    "0": lambda u: mp.mpf(0),
    "1e-16..1e-8": lambda u: mp.mpf(10.0 ** (-16 + 8 * u)),
    "1e-8..1e-4": lambda u: mp.mpf(10.0 ** (-8 + 4 * u)),
    "1e-4..0.1": lambda u: mp.mpf(10.0 ** (-4 + 3 * u)),
    "0.1..pi-1e-4": lambda u: mp.mpf(0.1 + (math.pi - 1e-4 - 0.1) * u),
    "pi-1e-4..pi": lambda u: mp.pi - mp.mpf(10.0 ** (-16 + 12 * u)),
    "pi": lambda u: mp.pi,
}


def exact_rotation(axis: np.ndarray, angle: mp.mpf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R, quaternion xyzw, rotation vector) of ``angle`` about ``axis``, at 50 digits, rounded once."""
    with mp.workdps(50):
        k = [mp.mpf(float(a)) for a in axis]
        n = mp.sqrt(sum(a * a for a in k))
        x, y, z = (a / n for a in k)
        c, s = mp.cos(angle), mp.sin(angle)
        C = 1 - c
        R = [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
        h = mp.sin(angle / 2)
        q = [x * h, y * h, z * h, mp.cos(angle / 2)]
        rv = [x * angle, y * angle, z * angle]
        return (
            np.array([[float(v) for v in row] for row in R]),
            np.array([float(v) for v in q]),
            np.array([float(v) for v in rv]),
        )


@pytest.mark.parametrize("angles", list(RANGES))
def test_conversions_are_exact_at_every_angle(angles: str) -> None:
    """Within a few units in the last place at every angle, 0 and pi included.

    The formula this module replaced was 1.5e-8 off just below pi (matrix -> rotation vector) and
    LeRobot's Rotation 1.9e-9 relative for small angles (benchmarks/bench_pose_accuracy.py).
    """
    rng = np.random.default_rng(sorted(RANGES).index(angles))
    with mp.workdps(50):
        for _ in range(150):
            angle = RANGES[angles](rng.uniform())
            R, q, rv = exact_rotation(rng.normal(size=3), angle)
            got = matrix_to_rotvec(R)
            err = np.linalg.norm(got - rv)
            if float(angle) > math.pi - 1e-6:  # at pi, k and -k are the same rotation
                err = min(err, np.linalg.norm(got + rv))
            assert err <= 2e-15 and err <= max(4e-15 * float(angle), 1e-300), (float(angle), err)
            assert np.abs(rotvec_to_matrix(rv) - R).max() <= 2e-15
            got_q = matrix_to_quat_xyzw(R)
            assert got_q[3] >= 0.0
            assert min(np.abs(got_q - q).max(), np.abs(got_q + q).max()) <= 5e-16
            if float(angle) < 1e-4:  # the vector part, relative: tiny angles keep their digits
                assert np.abs(got_q[:3] - q[:3]).max() <= 1e-15 * np.abs(q[:3]).max() + 1e-300
            assert np.abs(quat_xyzw_to_matrix(q) - R).max() <= 2e-15


@pytest.mark.parametrize("angles", list(RANGES))
def test_unchecked_conversions_are_bit_identical_to_the_checked_ones(angles: str) -> None:
    """The hot-loop variants (the sim's controller) give the same bits as the checked functions."""
    rng = np.random.default_rng(100 + sorted(RANGES).index(angles))
    for _ in range(300):
        angle = float(RANGES[angles](rng.uniform()))
        axis = rng.normal(size=3)
        rv = axis / np.linalg.norm(axis) * angle
        R = rotvec_to_matrix(rv)
        noisy = R + rng.normal(scale=1e-9, size=(3, 3))  # not quite orthonormal, as IK errors are
        assert np.array_equal(rotvec_to_matrix_unchecked(rv), R)
        for m in (R, noisy, R.T @ noisy):
            assert np.array_equal(matrix_to_rotvec_unchecked(m), matrix_to_rotvec(m))


def test_quaternion_round_trip_and_w_non_negative() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        got = matrix_to_quat_xyzw(quat_xyzw_to_matrix(q))
        np.testing.assert_allclose(got, q if q[3] >= 0 else -q, atol=1e-15)
    np.testing.assert_array_equal(matrix_to_quat_xyzw(np.eye(3)), [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(quat_xyzw_to_matrix([0.0, 0.0, 0.0, 2.0]), np.eye(3))  # normalised first


def test_bad_input_names_the_argument_and_the_fix() -> None:
    with pytest.raises(
        ValueError, match=r"quat_xyzw_to_matrix: quaternion q=\[0.0, 0.0, 0.0, 0.0\] has zero norm"
    ):
        quat_xyzw_to_matrix([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"matrix_to_rotvec: R must be a rotation matrix of shape \(3, 3\)"):
        matrix_to_rotvec(np.eye(4))
    with pytest.raises(
        ValueError, match=r"rotvec_to_matrix: rv must be an axis-angle vector .* got shape \(1, 3\)"
    ):
        rotvec_to_matrix(np.zeros((1, 3)))


def test_non_finite_input_gives_nan_not_an_exception() -> None:
    """As before the module used Rotation (which raises): callers reject NaN with their own messages."""
    bad = np.full((3, 3), np.nan)
    assert np.isnan(matrix_to_rotvec(bad)).all() and matrix_to_rotvec(bad).shape == (3,)
    assert np.isnan(matrix_to_quat_xyzw(bad)).all() and matrix_to_quat_xyzw(bad).shape == (4,)
    assert np.isnan(rotvec_to_matrix([np.inf, 0.0, 0.0])).all()
    assert np.isnan(quat_xyzw_to_matrix([np.nan, 0.0, 0.0, 1.0])).all()


# ---------------------------------------------------------------- tool-frame deltas, interpolation


def test_relative_ee_delta_inverts_compose_ee_delta() -> None:
    rng = np.random.default_rng(7)
    p0, R0 = rng.normal(size=3), rpy_to_matrix(rng.uniform(-3, 3, 3))
    dp, dR = rng.normal(size=3) * 0.01, rpy_to_matrix(rng.uniform(-0.1, 0.1, 3))
    p1, R1 = compose_ee_delta(p0, R0, dp, dR)
    np.testing.assert_allclose(p1, p0 + R0 @ dp, atol=1e-15)  # the delta is in the tool frame
    got_dp, got_dR = relative_ee_delta(p0, R0, p1, R1)
    np.testing.assert_allclose(got_dp, dp, atol=1e-15)
    np.testing.assert_allclose(got_dR, dR, atol=1e-15)


def test_interpolate_pose_is_linear_and_geodesic() -> None:
    p0, R0 = np.zeros(3), rpy_to_matrix([math.pi, 0.0, 0.2])
    p1, R1 = np.array([0.1, -0.2, 0.3]), R0 @ rotvec_to_matrix([0.0, 0.0, 2.8])
    for alpha in (0.0, 0.25, 1.0):
        p, R = interpolate_pose(p0, R0, p1, R1, alpha)
        np.testing.assert_allclose(p, alpha * p1, atol=1e-15)
        np.testing.assert_allclose(R, R0 @ rotvec_to_matrix([0.0, 0.0, 2.8 * alpha]), atol=1e-14)
    np.testing.assert_allclose(interpolate_pose(p0, R0, p1, R1, 1.7)[0], p1)  # alpha clipped to [0, 1]


def test_clip_norm_keeps_the_direction() -> None:
    np.testing.assert_allclose(clip_norm(np.array([3.0, 4.0]), 1.0), [0.6, 0.8])
    np.testing.assert_array_equal(clip_norm(np.array([0.3, 0.4]), 1.0), [0.3, 0.4])


def test_import_loads_numpy_only() -> None:
    """No torch, lerobot, cv2 or MuJoCo at import: the simulator and the robot both import this module."""
    code = (
        "import sys, lerobot_normals.geometry.pose\n"
        "heavy = {'torch', 'lerobot', 'cv2', 'mujoco', 'lerobot_normals.robots', 'lerobot_normals.envs'}\n"
        "print(sorted(m for m in sys.modules if m in heavy or m.split('.')[0] in heavy))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=os.environ, check=True
    )
    assert out.stdout.strip() == "[]", out.stdout
