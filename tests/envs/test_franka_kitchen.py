"""Franka Kitchen env: observations, the completion score, the step limit, normals, LeRobot's make_env.

Contract (lerobot_normals/envs/franka_kitchen/gym_env.py): 9-d state and action; RGB, metric depth
(0 on background) and stored-form normals at any image size; reward = tasks completed that step, each
counted once; ``is_success`` from 4 completions; truncation at 280 steps. Task completion is set by
writing the element's goal into the sim state, as gymnasium-robotics' threshold reads it. Images are
small (32-64 px) except the one check that 128 and 224 build, to keep the module fast.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch

import lerobot_normals.envs.configs  # noqa: F401  (registers franka_kitchen and its gym id)
from lerobot_normals.envs.configs import FrankaKitchenEnvConfig
from lerobot_normals.envs.franka_kitchen import TASK_NAMES
from lerobot_normals.envs.franka_kitchen.camera import free_camera_to_world_opencv
from lerobot_normals.envs.franka_kitchen.gym_env import GYM_ID, FrankaKitchenEnv
from lerobot_normals.normals import decode_normals, depth_to_normals, intrinsics_from_fovy

ZERO = np.zeros(9, dtype=np.float32)


@pytest.fixture(scope="module")
def env():
    e = FrankaKitchenEnv(image_size=32)
    yield e
    e.close()


def _complete(env: FrankaKitchenEnv, *tasks: str) -> None:
    """Put each task's element at its goal (gymnasium-robotics' own indices and goals)."""
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES

    for task in tasks:
        env.data.qpos[OBS_ELEMENT_INDICES[task]] = OBS_ELEMENT_GOALS[task]
    mujoco.mj_forward(env.model, env.data)


def test_the_threshold_is_gymnasium_robotics_own() -> None:
    from gymnasium_robotics.envs.franka_kitchen import kitchen_env

    assert kitchen_env.BONUS_THRESH == 0.3  # what the module docstring and the note state
    assert set(kitchen_env.OBS_ELEMENT_GOALS) == set(TASK_NAMES)


@pytest.mark.parametrize("size", [128, 224])
def test_reset_shapes_and_dtypes_at_the_sizes_used(size: int) -> None:
    e = FrankaKitchenEnv(image_size=size, normals=False)
    try:
        obs, info = e.reset(seed=0)
        assert obs["pixels"]["front"].shape == (size, size, 3) and obs["pixels"]["front"].dtype == np.uint8
        assert obs["front_depth"].shape == (size, size, 1) and obs["front_depth"].dtype == np.float32
        assert info == {"is_success": False, "n_completed": 0}
    finally:
        e.close()


def test_reset_and_step_observations(env: FrankaKitchenEnv) -> None:
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert obs["agent_pos"].shape == (9,) and obs["agent_pos"].dtype == np.float32
    # the state is the robot's qpos (up to the env's observation noise, 0.01 x its amplitude)
    np.testing.assert_allclose(obs["agent_pos"], env.data.qpos[:9], atol=0.02)
    depth = obs["front_depth"][..., 0]
    assert depth.max() < 20.0  # the far plane (333 m) never leaks through: background is 0
    assert 0.9 < (depth > 0).mean() < 1.0  # most of the view is kitchen, a little is background
    assert np.array_equal(obs["normal"].any(-1), obs["normal"].any(-1) & (depth > 0))  # normals need depth
    assert (
        env.action_space.shape == (9,)
        and env.action_space.low.min() == -1
        and env.action_space.high.max() == 1
    )
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert (reward, terminated, truncated, info) == (
        0.0,
        False,
        False,
        {"is_success": False, "n_completed": 0},
    )
    with pytest.raises(ValueError, match="action: expected 9"):
        env.step(np.zeros(7))


def test_one_pass_equals_two_passes_except_behind_glass(env: FrankaKitchenEnv) -> None:
    """The colour pass writes no depth for transparent geoms (the microwave's glass, alpha 0.25), so one
    pass sees through them; ``mujoco.Renderer``'s depth pass draws them opaque. Elsewhere: identical."""
    env.reset(seed=2)
    one = env.renderer.render(env.data)
    two = env.renderer.render(env.data, segmentation=True, one_pass=False)
    m = env.model
    alpha = np.where(m.geom_matid >= 0, m.mat_rgba[m.geom_matid, 3], 1.0) * m.geom_rgba[:, 3]
    glass = np.isin(two.segmentation, np.flatnonzero(alpha < 1.0))
    assert np.array_equal(one.rgb, two.rgb)
    assert np.array_equal(one.depth[~glass], two.depth[~glass]) and (one.depth > 0).mean() > 0.9
    assert glass.any() and bool((one.depth[glass] >= two.depth[glass]).all())  # behind the glass, not on it


def test_reward_counts_each_completion_once(env: FrankaKitchenEnv) -> None:
    env.reset(seed=0)
    _complete(env, "microwave")
    _, reward, terminated, _, info = env.step(ZERO)
    assert reward == 1.0 and info["n_completed"] == 1 and env.completed == ["microwave"]
    _, reward, _, _, info = env.step(ZERO)  # still open, but already counted
    assert reward == 0.0 and info["n_completed"] == 1 and not terminated
    _complete(env, "slide cabinet", "light switch")
    _, reward, _, _, info = env.step(ZERO)
    assert reward == 2.0 and info["n_completed"] == 3 and not info["is_success"]
    # a reset starts the count again
    env.reset(seed=0)
    _, reward, _, _, info = env.step(ZERO)
    assert reward == 0.0 and info["n_completed"] == 0


def test_success_at_four_and_termination_at_seven(env: FrankaKitchenEnv) -> None:
    env.reset(seed=0)
    _complete(env, "microwave", "slide cabinet", "light switch")
    _, _, _, _, info = env.step(ZERO)
    assert not info["is_success"]
    _complete(env, "bottom burner")
    _, reward, terminated, _, info = env.step(ZERO)
    assert reward == 1.0 and info["is_success"] and info["n_completed"] == 4 and not terminated
    _complete(env, "top burner", "hinge cabinet", "kettle")
    _, reward, terminated, _, info = env.step(ZERO)
    assert reward == 3.0 and info["n_completed"] == 7 and terminated


def test_truncates_at_280_steps() -> None:
    e = gym.make(GYM_ID, image_size=16, depth=False, normals=False)
    try:
        assert e.spec.max_episode_steps == 280
        e.reset(seed=0)
        cached = e.unwrapped.renderer.render(e.unwrapped.data)
        e.unwrapped.renderer.render = lambda *a, **k: cached  # the limit is about steps, not pixels
        for k in range(1, 281):
            _, _, terminated, truncated, _ = e.step(ZERO)
            assert not terminated and truncated == (k == 280), k
    finally:
        e.close()


def test_floor_normals_match_the_analytic_plane() -> None:
    """Normals from the env's depth on the floor (the plane z = 0, world normal +z) against that plane.

    Tolerance, derived: on a plane the inverse-depth differences are exact, so the only error is the
    depth's own. One ulp (2^-24, relative) of depth on both pixels of a difference turns the normal by
    at most sqrt(2) f (2 x 2^-24) rad, with f = 0.5 H / tan(fovy / 2) the focal length in pixels:
    0.0014 degrees at 64 px. The measured worst floor pixel is 0.020 degrees (about 14 ulps: the
    rasterizer's interpolation of the reverse-Z buffer); 0.1 degrees allows 70 ulps, a relative depth
    error of 4e-6, and is still far below what wrong intrinsics cost: the same depth through DSINE's
    assumed 60-degree field of view instead of the camera's 45 errs by degrees (checked below).
    """
    e = FrankaKitchenEnv(image_size=64, depth=True, normals=True)
    try:
        obs, _ = e.reset(seed=0)
        frame = e.renderer.render(e.data, segmentation=True)
        assert np.array_equal(frame.depth, obs["front_depth"][..., 0])
        floor = frame.segmentation == mujoco.mj_name2id(e.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        interior = floor.copy()  # both neighbours on each axis are floor too
        interior[1:] &= floor[:-1]
        interior[:-1] &= floor[1:]
        interior[:, 1:] &= floor[:, :-1]
        interior[:, :-1] &= floor[:, 1:]
        assert interior.sum() > 50
        rot, _ = free_camera_to_world_opencv(e.renderer._renderer.scene)
        plane_cam = torch.from_numpy(rot.T @ np.array([0.0, 0.0, 1.0])).float()  # world +z in camera axes

        def floor_error_deg(intrinsics: np.ndarray) -> np.ndarray:
            n, valid = depth_to_normals(
                torch.from_numpy(frame.depth)[None, None], torch.from_numpy(intrinsics)
            )
            assert bool(valid[0, 0][torch.from_numpy(interior)].all())
            cos = torch.einsum("chw,c->hw", n[0], plane_cam).clamp(-1, 1)
            return torch.rad2deg(torch.arccos(cos)).numpy()[interior]

        f = 0.5 * 64 / math.tan(math.radians(float(e.model.vis.global_.fovy)) / 2)
        ulp_deg = math.degrees(math.sqrt(2) * f * 2 * 2.0**-24)
        assert 70 * ulp_deg < 0.11
        err = floor_error_deg(frame.intrinsics)
        assert float(err.max()) < 0.1, float(err.max())
        wrong = intrinsics_from_fovy(64, 64, 60.0, dtype=torch.float64).numpy()
        assert float(np.median(floor_error_deg(wrong))) > 1.0
        # the env's stored-form normals decode to the same vectors (8-bit quantisation only: < 0.4 deg)
        decoded, dvalid = decode_normals(torch.from_numpy(obs["normal"]).permute(2, 0, 1))
        cos = torch.einsum("chw,c->hw", decoded, plane_cam).clamp(-1, 1)
        assert bool(dvalid[0][torch.from_numpy(interior)].all())
        assert float(torch.rad2deg(torch.arccos(cos)).numpy()[interior].max()) < 0.5
    finally:
        e.close()


def test_coarse_robot_meshes_change_the_render_only_a_little_and_the_physics_not_at_all() -> None:
    from lerobot_normals.envs.franka_kitchen.meshes import cluster_visual_meshes, robot_visual_geoms

    full = FrankaKitchenEnv(image_size=64, normals=False)
    coarse = FrankaKitchenEnv(image_size=64, normals=False, robot_mesh_cell_mm=10.0)
    try:
        before, after = coarse.robot_triangles
        assert before > 130_000 and after < before / 5
        a, _ = full.reset(seed=4)
        b, _ = coarse.reset(seed=4)
        rng = np.random.default_rng(0)
        for _ in range(3):
            action = rng.uniform(-1, 1, 9).astype(np.float32)
            a, *_ = full.step(action)
            b, *_ = coarse.step(action)
        assert np.array_equal(full.data.qpos, coarse.data.qpos) and np.array_equal(
            a["agent_pos"], b["agent_pos"]
        )
        diff = np.abs(a["pixels"]["front"].astype(int) - b["pixels"]["front"].astype(int))
        assert diff.mean() < 2.0 and (diff.max(-1) > 10).mean() < 0.05
        assert (np.abs(a["front_depth"] - b["front_depth"]) > 0.01).mean() < 0.02
        kitchen_floor = [g for g in range(full.model.ngeom) if full.model.geom_contype[g]][:1]
        with pytest.raises(ValueError, match="collide"):
            cluster_visual_meshes(full.model, kitchen_floor + robot_visual_geoms(full.model), 0.01)
    finally:
        full.close()
        coarse.close()


def test_make_env_through_lerobot() -> None:
    from lerobot.envs.configs import EnvConfig
    from lerobot.envs.factory import make_env, make_env_config
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    assert "franka_kitchen" in EnvConfig.get_known_choices()
    cfg = make_env_config("franka_kitchen", image_size=32)
    feats = env_to_policy_features(cfg)
    assert feats["observation.state"].shape == (9,) and feats["action"].shape == (9,)
    assert feats["observation.images.front"].shape == (3, 32, 32)
    assert feats["observation.images.front_depth"].shape == (1, 32, 32)
    assert feats["observation.normal"].shape == (3, 32, 32)
    env = make_env(cfg, n_envs=1)["franka_kitchen"][0]
    try:
        obs, _ = env.reset(seed=[0])
        assert env.call("_max_episode_steps")[0] == 280
        pre, _ = cfg.get_env_processors()
        out = pre(preprocess_observation(obs))
        for key, feat in feats.items():
            if key != "action":
                assert tuple(out[key].shape) == (1, *feat.shape), key
        np.testing.assert_allclose(
            out["observation.images.front_depth"][0, 0].numpy(), obs["front_depth"][0, ..., 0]
        )
        assert float(out["observation.normal"].min()) >= 0.0 and float(out["observation.normal"].max()) <= 1.0
        _, reward, _, _, info = env.step(np.zeros((1, 9), dtype=np.float32))
        assert reward.shape == (1,) and info["is_success"].shape == (1,)
    finally:
        env.close()


def test_without_depth_or_normals_the_features_follow() -> None:
    cfg = FrankaKitchenEnvConfig(image_size=32, depth=False, normals=False)
    assert set(cfg.features) == {"action", "agent_pos", "front"}


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("task", "microwave", "task must be 'all'"),
        ("image_size", 8, "image_size must be in"),
        ("image_size", 4096, "image_size must be in"),
        ("fps", 30, "fps must be 12"),
        ("episode_length", 0, "episode_length must be >= 1"),
        ("render_profile", "pretty", "unknown render_profile"),
        ("robot_noise_ratio", -1.0, "robot_noise_ratio must be >= 0"),
        ("object_noise_ratio", float("nan"), "object_noise_ratio must be >= 0"),
        ("render_mode", "human", "render_mode must be 'rgb_array'"),
        ("robot_mesh_cell_mm", 0.0, "robot_mesh_cell_mm must be None"),
    ],
)
def test_bad_config_values_name_the_field(field: str, value, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        FrankaKitchenEnvConfig(**{field: value})


@pytest.mark.slow
def test_lerobot_eval_runs_an_untrained_policy_in_the_kitchen(tmp_path) -> None:
    """The README's ``lerobot-eval --env.type=franka_kitchen`` line, end to end (a short episode)."""
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

    cfg = VisuoNormalConfig(fusion="late", device="cpu", push_to_hub=False)
    policy = make_policy(cfg, env_cfg=FrankaKitchenEnvConfig(image_size=64, episode_length=4))
    pre, post = make_pre_post_processors(cfg)
    for obj in (policy, pre, post):
        obj.save_pretrained(tmp_path / "model")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run(
        [
            str(Path(sys.executable).with_name("lerobot-eval")),
            f"--policy.path={tmp_path / 'model'}",
            "--env.type=franka_kitchen",
            "--env.image_size=64",
            "--env.episode_length=4",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            "--policy.device=cpu",
            f"--output_dir={tmp_path / 'eval'}",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-6000:]
    assert "'avg_sum_reward': 0.0" in proc.stdout + proc.stderr  # an untrained policy completes nothing


@pytest.mark.parametrize("task", ["light switch", "bottom burner", "kettle", "microwave", "hinge cabinet"])
def test_the_scripted_expert_completes_a_task(task: str) -> None:
    """Physics only (no images): the primitive completes its task and nothing else, within 280 steps."""
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv

    from lerobot_normals.envs.franka_kitchen.expert import KitchenExpert

    env = KitchenEnv(tasks_to_complete=list(TASK_NAMES))
    try:
        env.reset(seed=1)
        expert = KitchenExpert(env.model, env.data, env.robot_env.dt, [task])
        total = 0.0
        for _ in range(280):
            if expert.done:
                break
            _, reward, *_ = env.step(expert.action())
            total += reward
        assert expert.done and total == 1.0 and env.episode_task_completions == [task]
    finally:
        env.close()


def test_the_microwave_arc_tracks_the_door_and_regrasps_a_slipped_handle() -> None:
    """The arc's target is where the handle is with the door 0.2 rad further open than it is now, read
    from MuJoCo's own kinematics at that angle (an independent check of the hinge's axis, anchor and
    sign); the release's is the handle itself. Exact up to float64 rounding of a rigid rotation (1e-9 m).
    Fingers closed on nothing (below 2 cm) make the arc ask for a regrasp, twice at most."""
    import mujoco

    from lerobot_normals.envs.franka_kitchen.expert import _ARC_LEAD, JointVelocityIK, _microwave

    e = FrankaKitchenEnv(image_size=16, depth=False, normals=False)
    try:
        e.reset(seed=0)
        m, d = e.model, e.data
        phases = _microwave(JointVelocityIK(m, d, 0.08))
        arc, release = phases[3], phases[4]
        assert arc.task == "microwave" and release.gripper == 1.0
        qadr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "microwave")]
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "microhandle_site")

        def handle_at(angle: float) -> np.ndarray:
            d.qpos[qadr] = angle
            mujoco.mj_forward(m, d)
            return d.site_xpos[site].copy()

        for angle in (0.0, -0.3, -0.6):
            ahead = handle_at(angle - _ARC_LEAD)
            here = handle_at(angle)
            np.testing.assert_allclose(arc.target()[0], ahead, atol=1e-9)
            np.testing.assert_allclose(release.target()[0], here, atol=1e-9)
        d.qpos[7:9] = 0.04  # holding the handle: no regrasp
        assert arc.retry() is None
        d.qpos[7:9] = 0.0  # closed on nothing
        first, second = arc.retry(), arc.retry()
        assert [p.gripper for p in first] == [1.0, 1.0, -1.0] and len(second) == 3
        assert arc.retry() is None  # two regrasps at most
    finally:
        e.close()


