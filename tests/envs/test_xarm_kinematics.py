"""The simulated arm matches UFACTORY's published xArm 7 kinematics, and the IK reaches targets.

The pose maths the sim uses (roll/pitch/yaw, axis-angle, state wrapping) is tested beside it, in
tests/geometry/test_pose.py.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from lerobot_normals.envs.xarm_insertion.controller import DLSInverseKinematics
from lerobot_normals.envs.xarm_insertion.kinematics import JOINT_LIMITS
from lerobot_normals.envs.xarm_insertion.scene import build_scene_xml
from lerobot_normals.envs.xarm_insertion.tasks import get_task
from lerobot_normals.geometry.pose import matrix_to_rotvec, rpy_to_matrix

# UFACTORY xArm 7 modified-DH table (Craig convention): (a_{i-1} [m], alpha_{i-1} [rad], d_i [m]).
_DH = [
    (0.0, 0.0, 0.267),
    (0.0, -math.pi / 2, 0.0),
    (0.0, math.pi / 2, 0.293),
    (0.0525, math.pi / 2, 0.0),
    (0.0775, math.pi / 2, 0.3425),
    (0.0, math.pi / 2, 0.0),
    (0.076, -math.pi / 2, 0.097),
]


def _dh_flange(q: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    for (a, alpha, d), th in zip(_DH, q, strict=True):
        ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(th), math.sin(th)
        out = out @ np.array(
            [
                [ct, -st, 0, a],
                [st * ca, ct * ca, -sa, -sa * d],
                [st * sa, ct * sa, ca, ca * d],
                [0, 0, 0, 1.0],
            ]
        )
    return out


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(build_scene_xml(get_task("plug_in_socket")))


@pytest.mark.parametrize(
    "q",
    [
        np.zeros(7),
        np.array([0.0, -0.247, 0.0, 0.909, 0.0, 1.15644, 0.0]),
        np.array([0.4, 0.3, -0.5, 1.2, 0.7, 0.9, -1.1]),
        np.array([-1.0, 1.0, 1.5, 2.5, -2.0, -1.2, 2.8]),
    ],
)
def test_forward_kinematics_matches_published_dh(model: mujoco.MjModel, q: np.ndarray) -> None:
    data = mujoco.MjData(model)
    for i in range(7):
        data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"joint{i + 1}")]] = (
            q[i]
        )
    mujoco.mj_kinematics(model, data)
    flange = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "link7")
    ref = _dh_flange(q)
    np.testing.assert_allclose(data.xpos[flange], ref[:3, 3], atol=1e-9)
    np.testing.assert_allclose(data.xmat[flange].reshape(3, 3), ref[:3, :3], atol=1e-9)
    # TCP: 172 mm along the flange z axis
    tcp = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
    np.testing.assert_allclose(data.site_xpos[tcp], ref[:3, 3] + 0.172 * ref[:3, 2], atol=1e-9)


def test_published_reference_poses(model: mujoco.MjModel) -> None:
    """Zero pose flange at (206, 0, 120.5) mm pointing down; the usual home has the TCP at (399.8, 0, 227.8) mm."""
    np.testing.assert_allclose(_dh_flange(np.zeros(7))[:3, 3], [0.206, 0.0, 0.1205], atol=1e-9)
    home = _dh_flange(np.array([0.0, -0.247, 0.0, 0.909, 0.0, 1.15644, 0.0]))
    np.testing.assert_allclose(home[:3, 3] + 0.172 * home[:3, 2], [0.3998, 0.0, 0.2278], atol=2e-4)
    # joint limits in the model are the xArm 7's
    for i, (lo, hi) in enumerate(JOINT_LIMITS):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"joint{i + 1}")
        np.testing.assert_allclose(model.jnt_range[j], [lo, hi])
    assert model.jnt_range[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "joint4")][0] == pytest.approx(
        -0.19198
    )


def test_ik_reaches_targets(model: mujoco.MjModel) -> None:
    ik = DLSInverseKinematics(model)
    q0 = np.array([0.0, -0.247, 0.0, 0.909, 0.0, 1.15644, 0.0])
    rng = np.random.default_rng(1)
    for _ in range(5):
        pos = np.array([0.45, 0.0, 0.2]) + rng.uniform(-0.1, 0.1, size=3)
        rot = rpy_to_matrix(
            [math.pi + rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.8, 0.8)]
        )
        q, err = ik.solve(q0, pos, rot, iters=400)
        p, r = ik.forward(q)
        assert err < 1e-4 and np.linalg.norm(p - pos) < 1e-4
        assert np.linalg.norm(matrix_to_rotvec(rot @ r.T)) < 1e-3
        assert np.all(q >= ik.lower - 1e-9) and np.all(q <= ik.upper + 1e-9)
