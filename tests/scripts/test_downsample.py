"""``lerobot-normals downsample`` (lerobot_normals.datasets.downsample): 30 Hz xarm dataset -> 6 Hz with composed
EE-frame deltas."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_normals.datasets.downsample import compose_actions, downsample_episode
from lerobot_normals.geometry.pose import (
    compose_ee_delta,
    matrix_to_rpy,
    relative_ee_delta,
    rpy_to_matrix,
)
from lerobot_normals.robots.xarm.config_xarm import ACTION_KEYS, STATE_KEYS
from lerobot_normals.scripts.downsample import main

FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (7,), "names": list(STATE_KEYS)},
    "action": {"dtype": "float32", "shape": (7,), "names": list(ACTION_KEYS)},
    "observation.images.wrist": {
        "dtype": "image",
        "shape": (8, 8, 3),
        "names": ["height", "width", "channels"],
    },
    "observation.images.wrist_depth": {
        "dtype": "image",
        "shape": (8, 8, 1),
        "names": ["height", "width", "channels"],
        "info": {"is_depth_map": True},
    },
}


def trajectory(n: int, rng):
    """States integrated exactly from random tool-frame delta actions (so both modes must agree)."""
    p, R = np.array([0.4, 0.0, 0.2]), rpy_to_matrix([np.pi, 0.0, 0.3])
    states, actions = [], []
    for i in range(n):
        a = np.concatenate([rng.uniform(-0.004, 0.004, 3), rng.uniform(-0.02, 0.02, 3), [float(i > n // 2)]])
        states.append(np.concatenate([p, matrix_to_rpy(R), [a[6]]]))
        actions.append(a)
        p, R = compose_ee_delta(p, R, a[:3], rpy_to_matrix(a[3:6]))
    return np.array(states), np.array(actions)


def test_composed_equals_state_delta_for_perfect_tracking():
    states, actions = trajectory(23, np.random.default_rng(0))
    keep, composed = downsample_episode(states, actions, 5, "composed")
    assert keep == [0, 5, 10, 15]  # 23 frames: the interval 20..24 is incomplete
    keep_s, from_states = downsample_episode(states, actions, 5, "states")
    assert keep_s == [0, 5, 10, 15]  # needs state t+5 <= 22
    assert np.allclose(composed, from_states, atol=1e-5)
    for j, t in enumerate(keep):
        p0, R0 = states[t, :3], rpy_to_matrix(states[t, 3:6])
        p1, R1 = states[t + 5, :3], rpy_to_matrix(states[t + 5, 3:6])
        dp, dR = relative_ee_delta(p0, R0, p1, R1)
        assert composed[j, :3] == pytest.approx(dp, abs=1e-6)
        assert composed[j, 6] == actions[t + 4, 6]  # last commanded gripper of the interval
    # Composition is not a plain sum once rotations are involved.
    assert not np.allclose(compose_actions(actions[:5])[:3], actions[:5, :3].sum(0), atol=1e-7)


def test_cli_writes_a_6hz_dataset(tmp_path):
    from lerobot.datasets import LeRobotDataset

    rng = np.random.default_rng(1)
    src = LeRobotDataset.create(
        "local/src30", fps=30, root=tmp_path / "src", robot_type="xarm", features=FEATURES, use_videos=False
    )
    all_states, all_actions, images, depths = [], [], [], []
    for ep_len in (21, 12):
        states, actions = trajectory(ep_len, rng)
        for s, a in zip(states, actions, strict=True):
            img = rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)
            depth = rng.uniform(0.1, 0.5, (8, 8, 1)).astype(np.float32)
            src.add_frame(
                {
                    "observation.state": s.astype(np.float32),
                    "action": a.astype(np.float32),
                    "observation.images.wrist": img,
                    "observation.images.wrist_depth": depth,
                    "task": "insert",
                }
            )
            images.append(img)
            depths.append(depth)
        src.save_episode()
        all_states.append(states)
        all_actions.append(actions)
    src.finalize()

    assert main([f"--root={tmp_path / 'src'}", f"--output_root={tmp_path / 'out'}", "--fps=6"]) == 0
    assert not (tmp_path / "out.partial").exists() and not (tmp_path / "out" / ".lerobot_normals").exists()
    out = LeRobotDataset("local/out", root=tmp_path / "out")
    assert out.fps == 6 and out.num_episodes == 2
    assert out.num_frames == 4 + 2  # 21 frames -> t = 0, 5, 10, 15; 12 frames -> t = 0, 5
    expected0 = downsample_episode(all_states[0], all_actions[0], 5, "composed")[1]
    got = np.stack([out[i]["action"].numpy() for i in range(4)])
    assert np.allclose(got, expected0, atol=1e-6)
    assert np.allclose(out[1]["observation.state"].numpy(), all_states[0][5], atol=1e-6)
    wrist = (out[2]["observation.images.wrist"].numpy() * 255).round().astype(np.uint8)
    assert np.array_equal(np.moveaxis(wrist, 0, -1), images[10])  # lossless PNG frames are carried over
    out_m = LeRobotDataset("local/out", root=tmp_path / "out", depth_output_unit="m")
    depth = np.moveaxis(out_m[2]["observation.images.wrist_depth"].numpy(), 0, -1)
    assert np.allclose(depth, depths[10], atol=2e-3)  # metres in, metres out (up to depth quantisation)
    with pytest.raises(ValueError, match="must divide"):
        main([f"--root={tmp_path / 'src'}", f"--output_root={tmp_path / 'out7'}", "--fps=7"])
    assert not (tmp_path / "out7").exists() and not (tmp_path / "out7.partial").exists()
    with pytest.raises(FileExistsError):
        main([f"--root={tmp_path / 'src'}", f"--output_root={tmp_path / 'out'}"])
    # a killed run's work folder (LeRobot's writer cannot resume it) is started over; a foreign one refused
    from lerobot_normals.datasets.derived import PROGRESS_DIR

    (tmp_path / "again.partial" / PROGRESS_DIR).mkdir(parents=True)
    (tmp_path / "again.partial" / PROGRESS_DIR / "job.json").write_text('{"job": "downsample"}')
    assert (
        main([f"--root={tmp_path / 'src'}", f"--output_root={tmp_path / 'again'}", "--actions=states"]) == 0
    )
    assert LeRobotDataset("local/again", root=tmp_path / "again").num_frames == 4 + 2
    (tmp_path / "foreign.partial").mkdir()
    (tmp_path / "foreign.partial" / "x").write_text("someone's")
    with pytest.raises(FileExistsError, match="not made by `lerobot-normals downsample`"):
        main([f"--root={tmp_path / 'src'}", f"--output_root={tmp_path / 'foreign'}"])
