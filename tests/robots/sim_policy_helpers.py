"""Make a tiny LeRobot dataset from the sim robot + scripted expert, and a policy dir from it.

In-process and image-based (no video encoding), so a rollout test does not pay for lerobot-record.
"""

from __future__ import annotations

from pathlib import Path

from lerobot.datasets import LeRobotDataset
from lerobot.utils.feature_utils import build_dataset_frame, hw_to_dataset_features

from lerobot_normals.robots.xarm import XArm, XArmConfig
from lerobot_normals.teleoperators import XArmExpertTeleop, XArmExpertTeleopConfig


def record_sim_dataset(root: Path, n_frames: int = 24, seed: int = 0) -> LeRobotDataset:
    robot = XArm(XArmConfig(backend="sim", sim_seed=seed, calibration_dir=root.parent / "calib"))
    features = {
        **hw_to_dataset_features(robot.action_features, "action", use_video=False),
        **hw_to_dataset_features(robot.observation_features, "observation", use_video=False),
    }
    ds = LeRobotDataset.create(
        "local/xarm_sim_tiny", fps=6, root=root, robot_type="xarm", features=features, use_videos=False
    )
    teleop = XArmExpertTeleop(XArmExpertTeleopConfig())
    teleop.connect()
    robot.connect()
    try:
        for _ in range(n_frames):
            obs = robot.get_observation()
            act = teleop.get_action()
            robot.send_action(act)
            frame = {
                **build_dataset_frame(ds.features, obs, prefix="observation"),
                **build_dataset_frame(ds.features, act, prefix="action"),
                "task": "insert the plug",
            }
            ds.add_frame(frame)
        ds.save_episode()
    finally:
        robot.disconnect()
        teleop.disconnect()
    ds.finalize()
    return LeRobotDataset("local/xarm_sim_tiny", root=root)


def tiny_policy_kwargs(intrinsics) -> dict:
    """visuo_normal, late fusion, live normals from the sim's metric depth; small transformer."""
    return dict(
        fusion="late",
        camera="wrist",
        normal_estimator="depth",
        normal_estimator_depth_unit="m",
        normal_estimator_intrinsics=[[float(v) for v in row] for row in intrinsics],
        dim_model=64,
        n_heads=2,
        n_layers=1,
        dim_feedforward=128,
        late_fusion_hidden_dim=64,
        action_head_hidden_dim=64,
        chunk_size=4,
        n_action_steps=4,
        device="cpu",
        push_to_hub=False,
    )


def make_policy_dir(dataset: LeRobotDataset, out: Path, intrinsics) -> Path:
    """Save an (untrained) visuo_normal policy + its processors the way lerobot-train would."""
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

    cfg = VisuoNormalConfig(**tiny_policy_kwargs(intrinsics))
    policy = make_policy(cfg, ds_meta=dataset.meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
    out.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out