def test_the_hinge_arc_tracks_the_door_and_levels_the_hand() -> None:
    """The hinge cabinet's arc targets the grasp point (0.1 m below the handle's site) where the door
    carries it 0.15 rad further open than it is now below 0.5 rad and 0.4 rad past it, read from MuJoCo's
    own kinematics at that angle (an independent check of the right door's joint, axis, anchor and sign).
    The brake that follows (closed), the release (open) and the retreat hold the door's angle as the brake
    began, however the door moves after: the grasp point there, the retreat 0.15 m along world -y from it.
    The transit to the bar has the IK's step capped at 0.6 m/s, the arc at 0.8.
    The hand starts pitched up 0.5 rad about x and is level (the start orientation) from 1/0.7 rad on,
    never turned about z."""
    from lerobot_normals.envs.franka_kitchen.expert import (
        _HINGE_LEAD,
        _HINGE_LEAD_EARLY,
        JointVelocityIK,
        _hinge_cabinet,
        _rot,
    )

    e = FrankaKitchenEnv(image_size=16, depth=False, normals=False)
    try:
        e.reset(seed=0)
        m, d = e.model, e.data
        qadr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "right_hinge_cabinet")]
        d.qpos[qadr] = 0.0  # closed (the reset's object noise leaves it ~1e-3 open)
        mujoco.mj_forward(m, d)
        ik = JointVelocityIK(m, d, 0.08)
        phases = _hinge_cabinet(ik)
        arc, brake, release, retreat = phases[3], phases[4], phases[5], phases[6]
        assert arc.task == "hinge cabinet" and arc.gripper == -1.0 and brake.gripper == -1.0
        assert release.gripper == 1.0 and retreat.gripper == 1.0 and brake.task is None
        assert phases[0].speed == 0.6 and arc.speed == 0.8 and brake.speed is None
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "hinge_site2")
        below = np.array([0.0, 0.0, 0.1])

        def handle_at(angle: float) -> np.ndarray:
            d.qpos[qadr] = angle
            mujoco.mj_forward(m, d)
            return d.site_xpos[site].copy()

        for angle, lead in (
            (0.0, _HINGE_LEAD_EARLY),
            (0.3, _HINGE_LEAD_EARLY),
            (0.6, _HINGE_LEAD),
            (1.0, _HINGE_LEAD),
        ):
            ahead = handle_at(angle + lead) - below
            handle_at(angle)
            np.testing.assert_allclose(arc.target()[0], ahead, atol=1e-9)
        handle_at(0.0)
        np.testing.assert_allclose(arc.target()[1], _rot((1, 0, 0), 0.5) @ ik.R0, atol=1e-12)
        handle_at(1.5)
        np.testing.assert_allclose(arc.target()[1], ik.R0, atol=1e-12)
        here = handle_at(1.25) - below
        np.testing.assert_allclose(brake.target()[0], here, atol=1e-9)  # the angle is taken here
        handle_at(1.5)  # the door moves on: the targets stay
        np.testing.assert_allclose(brake.target()[0], here, atol=1e-9)
        np.testing.assert_allclose(release.target()[0], here, atol=1e-9)
        np.testing.assert_allclose(retreat.target()[0], here + [0.0, -0.15, 0.0], atol=1e-9)
        level_at = _rot((1, 0, 0), 0.5 * (1.0 - 0.7 * 1.25)) @ ik.R0  # still levelling out at 1.25 rad
        np.testing.assert_allclose(retreat.target()[1], level_at, atol=1e-12)
    finally:
        e.close()


