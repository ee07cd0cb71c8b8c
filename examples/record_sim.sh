#!/usr/bin/env bash
# Record scripted-expert demonstrations on the simulated xArm through LeRobot's own record loop.
# Data are recorded directly at the policy rate (6 Hz): each frame's action is the EE-frame delta
# executed over that 1/6 s step. Usage: examples/record_sim.sh [root] [episodes] [task]
set -euo pipefail
ROOT=${1:-data/xarm_sim_plug}
EPISODES=${2:-5}
TASK=${3:-plug_in_socket}
export MUJOCO_GL=${MUJOCO_GL:-egl}
VENV_BIN=${VENV_BIN:-.venv/bin}

"$VENV_BIN/lerobot-record" \
  --robot.type=xarm \
  --robot.backend=sim \
  --robot.sim_task="$TASK" \
  --robot.sim_seed=0 \
  --teleop.type=xarm_expert \
  --dataset.repo_id="local/xarm_sim_${TASK}" \
  --dataset.root="$ROOT" \
  --dataset.fps=6 \
  --dataset.num_episodes="$EPISODES" \
  --dataset.episode_time_s=12 \
  --dataset.reset_time_s=0 \
  --dataset.single_task="$TASK" \
  --dataset.push_to_hub=false \
  --display_data=false
