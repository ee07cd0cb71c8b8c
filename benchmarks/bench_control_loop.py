#!/usr/bin/env python
"""End-to-end control-loop latency on ``--robot.type=xarm --robot.backend=sim`` at 6 Hz.

One step = what lerobot-rollout does: ``robot.get_observation()`` -> dataset frame -> policy
preprocessor (with live depth -> normal estimation) -> ``select_action`` -> postprocessor -> robot
action dict -> ``robot.send_action()``. The policy is the visuo_normal ``late`` fusion (two ResNet-18
+ MLP, transformer chunk head, default sizes), untrained: latency does not depend on the weights.

Printed beside the 6 Hz budget (166.7 ms) and a baseline from the same run: the observation alone
(``get_observation``, i.e. sim render + fisheye remap), and one plain ResNet-18 forward as a yardstick
for how loaded the (shared) CPU was during the run. Two policy regimes:
- ``full``: the policy is reset before every step, so every step runs the network (worst case);
- ``chunked``: the policy's own action queue (n_action_steps), the mean cost per step in deployment.
``send_action`` in sim also runs 1/6 s of physics (on the real arm it only hands the target to the
servo thread), so the table shows e2e with and without it.

    .venv/bin/python benchmarks/bench_control_loop.py [--steps 30] [--fusion late]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

BUDGET_MS = 1000.0 / 6.0


def build(tmp: Path, fusion: str, n_frames: int):
    from lerobot.datasets import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.utils.feature_utils import build_dataset_frame, hw_to_dataset_features

    import lerobot_policy_normals  # noqa: F401  (registers everything like the CLIs)
    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
    from lerobot_normals.robots.xarm import XArm, XArmConfig
    from lerobot_normals.teleoperators import XArmExpertTeleop, XArmExpertTeleopConfig

    robot = XArm(XArmConfig(backend="sim", sim_seed=0, calibration_dir=tmp / "calib"))
    feats = {
        **hw_to_dataset_features(robot.action_features, "action", use_video=False),
        **hw_to_dataset_features(robot.observation_features, "observation", use_video=False),
    }
    ds = LeRobotDataset.create(
        "local/bench_xarm", fps=6, root=tmp / "ds", robot_type="xarm", features=feats, use_videos=False
    )
    teleop = XArmExpertTeleop(XArmExpertTeleopConfig())
    teleop.connect()
    robot.connect()
    for _ in range(n_frames):  # a few real frames, only for the normalisation statistics
        obs = robot.get_observation()
        act = teleop.get_action()
        robot.send_action(act)
        ds.add_frame(
            {
                **build_dataset_frame(ds.features, obs, "observation"),
                **build_dataset_frame(ds.features, act, "action"),
                "task": "insert",
            }
        )
    ds.save_episode()
    ds.finalize()
    intrinsics = robot.backend.sim.intrinsics
    cfg = VisuoNormalConfig(
        fusion=fusion,
        camera="wrist",
        normal_estimator="depth" if fusion != "rgb" else None,
        normal_estimator_depth_unit="m",
        normal_estimator_intrinsics=[[float(v) for v in row] for row in intrinsics],
        device="cpu",
        push_to_hub=False,
    )
    ds = LeRobotDataset("local/bench_xarm", root=tmp / "ds")
    policy = make_policy(cfg, ds_meta=ds.meta)
    policy.eval()
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    return robot, teleop, ds, policy, pre, post


def run(robot, ds, policy, pre, post, steps: int, warmup: int, full: bool) -> dict[str, list[float]]:
    import torch
    from lerobot.common.control_utils import predict_action
    from lerobot.policies.utils import make_robot_action
    from lerobot.utils.feature_utils import build_dataset_frame

    device = torch.device("cpu")
    policy.reset()
    out: dict[str, list[float]] = {"obs": [], "policy": [], "send": []}
    period = 1.0 / 6.0
    for i in range(warmup + steps):
        t_start = time.perf_counter()
        obs = robot.get_observation()
        t_obs = time.perf_counter()
        frame = build_dataset_frame(ds.features, obs, "observation")
        if full:
            policy.reset()
        action = predict_action(
            frame, policy, device, pre, post, use_amp=False, task="insert", robot_type="xarm"
        )
        act = make_robot_action(action, ds.features)
        t_pol = time.perf_counter()
        robot.send_action(act)
        t_send = time.perf_counter()
        if i >= warmup:
            out["obs"].append((t_obs - t_start) * 1e3)
            out["policy"].append((t_pol - t_obs) * 1e3)
            out["send"].append((t_send - t_pol) * 1e3)
        time.sleep(max(0.0, period - (time.perf_counter() - t_start)))  # keep the 6 Hz rhythm
    return out


def resnet18_reference_ms(image_size: int = 128, reps: int = 10) -> float:
    """One torchvision ResNet-18 forward at the policy's image size: a yardstick for machine load."""
    import torch
    import torchvision

    m = torchvision.models.resnet18().eval()
    x = torch.rand(1, 3, image_size, image_size)
    times = []
    with torch.inference_mode():
        for i in range(reps + 2):
            t = time.perf_counter()
            m(x)
            if i >= 2:
                times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--fusion", default="late", choices=("rgb", "normal", "early", "late"))
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
    args = ap.parse_args(argv)
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        robot, teleop, ds, policy, pre, post = build(Path(tmp), args.fusion, n_frames=8)
        try:
            results = {
                "full": run(robot, ds, policy, pre, post, args.steps, args.warmup, full=True),
                "chunked": run(robot, ds, policy, pre, post, args.steps, args.warmup, full=False),
            }
        finally:
            robot.disconnect()
            teleop.disconnect()
    ref_ms = resnet18_reference_ms()

    print(
        f"\nxarm sim control loop @ 6 Hz, visuo_normal fusion={args.fusion} + live depth normals, "
        f"{args.steps} steps, torch threads={torch.get_num_threads()}, cpu count={os.cpu_count()}"
    )
    print(
        f"{'regime':<8} {'obs (baseline)':>15} {'policy':>10} {'send':>8} {'e2e':>8} {'e2e-send':>9} "
        f"{'p90 e2e':>8} {'e2e/budget':>10} {'e2e/obs':>8}   (median ms)"
    )
    for name, r in results.items():
        e2e = [a + b + c for a, b, c in zip(r["obs"], r["policy"], r["send"], strict=True)]
        no_send = [a + b for a, b in zip(r["obs"], r["policy"], strict=True)]
        obs_m, e2e_m = statistics.median(r["obs"]), statistics.median(e2e)
        mean_e2e = statistics.fmean(e2e)
        print(
            f"{name:<8} {obs_m:>15.1f} {statistics.median(r['policy']):>10.1f} {statistics.median(r['send']):>8.1f} "
            f"{e2e_m:>8.1f} {statistics.median(no_send):>9.1f} {pct(e2e, 0.9):>8.1f} "
            f"{e2e_m / BUDGET_MS:>10.2f} {e2e_m / obs_m:>8.1f}   (mean e2e {mean_e2e:.1f})"
        )
    print(
        f"budget: {BUDGET_MS:.1f} ms per step (6 Hz); load yardstick: one ResNet-18 forward at 128x128 = "
        f"{ref_ms:.1f} ms (the late-fusion network runs two), load average {os.getloadavg()[0]:.1f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
