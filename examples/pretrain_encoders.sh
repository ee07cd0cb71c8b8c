#!/usr/bin/env bash
# Pretrain the visuo_normal encoders on a dataset's own frames, as the paper does (DynaMo for RGB, BYOL
# with spatial-only views for normals), then train late fusion on them, frozen.
#
#   examples/pretrain_encoders.sh /path/to/dataset_normals local/my_dataset_normals [wrist] [2000]
#
# The dataset needs observation.images.<camera> and observation.normal (examples/annotate_dataset.sh
# writes it); without stored normals add --normal_estimator=depth --fovy_deg=<camera FOV> to the normal run.
set -euo pipefail

ROOT=${1:?usage: pretrain_encoders.sh <dataset root> <repo id> [camera] [steps]}
REPO=${2:?usage: pretrain_encoders.sh <dataset root> <repo id> [camera] [steps]}
CAMERA=${3:-wrist}
STEPS=${4:-2000}
OUT=${OUT:-outputs/pretrain}
export HF_HUB_OFFLINE=1

# A killed run continues with the same command plus --resume=true.
lerobot-normals pretrain --dataset.root="$ROOT" --dataset.repo_id="$REPO" --camera="$CAMERA" \
  --method=dynamo --modality=rgb --steps="$STEPS" --batch_size=64 --output_dir="$OUT/dynamo_rgb"
lerobot-normals pretrain --dataset.root="$ROOT" --dataset.repo_id="$REPO" --camera="$CAMERA" \
  --method=byol --modality=normal --steps="$STEPS" --batch_size=64 --output_dir="$OUT/byol_normal"

lerobot-train \
  --policy.type=visuo_normal --policy.fusion=late --policy.camera="$CAMERA" \
  --policy.encoder_init=path \
  --policy.rgb_encoder_path="$OUT/dynamo_rgb/encoder.safetensors" \
  --policy.normal_encoder_path="$OUT/byol_normal/encoder.safetensors" \
  --policy.device=cpu --policy.push_to_hub=false \
  --dataset.repo_id="$REPO" --dataset.root="$ROOT" --dataset.video_backend=pyav \
  --steps="${TRAIN_STEPS:-2000}" --batch_size=32 --num_workers=0 --save_freq=1000 \
  --output_dir="$OUT/visuo_normal_late_pretrained"
