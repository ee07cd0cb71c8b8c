#!/usr/bin/env bash
# Train the visuo_normal policy with LeRobot's own CLI, offline on the CPU, then resume and evaluate.
#
#   examples/train_visuo_normal.sh /path/to/dataset_normals local/my_dataset_normals [late] [wrist] [2000]
#
# The dataset needs observation.images.<camera> and, for fusion normal|early|late, observation.normal
# (write it with examples/annotate_dataset.sh), or a depth camera plus --policy.normal_estimator=depth.
set -euo pipefail

ROOT=${1:?usage: train_visuo_normal.sh <dataset root> <repo id> [fusion] [camera] [steps]}
REPO=${2:?usage: train_visuo_normal.sh <dataset root> <repo id> [fusion] [camera] [steps]}
FUSION=${3:-late}        # rgb | normal | early | late
CAMERA=${4:-wrist}       # observation.images.<camera>
STEPS=${5:-2000}
OUT=${OUT:-outputs/train/visuo_normal_${FUSION}}
export HF_HUB_OFFLINE=1

# Normals are never normalised (the policy's processor skips them), so --dataset.use_imagenet_stats may
# stay at its default; set it to false only when a camera key has no stats (e.g. added with add_features).
lerobot-train \
  --policy.type=visuo_normal --policy.fusion="$FUSION" --policy.camera="$CAMERA" \
  --policy.device=cpu --policy.push_to_hub=false \
  --dataset.repo_id="$REPO" --dataset.root="$ROOT" --dataset.video_backend=pyav \
  --steps="$STEPS" --batch_size=32 --num_workers=0 --save_freq=1000 --log_freq=50 \
  --output_dir="$OUT"

# Resume from the last checkpoint and train further.
lerobot-train --config_path="$OUT/checkpoints/last/pretrained_model/train_config.json" --resume=true \
  --steps=$((STEPS + 500))

# Evaluate in a simulated env (the project's MuJoCo suite), when one matches the dataset:
#   lerobot-eval --policy.path="$OUT/checkpoints/last/pretrained_model" --env.type=xarm_insertion \
#     --policy.device=cpu --eval.n_episodes=10 --eval.batch_size=1
