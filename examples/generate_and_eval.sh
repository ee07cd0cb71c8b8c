#!/usr/bin/env bash
# Generate expert demos of the simulated xArm 7 plug insertion, then evaluate a policy on held-out appearance.
# Usage: examples/generate_and_eval.sh [POLICY_PATH]   (without a policy path it only generates data)
set -euo pipefail
ROOT=${ROOT:-outputs/data/xarm_plug_train}
.venv/bin/lerobot-normals generate --task plug_in_socket --episodes 50 --appearance train --root "$ROOT"
if [[ $# -ge 1 ]]; then
  HF_HUB_OFFLINE=1 .venv/bin/lerobot-eval --policy.path="$1" --policy.device=cpu \
    --env.type=xarm_insertion --env.task=plug_in_socket --env.appearance=heldout \
    --eval.n_episodes=20 --eval.batch_size=1 --output_dir=outputs/eval/xarm_plug_heldout
fi
