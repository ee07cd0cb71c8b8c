"""Differential inverse kinematics for the xArm 7: damped least squares on MuJoCo's site Jacobian.

Why this and not a mocap weld: the real xArm is driven by streaming Cartesian servo targets that its
controller turns into joint targets; here a DLS step (``dq = J^T (J J^T + lambda^2 I)^-1 e``, plus a
null-space pull towards a comfortable posture for the redundant 7th DoF) runs at 120 Hz on the
*commanded* joint vector and feeds the joint position servos. Joint limits and dynamics stay real.

:meth:`DLSInverseKinematics.step` runs 20 times per 1/6 s env step, so it is written for Python's
per-call cost: one Jacobian buffer, the constant matrices built once, the pose maths' unchecked
variants. Each floating-point operation is the one the straightforward version did, in the same order
on the same values (tests/envs/test_fast_step.py replays expert episodes against it bit for bit);
it costs 0.44 of that version's time (385 against 879 us a tick, same process, 2-core VM at load 6.7,
2026-12-17); what is left is the seven small matrix products and two LAPACK calls themselves, the
LAPACK gufuncs called directly (np.linalg's wrappers spent 20-40 us a call on checks and an errstate).
"""

from __future__ import annotations

import mujoco
import numpy as np

from lerobot_normals.envs.xarm_insertion.kinematics import HOME_QPOS, JOINT_LIMITS
from lerobot_normals.geometry.pose import matrix_to_rotvec_unchecked

__all__ = ["DLSInverseKinematics"]

try:  # the LAPACK gufuncs behind np.linalg.solve / inv, called without their per-call checks (20-40 us a tick)
    from numpy.linalg import _umath_linalg

    _GUFUNCS = (_umath_linalg.solve1, _umath_linalg.inv)
except (ImportError, AttributeError):  # another numpy: the public functions (the same results, slower)
    _GUFUNCS = None


class DLSInverseKinematics:
    """IK on a private kinematics-only ``MjData`` so the simulated state is never touched."""

    def __init__(
        self, model: mujoco.MjModel, site: str = "tcp", damping: float = 0.02, posture_gain: float = 0.05
    ):
        self.model = model
        self.data = mujoco.MjData(model)
        self.site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        jids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"joint{i}") for i in range(1, 8)]
        self.qadr = np.array([model.jnt_qposadr[j] for j in jids])
        self.dofadr = np.array([model.jnt_dofadr[j] for j in jids])
        self.lower = np.array([lo for lo, _ in JOINT_LIMITS])
        self.upper = np.array([hi for _, hi in JOINT_LIMITS])
        self.damping = damping
        self.posture_gain = posture_gain
        self.posture = np.array(HOME_QPOS)
        self._jac_full = np.zeros((6, model.nv))  # rows 0-2 positional, 3-5 rotational (mj_jacSite)
        self._jacp, self._jacr = self._jac_full[:3], self._jac_full[3:]
        self._eye6, self._eye7 = np.eye(6), np.eye(7)
        self._err = np.empty(6)

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP position and rotation matrix (base frame) at joint vector ``q``."""
        self.data.qpos[self.qadr] = q
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self.site_id].copy(), self.data.site_xmat[self.site_id].reshape(
            3, 3
        ).copy()

    def step(self, q: np.ndarray, pos: np.ndarray, rot: np.ndarray, max_dq: float = 0.2) -> np.ndarray:
        """One DLS iteration from ``q`` towards the TCP pose (pos, rot); returns the new joint vector."""
        m, d = self.model, self.data
        d.qpos[self.qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site_id)
        cur_p, cur_r = d.site_xpos[self.site_id], d.site_xmat[self.site_id].reshape(3, 3)
        jac = self._jac_full[:, self.dofadr]  # (6, 7), C-contiguous: what vstack of the two halves gave
        err = self._err
        err[:3] = pos - cur_p
        err[3:] = matrix_to_rotvec_unchecked(rot @ cur_r.T)
        jjt = jac @ jac.T + (self.damping**2) * self._eye6
        # with damping > 0, J J^T + damping^2 I is positive definite: never singular, so no check is lost
        if _GUFUNCS is not None and self.damping > 0:
            solve1, inv = _GUFUNCS
            dq = jac.T @ solve1(jjt, err, signature="dd->d")
            jjt_inv = inv(jjt, signature="d->d")
        else:  # np.linalg's checks raise LinAlgError on a singular matrix
            dq = jac.T @ np.linalg.solve(jjt, err)
            jjt_inv = np.linalg.inv(jjt)
        # null-space posture term keeps the elbow (redundant DoF) near the home configuration
        pinv = jac.T @ jjt_inv
        dq += (self._eye7 - pinv @ jac) @ (self.posture_gain * (self.posture - q))
        norm = np.abs(dq).max()
        if norm > max_dq:
            dq *= max_dq / norm
        # np.clip's values, without its dispatch
        return np.minimum(np.maximum(q + dq, self.lower), self.upper)

    def solve(
        self, q0: np.ndarray, pos: np.ndarray, rot: np.ndarray, iters: int = 200, tol: float = 1e-6
    ) -> tuple[np.ndarray, float]:
        """Iterate :meth:`step` to convergence; returns (q, final position error in metres)."""
        q = np.array(q0, dtype=np.float64)
        for _ in range(iters):
            q = self.step(q, pos, rot)
            p, r = self.forward(q)
            if np.linalg.norm(p - pos) < tol and np.linalg.norm(matrix_to_rotvec_unchecked(rot @ r.T)) < 1e-5:
                break
        p, _ = self.forward(q)
        return q, float(np.linalg.norm(p - pos))
