"""``--robot.type=xarm --robot.backend=sim``: features, action semantics, expert teleop, lerobot-record."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from lerobot_normals.geometry.pose import rpy_to_matrix  # noqa: E402
from lerobot_normals.robots.xarm import ACTION_KEYS, STATE_KEYS, XArm, XArmConfig  # noqa: E402
from lerobot_normals.teleoperators import XArmExpertTeleop, XArmExpertTeleopConfig  # noqa: E402
from tests.lerobot_commands import run_lerobot_on_virtual_clock  # noqa: E402


@pytest.fixture(scope="module")
def sim_robot(tmp_path_factory):
    robot = XArm(XArmConfig(backend="sim", sim_seed=3, calibration_dir=tmp_path_factory.mktemp("calib")))
    robot.connect()
    yield robot
    if robot.is_connected:
        robot.disconnect()


def test_defaults_give_a_working_sim_robot(sim_robot):
    obs = sim_robot.get_observation()
    assert set(obs) == set(sim_robot.observation_features)
    assert sim_robot.observation_features["wrist"] == (128, 128, 3)
    assert sim_robot.observation_features["wrist_depth"] == (128, 128, 1)
    assert obs["wrist"].dtype == np.uint8 and obs["wrist"].shape == (128, 128, 3)
    assert obs["wrist_depth"].dtype == np.float32 and obs["wrist_depth"].shape == (128, 128, 1)
    assert np.nanmax(obs["wrist_depth"]) > 0.0  # metres, something in view
    assert all(isinstance(obs[k], float) for k in STATE_KEYS)
    assert list(sim_robot.action_features) == list(ACTION_KEYS)


def test_observed_orientation_is_wrapped_around_the_configured_center(sim_robot):
    obs = sim_robot.get_observation()
    rpy = np.array([obs["ee_roll.pos"], obs["ee_pitch.pos"], obs["ee_yaw.pos"]])
    assert abs(rpy[0] - np.pi) < 0.6  # default center: tool down, roll near +pi, never -pi
    R = rpy_to_matrix(rpy)
    default = sim_robot.config.state_rpy_center
    sim_robot.config.state_rpy_center = (0.0, 0.0, 0.0)  # the controller's own [-pi, pi) branch
    try:
        obs = sim_robot.get_observation()
    finally:
        sim_robot.config.state_rpy_center = default
    other = np.array([obs["ee_roll.pos"], obs["ee_pitch.pos"], obs["ee_yaw.pos"]])
    assert np.all(np.abs(other) <= np.pi)
    np.testing.assert_allclose(rpy_to_matrix(other), R, atol=1e-5)  # same pose, other branch
    with pytest.raises(ValueError, match="state_rpy_center"):
        XArmConfig(backend="sim", state_rpy_center=(0.0, float("nan"), 0.0))


def test_tool_frame_delta_moves_the_sim_tcp(sim_robot):
    before = sim_robot.get_observation()
    p0 = np.array([before["ee_x.pos"], before["ee_y.pos"], before["ee_z.pos"]])
    R0 = rpy_to_matrix([before["ee_roll.pos"], before["ee_pitch.pos"], before["ee_yaw.pos"]])
    a = dict.fromkeys(ACTION_KEYS, 0.0)
    a["delta_z.pos"] = -0.05  # retract along the tool axis; clipped per axis to 2 cm
    a["gripper.pos"] = 1.0
    sent = sim_robot.send_action(a)
    assert sent["delta_z.pos"] == pytest.approx(-0.02, abs=1e-6)
    after = sim_robot.get_observation()
    p1 = np.array([after["ee_x.pos"], after["ee_y.pos"], after["ee_z.pos"]])
    moved_tool = R0.T @ (p1 - p0)
    # The sim arm tracks a 2 cm step to within a millimetre: over 20 seeds x 3 consecutive steps it
    # falls 0.3-0.7 mm short along the tool axis and drifts 0.3-0.5 mm sideways (measured). Bounds 2 mm
    # and 1.5 mm: ~3x the worst; a step lost, doubled or applied in the base frame is >= 1 cm off.
    assert moved_tool[2] == pytest.approx(-0.02, abs=0.002)
    assert np.linalg.norm(moved_tool[:2]) < 0.0015


def test_expert_teleop_solves_the_task_through_the_robot(sim_robot):
    teleop = XArmExpertTeleop(XArmExpertTeleopConfig())
    teleop.connect()
    sim_robot.backend.reset()
    sim = sim_robot.backend.sim
    solved = False
    for _ in range(60):  # the expert needs ~30 steps (5 s at 6 Hz) on this seed
        sim_robot.get_observation()
        action = teleop.get_action()
        assert list(action) == list(ACTION_KEYS)
        sent = sim_robot.send_action(action)
        assert sent == pytest.approx(action, abs=1e-5)  # the teleop already clipped with the robot's limits
        if sim.is_success():
            solved = True
            break
    teleop.disconnect()
    assert solved


def test_scene_resets_after_success_is_held(tmp_path):
    robot = XArm(
        XArmConfig(backend="sim", sim_seed=5, sim_reset_after_success_s=0.5, calibration_dir=tmp_path)
    )
    robot.connect()
    try:
        teleop = XArmExpertTeleop(XArmExpertTeleopConfig())
        teleop.connect()
        episodes = [robot.backend.episode]
        for _ in range(80):
            robot.get_observation()
            robot.send_action(teleop.get_action())
            episodes.append(robot.backend.episode)
            if episodes[-1] > episodes[0]:
                break
        assert episodes[-1] == episodes[0] + 1
        assert not robot.backend.sim.is_success()  # fresh scene
    finally:
        robot.disconnect()


def test_expert_without_sim_robot_explains(tmp_path):
    teleop = XArmExpertTeleop(XArmExpertTeleopConfig(robot_id="nobody"))
    teleop.connect()
    with pytest.raises(RuntimeError, match="--robot.backend=sim"):
        teleop.get_action()


def test_sim_config_errors(tmp_path):
    from lerobot.cameras.opencv import OpenCVCameraConfig

    with pytest.raises(ValueError, match="robot.cameras"):
        XArmConfig(
            backend="sim",
            cameras={"wrist": OpenCVCameraConfig(index_or_path=0, fps=30, width=640, height=480)},
        )
    robot = XArm(XArmConfig(backend="sim", fps=30, calibration_dir=tmp_path))
    with pytest.raises(
        ValueError, match=r"robot.fps=30 does not match the simulator's control rate \(6 Hz\)"
    ):
        robot.connect()
    assert not robot.is_connected


def test_lerobot_record_cli_writes_a_dataset(tmp_path):
    """The real lerobot-record, in a child process (from the fork server): sim robot + scripted expert ->
    a LeRobot dataset.

    Its loop runs on a virtual clock (virtual_clock_cli.py): the same 12 frames of a 2 s episode at
    6 Hz, without sleeping out the idle part of each period.
    """
    root = tmp_path / "ds"
    args = [
        "--robot.type=xarm",
        "--robot.backend=sim",
        "--robot.sim_seed=1",
        "--teleop.type=xarm_expert",
        "--dataset.repo_id=local/xarm_sim_record_test",
        f"--dataset.root={root}",
        "--dataset.num_episodes=1",
        "--dataset.episode_time_s=2",
        "--dataset.reset_time_s=0",
        "--dataset.fps=6",
        "--dataset.single_task=insert the plug",
        "--dataset.push_to_hub=false",
        "--display_data=false",
    ]
    proc = run_lerobot_on_virtual_clock("lerobot-record", args, cwd=tmp_path, timeout=240)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "virtual clock: skipped" in proc.stderr
    info = json.loads((root / "meta" / "info.json").read_text())
    feats = info["features"]
    assert feats["action"]["names"] == list(ACTION_KEYS)
    assert feats["observation.state"]["names"] == list(STATE_KEYS)
    assert feats["observation.images.wrist"]["shape"] == [128, 128, 3]
    assert feats["observation.images.wrist_depth"]["info"]["is_depth_map"] is True
    assert info["fps"] == 6 and info["robot_type"] == "xarm" and info["total_episodes"] == 1
    assert info["total_frames"] == 12  # 2 s at 6 Hz: the virtual clock keeps the real timeline

    import pandas as pd

    df = pd.concat(pd.read_parquet(p) for p in sorted((root / "data").rglob("*.parquet")))
    actions = np.stack(df["action"].to_numpy())
    states = np.stack(df["observation.state"].to_numpy())
    assert np.abs(actions[:, :3]).max() <= 0.02 + 1e-6
    assert np.abs(actions[:, :3]).max() > 1e-4  # the expert moved
    # Consecutive states follow the recorded tool-frame translation: with the expert's actions the sim
    # tracks each step to within 0.4 mm per axis (measured over 10 seeds x 11 steps, median 0.2 mm);
    # bound 1.5 mm, ~4x the worst.
    for t in range(len(states) - 1):
        R = rpy_to_matrix(states[t, 3:6])
        moved = R.T @ (states[t + 1, :3] - states[t, :3])
        assert np.allclose(moved, actions[t, :3], atol=0.0015), (t, moved, actions[t, :3])