def test_the_slide_cabinet_goes_round_an_open_hinge_door() -> None:
    """With the hinge cabinet's right door shut, the slide cabinet's plan is the straight one (4 phases,
    in from 0.15 m in front of the push point). With it open (1.2-1.57 rad), it leaves with the fingers
    open, in the start orientation, and goes in on the +x side of the door's handle bar: the first two
    waypoints lie +x of the bar's collision geom at every such angle (MuJoCo's own kinematics), the
    third, at the push point's x, past the bar's far (+y) end, and the push is the straight plan's: 0.45 m
    along +x, aimed 0.02 m past the push point along +y (pressing on the handle). Transits have the IK's
    step capped at 0.7 m/s, the other phases the IK's own 0.5."""
    from lerobot_normals.envs.franka_kitchen.expert import JointVelocityIK, _slide_cabinet

    e = FrankaKitchenEnv(image_size=16, depth=False, normals=False)
    try:
        e.reset(seed=0)
        m, d = e.model, e.data
        qadr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "right_hinge_cabinet")]
        ik = JointVelocityIK(m, d, 0.08)
        d.qpos[qadr] = 0.0
        mujoco.mj_forward(m, d)
        push = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "slide_site")] + [-0.05, -0.05, 0]
        straight = _slide_cabinet(ik)
        assert len(straight) == 4 and all(np.allclose(p.rotation, ik.R0) for p in straight)
        np.testing.assert_allclose(straight[0].position, push + [0, -0.15, 0], atol=1e-9)
        np.testing.assert_allclose(straight[2].position, push + [0.45, 0.02, 0], atol=1e-9)
        assert straight[0].speed == 0.7 and all(p.speed is None for p in straight[1:])
        door = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hingerightdoor")
        bar = [
            g
            for g in range(m.ngeom)
            if m.geom_bodyid[g] == door and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER
        ]
        assert bar
        for angle in (1.2, 1.3, 1.45, 1.57):
            d.qpos[qadr] = angle
            mujoco.mj_forward(m, d)
            phases = _slide_cabinet(ik)
            assert len(phases) == 6 and phases[0].gripper == 1.0 and phases[4].task == "slide cabinet"
            for p in phases:
                np.testing.assert_allclose(p.rotation, ik.R0, atol=1e-12)
            np.testing.assert_allclose(phases[3].position, push, atol=1e-9)
            np.testing.assert_allclose(phases[4].position, straight[2].position, atol=1e-9)
            assert phases[2].position[0] == pytest.approx(push[0])
            for g in bar:
                ends = d.geom_xpos[g] + np.outer(
                    [-1, 1], d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
                )
                assert (
                    min(phases[0].position[0], phases[1].position[0]) > ends[:, 0].max() + m.geom_size[g, 0]
                )
                assert phases[2].position[1] > ends[:, 1].max() + m.geom_size[g, 0]
    finally:
        e.close()


