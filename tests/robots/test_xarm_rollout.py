"""lerobot-rollout (the real CLI) of a visuo_normal policy on ``--robot.type=xarm --robot.backend=sim``.

The policy is untrained: this checks the deployment chain (features -> policy with live depth->normal
estimation -> `.pos` action keys -> robot, then rollout's return-to-initial-position, which sends
absolute `ee_*.pos` targets), not task success; and, on an RGB-only robot (no wrist depth), the same
chain with a learned RGB estimator (the tiny Marigold of tests/conftest.py). The CLI's loops run on a
virtual clock (virtual_clock_cli.py): the same 2 s of control and 3 s return, without sleeping their
idle time.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("mujoco")

import lerobot_policy_normals  # noqa: E402,F401  (registers visuo_normal, xarm, teleops)
from tests.lerobot_commands import run_lerobot_on_virtual_clock  # noqa: E402
from tests.robots.sim_policy_helpers import make_policy_dir, record_sim_dataset  # noqa: E402


def _rollout(tmp_path: Path, use_depth: bool, **estimator) -> str:
    """Record a tiny sim dataset, save an untrained policy from it, run lerobot-rollout; returns the log."""
    from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim

    ds = record_sim_dataset(tmp_path / "ds", n_frames=12, use_depth=None if use_depth else False)
    sim = XArmInsertionSim("plug_in_socket")
    intrinsics = sim.intrinsics
    sim.close()
    policy_dir = make_policy_dir(ds, tmp_path / "policy", intrinsics, **estimator)
    args = [
        "--robot.type=xarm",
        "--robot.backend=sim",
        f"--robot.use_depth={'true' if use_depth else 'false'}",
        f"--policy.path={policy_dir}",
        "--fps=6",
        "--duration=2",
        "--task=insert the plug",
        "--play_sounds=false",
        "--display_data=false",
    ]
    proc = run_lerobot_on_virtual_clock("lerobot-rollout", args, cwd=tmp_path, timeout=300)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    return log


def test_lerobot_rollout_runs_visuo_normal_on_sim(tmp_path):
    log = _rollout(tmp_path, use_depth=True)
    assert "Policy loaded: type=visuo_normal" in log
    assert "SyncInferenceEngine initialized (device=cpu, action_keys=7)" in log
    assert "Could not return to initial position" not in log
    assert "Rollout finished" in log
    assert "virtual clock: skipped" in log


@pytest.mark.slow
def test_lerobot_rollout_with_a_learned_estimator_on_an_rgb_only_robot(tmp_path, tiny_marigold_options):
    """RGB-only wrist camera (``--robot.use_depth=false``): the tiny Marigold makes the normals from RGB."""
    log = _rollout(tmp_path, use_depth=False, estimator="marigold", estimator_options=tiny_marigold_options)
    inputs = json.loads((tmp_path / "policy" / "config.json").read_text())["input_features"]
    assert "observation.images.wrist_depth" not in inputs and inputs["observation.normal"]["shape"][0] == 3
    assert "Policy loaded: type=visuo_normal" in log
    assert "Rollout finished" in log
