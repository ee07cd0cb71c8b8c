"""lerobot-rollout (the real CLI) of a visuo_normal policy on ``--robot.type=xarm --robot.backend=sim``.

The policy is untrained: this checks the deployment chain (features -> policy with live depth->normal
estimation -> `.pos` action keys -> robot, then rollout's return-to-initial-position, which sends
absolute `ee_*.pos` targets), not task success. The CLI's loops run on a virtual clock
(virtual_clock_cli.py): the same 2 s of control and 3 s return, without sleeping their idle time.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mujoco")

from sim_policy_helpers import make_policy_dir, record_sim_dataset  # noqa: E402

import lerobot_policy_normals  # noqa: E402,F401  (registers visuo_normal, xarm, teleops)

VIRTUAL_CLOCK_CLI = Path(__file__).with_name("virtual_clock_cli.py")


def test_lerobot_rollout_runs_visuo_normal_on_sim(tmp_path):
    from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim

    ds = record_sim_dataset(tmp_path / "ds", n_frames=12)
    sim = XArmInsertionSim("plug_in_socket")
    intrinsics = sim.intrinsics
    sim.close()
    policy_dir = make_policy_dir(ds, tmp_path / "policy", intrinsics)
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), HF_HUB_OFFLINE="1")
    cmd = [
        sys.executable,
        str(VIRTUAL_CLOCK_CLI),
        "lerobot-rollout",
        "--robot.type=xarm",
        "--robot.backend=sim",
        f"--policy.path={policy_dir}",
        "--fps=6",
        "--duration=2",
        "--task=insert the plug",
        "--play_sounds=false",
        "--display_data=false",
    ]
    proc = subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert "Policy loaded: type=visuo_normal" in log
    assert "SyncInferenceEngine initialized (device=cpu, action_keys=7)" in log
    assert "Could not return to initial position" not in log
    assert "Rollout finished" in log
    assert "virtual clock: skipped" in log
