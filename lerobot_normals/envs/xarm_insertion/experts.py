"""Scripted experts: stateless controllers on the true object/fixture poses.

Why stateless: every action is recomputed from the current tip-in-fixture pose, so after any
perturbation (injected noise, a bump on the rim) the expert simply carries on from where the object
is; demos therefore contain recoveries. Insertion: align above the opening (hover), descend only while
aligned, back off upwards if the tip is misaligned near the rim. Swipe: align and lower the card in
front of the reader, push it along the slot until it has passed the read head.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from lerobot_normals.envs.xarm_insertion.kinematics import pose_matrix, rot_z
from lerobot_normals.geometry.pose import matrix_to_rotvec, matrix_to_rpy, rotvec_to_matrix

if TYPE_CHECKING:
    from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim

__all__ = ["expert_action", "add_action_noise", "noise_weight"]

_HOVER = 0.012  # tip height above the opening while aligning [m]
_FAR_SPEED = 0.007  # m per step far from the fixture
_NEAR_SPEED = 0.0035  # m per step close to the fixture / inserting
_ROT_SPEED = 0.06  # rad per step


def _target_yaw(rot: np.ndarray, symmetric: bool) -> float:
    """Yaw of the object about the fixture axis; the goal is 0 (or pi for 180-degree symmetric objects)."""
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    if symmetric and abs(yaw) > math.pi / 2:
        return math.pi
    return 0.0


def _insert_target(sim: XArmInsertionSim, p: np.ndarray, r: np.ndarray) -> np.ndarray:
    t = sim.task
    lateral = float(np.hypot(p[0], p[1]))
    ang = float(np.linalg.norm(matrix_to_rotvec(rot_z(_target_yaw(r, True)).T @ r)))
    clearance = t.lateral_tolerance
    if p[2] > 0.003:  # above the opening
        aligned = lateral < 0.25 * clearance and ang < math.radians(1.0)
        z = -t.seat_depth - 0.003 if aligned and p[2] < _HOVER + 0.004 else _HOVER
    else:  # tip in or at the opening
        z = -t.seat_depth - 0.003 if (lateral < clearance and ang < math.radians(3.0)) else _HOVER
    return np.array([0.0, 0.0, z])


def _swipe_target(sim: XArmInsertionSim, p: np.ndarray, r: np.ndarray) -> np.ndarray:
    t, ex = sim.task, sim.task.extra
    x_entry = -(ex["reader_half_x"] + ex["card_half_x"]) - 0.006
    ang = float(np.linalg.norm(matrix_to_rotvec(rot_z(_target_yaw(r, False)).T @ r)))
    aligned = abs(p[1]) < 0.0005 and ang < math.radians(1.0)
    low = p[2] < -t.seat_depth + 0.003
    if sim.is_success():
        return p.copy()  # done: hold still
    if p[0] > x_entry:  # card overlaps the reader along x
        in_slot = p[2] < -0.003 and abs(p[1]) < t.lateral_tolerance
        if in_slot:
            return np.array([ex["swipe_done_x"] + 0.03, 0.0, -t.seat_depth])
        if p[2] < 0.006:
            return np.array([p[0], p[1], 0.01])  # lift clear first
        return np.array([x_entry - 0.005, 0.0, 0.01])  # back off to the front
    # in front of the reader: align, lower, then push in
    if not aligned:
        return np.array([min(p[0], x_entry - 0.004), 0.0, max(p[2], 0.006)])
    if not low:
        return np.array([min(p[0], x_entry - 0.004), 0.0, -t.seat_depth])
    return np.array([ex["swipe_done_x"] + 0.03, 0.0, -t.seat_depth])


def expert_action(sim: XArmInsertionSim) -> np.ndarray:
    """The expert's action (7,) for the current state; gripper stays closed."""
    t = sim.task
    p, r = sim.tip_in_fixture()
    target = _swipe_target(sim, p, r) if t.kind == "swipe" else _insert_target(sim, p, r)
    yaw = _target_yaw(r, t.kind != "swipe")
    fix_T_tip = pose_matrix(rot_z(yaw), target)
    world_T_fix = sim.fixture_pose
    tool = sim.tcp_pose
    obj = sim.object_pose
    tool_T_obj = np.linalg.inv(tool) @ obj  # the actual grasp (the weld is slightly compliant)
    goal_tool = world_T_fix @ fix_T_tip @ np.linalg.inv(tool_T_obj)
    delta = np.linalg.inv(tool) @ goal_tool
    dpos = delta[:3, 3]
    near = float(np.hypot(p[0], p[1])) < 0.01 and p[2] < 0.03 if t.kind != "swipe" else p[2] < 0.01
    speed = _NEAR_SPEED if near else _FAR_SPEED
    if t.kind == "swipe" and p[2] < -0.003:
        speed = 0.012  # the swipe itself is a brisk stroke
    norm = float(np.linalg.norm(dpos))
    if norm > speed:
        dpos = dpos * (speed / norm)
    rotvec = matrix_to_rotvec(delta[:3, :3])
    ang = float(np.linalg.norm(rotvec))
    if ang > _ROT_SPEED:
        rotvec = rotvec * (_ROT_SPEED / ang)
    drot = matrix_to_rpy(rotvec_to_matrix(rotvec))
    return np.concatenate([dpos, drot, [1.0]]).astype(np.float32)


def add_action_noise(action: np.ndarray, rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    """Perturb an expert action (translation ~N(0, 2 mm), rotation ~N(0, 0.015 rad)) for DART-style demos."""
    noisy = np.array(action, dtype=np.float32, copy=True)
    noisy[:3] += rng.normal(0.0, 0.002 * scale, size=3)
    noisy[3:6] += rng.normal(0.0, 0.015 * scale, size=3)
    return noisy


def noise_weight(sim: XArmInsertionSim) -> float:
    """How much injected noise the current phase tolerates: full while approaching, 5% at the opening.

    Millimetre-clearance insertion cannot be finished under 2 mm/step noise; demos still get diverse,
    recoverable approaches, and small perturbations (which the expert corrects) during the insertion.
    """
    p, _ = sim.tip_in_fixture()
    if sim.task.kind == "swipe":
        return 0.05 if abs(p[1]) < 0.004 and p[2] < 0.03 else 1.0
    near = float(np.hypot(p[0], p[1])) < 0.008 and p[2] < 0.025
    return 0.05 if near else 1.0