def test_the_ik_takes_a_joint_at_its_limit_out_of_the_step() -> None:
    """At the start pose joint 2 sits at its lower limit (-1.76 of -1.7628), and the step toward the hinge
    cabinet's pre-approach pose would push it further (checked: the 7-joint solve's joint-2 step is
    negative). The action then moves joint 2 by nothing (its action is the gravity feed-forward alone) and
    the other six by the damped least-squares step of their own 6-column Jacobian (the home posture is
    the current one, so the null-space pull is zero). The action is float32: 1e-6 covers its rounding."""
    from lerobot_normals.envs.franka_kitchen.expert import JointVelocityIK, _rot

    e = FrankaKitchenEnv(image_size=16, depth=False, normals=False)
    try:
        e.reset(seed=0)
        m, d = e.model, e.data
        ik = JointVelocityIK(m, d, 0.08)
        assert d.qpos[1] <= m.jnt_range[1, 0] + 0.02
        site = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "hinge_site2")]
        target, rotation = site + [0.0, -0.12, -0.1], _rot((1, 0, 0), 0.5) @ ik.R0
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, jacr, ik.site)
        jac = np.vstack([jacp[:, :7], jacr[:, :7]])
        dp = target - d.site_xpos[ik.site]
        dp *= 0.5 * 0.08 / np.linalg.norm(dp)  # far: capped at 0.5 m/s
        quat, rot_err = np.zeros(4), np.zeros(3)
        mujoco.mju_mat2Quat(quat, (rotation @ ik.ee_rotation().T).reshape(-1))
        mujoco.mju_quat2Vel(rot_err, quat, 1.0)
        err = np.concatenate([dp, 0.5 * rot_err])

        def dls(j: np.ndarray) -> np.ndarray:
            return j.T @ np.linalg.solve(j @ j.T + 0.05**2 * np.eye(6), err)

        assert dls(jac)[1] < 0.0  # the free solve pushes joint 2 into its limit
        keep = [0, 2, 3, 4, 5, 6]
        dq = np.zeros(7)
        dq[keep] = dls(jac[:, keep])
        kp = m.actuator_gainprm[:7, 0]
        expected = np.clip((dq / 0.08 + d.qfrc_bias[:7] / kp / 0.08) / 2.0, -1.0, 1.0)
        np.testing.assert_allclose(ik.action(target, rotation, 1.0)[:7], expected, atol=1e-6)
    finally:
        e.close()


def test_the_expert_names_the_tasks_it_lacks() -> None:
    from lerobot_normals.envs.franka_kitchen.expert import KitchenExpert

    e = FrankaKitchenEnv(image_size=16, depth=False, normals=False)
    try:
        with pytest.raises(ValueError, match=r"tasks: no primitive for \['dishwasher'\]; the expert has"):
            KitchenExpert(e.model, e.data, 0.08, ["microwave", "dishwasher"])
    finally:
        e.close()
