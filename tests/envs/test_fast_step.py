"""The sim's fast step (issue 18) against the straightforward one: the same bits, not merely close.

The fast paths are a one-pass render (tests/envs/test_rendering.py), the fisheye depth through a
precomputed :class:`DepthResampler`, and a control period with less Python per IK tick and physics
substep. Here each is replayed against a straightforward version written out below (the code they
replaced): rendered and remapped arrays on a few frames, and whole scripted-expert episodes with the
demo noise, state and observations compared for equality at every step.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from lerobot_normals.envs.xarm_insertion.experts import add_action_noise, noise_weight
from lerobot_normals.envs.xarm_insertion.scene import N_SUBSTEPS
from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim
from lerobot_normals.geometry.pose import matrix_to_rotvec, rotvec_to_matrix, rpy_to_matrix
from lerobot_normals.normals.resample import resample_depth

TASKS = ("plug_in_socket", "usb_insertion", "card_swipe")
_IK_TICKS = 20
_FINGER_OPEN = 0.0425


def _reference_ik_step(ik, q, pos, rot, max_dq=0.2):
    """DLSInverseKinematics.step as first written (forward with copies, vstack, checked rotvec)."""
    cur_p, cur_r = ik.forward(q)
    mujoco.mj_comPos(ik.model, ik.data)
    jacp, jacr = np.zeros((3, ik.model.nv)), np.zeros((3, ik.model.nv))
    mujoco.mj_jacSite(ik.model, ik.data, jacp, jacr, ik.site_id)
    jac = np.vstack([jacp[:, ik.dofadr], jacr[:, ik.dofadr]])
    err = np.concatenate([pos - cur_p, matrix_to_rotvec(rot @ cur_r.T)])
    jjt = jac @ jac.T + (ik.damping**2) * np.eye(6)
    dq = jac.T @ np.linalg.solve(jjt, err)
    pinv = jac.T @ np.linalg.inv(jjt)
    dq += (np.eye(7) - pinv @ jac) @ (ik.posture_gain * (ik.posture - q))
    norm = np.abs(dq).max()
    if norm > max_dq:
        dq *= max_dq / norm
    return np.clip(q + dq, ik.lower, ik.upper)


def _reference_apply_action(sim: XArmInsertionSim, action: np.ndarray) -> None:
    """XArmInsertionSim.apply_action as first written: a target and an IK step per tick, mj_step per substep."""
    a = sim.clip_action(action)
    m, d = sim.model, sim.data
    cur = sim.tcp_pose
    goal_rot = cur[:3, :3] @ rpy_to_matrix(a[3:6])
    goal_pos = cur[:3, 3] + cur[:3, :3] @ a[:3]
    start_pos, start_rot = sim.ik.forward(sim._q_cmd)
    rot_step = matrix_to_rotvec(goal_rot @ start_rot.T)
    sim._gripper_cmd = float(a[6])
    if sim._gripper_cmd < 0.5 and sim.grasped:
        d.eq_active[sim._weld] = 0
    hw = sim.task.grasp_half_width
    d.ctrl[sim._finger_act] = (
        hw + (_FINGER_OPEN - hw) * (1.0 - sim._gripper_cmd)
        if sim.grasped
        else _FINGER_OPEN * (1.0 - sim._gripper_cmd)
    )
    for k in range(1, _IK_TICKS + 1):
        s = min(1.0, k / (0.7 * _IK_TICKS))
        pos = start_pos + s * (goal_pos - start_pos)
        rot = rotvec_to_matrix(s * rot_step) @ start_rot
        sim._q_cmd = _reference_ik_step(sim.ik, sim._q_cmd, pos, rot)
        d.ctrl[sim._arm_act] = sim._q_cmd
        for _ in range(N_SUBSTEPS // _IK_TICKS):
            mujoco.mj_step(m, d)
        sim._update_swipe()
    sim._steps += 1
    sim._frame_cache = None


def _reference_depth(sim: XArmInsertionSim) -> np.ndarray:
    frame = sim.renderer.render(sim.data, one_pass=False)  # mujoco.Renderer's own RGB and depth passes
    fe = sim.fisheye
    return resample_depth(frame.depth, fe.map_x, fe.map_y, fe.pinhole_focal)[..., None]


@pytest.mark.parametrize("task", TASKS)
def test_expert_episodes_are_bit_identical_to_the_straightforward_step(task: str) -> None:
    kwargs = {"image_size": 32, "geometry_shift": True}
    with XArmInsertionSim(task, **kwargs) as fast, XArmInsertionSim(task, **kwargs) as ref:
        for seed in (TASKS.index(task) * 5,):
            fast.reset(seed=seed)
            ref.reset(seed=seed)
            rng = np.random.default_rng([seed, 7])
            successes = 0
            for step in range(36):
                a = add_action_noise(fast.expert_action(), rng, noise_weight(fast))
                fast.apply_action(a)
                _reference_apply_action(ref, a)
                for name in ("qpos", "qvel", "ctrl", "act", "qacc_warmstart"):
                    same = np.array_equal(getattr(fast.data, name), getattr(ref.data, name))
                    assert same, (seed, step, name)
                assert np.array_equal(fast._q_cmd, ref._q_cmd)
                assert fast.is_success() == ref.is_success() and fast._swipe_armed == ref._swipe_armed
                successes += fast.is_success()
                if step % 8 == 7:  # observations every few steps: the fisheye arrays and the state
                    o_fast, o_ref = fast.observation(), ref.observation()
                    assert o_fast.keys() == o_ref.keys()
                    for key in o_fast:
                        assert np.array_equal(o_fast[key], o_ref[key]), (seed, step, key)
                    assert np.array_equal(o_fast["wrist_depth"], _reference_depth(ref)), (seed, step)
            assert successes > 0  # the episodes cover the insertion itself, up to success and beyond


def test_fisheye_depth_fast_path_equals_resample_depth_on_rendered_frames() -> None:
    with XArmInsertionSim("usb_insertion", image_size=64, distractors=True) as sim:
        for seed in (1, 2):
            sim.reset(seed=seed)
            for step in range(12):
                sim.apply_action(sim.expert_action())
                if step % 4 == 3:
                    obs = sim.observation()
                    ref = _reference_depth(sim)
                    assert (ref > 0).mean() > 0.5  # real surfaces, and edges between them
                    assert np.array_equal(obs["wrist_depth"].view(np.uint32), ref.view(np.uint32))


def test_encoded_normals_on_one_torch_thread_equal_the_threaded_computation() -> None:
    """``encoded_normals`` runs torch on one thread; the straightforward computation on two gives the same bytes."""
    import torch

    from lerobot_normals.normals import depth_to_normals, encode_normals

    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with XArmInsertionSim("plug_in_socket", image_size=64) as sim:
            for seed in (0, 4):
                sim.reset(seed=seed)
                for _ in range(seed):
                    sim.apply_action(sim.expert_action())
                frame = sim.renderer.render(sim.data)
                n, valid = depth_to_normals(
                    torch.from_numpy(frame.depth)[None, None], torch.from_numpy(frame.intrinsics)
                )
                fe = sim.fisheye
                n_fe = fe.remap_nearest(np.ascontiguousarray(n[0].permute(1, 2, 0).numpy()))
                v_fe = fe.remap_nearest(valid[0, 0].numpy().astype(np.uint8)).astype(bool)
                n_fe[~v_fe] = 0.0
                q = encode_normals(
                    torch.from_numpy(n_fe).permute(2, 0, 1).contiguous(), torch.from_numpy(v_fe)[None]
                )
                ref = np.ascontiguousarray(q.permute(1, 2, 0).numpy())
                out = sim.encoded_normals()
                assert torch.get_num_threads() == 2  # restored
                assert (ref > 0).any(axis=-1).mean() > 0.5 and np.array_equal(out, ref)
    finally:
        torch.set_num_threads(previous)
