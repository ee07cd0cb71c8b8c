#!/usr/bin/env bash
# Add surface normals to a LeRobot dataset, then train on them.
#
#   examples/annotate_dataset.sh /path/to/dataset local/my_dataset front 60
#   examples/annotate_dataset.sh /path/to/dataset local/my_dataset wrist recorded   # the camera in info.camera
#
# Writes <dataset>_normals next to the source (the source is never modified). Safe to interrupt:
# rerun the same command and it continues where it stopped.
set -euo pipefail

SRC=${1:?usage: annotate_dataset.sh <dataset root> <repo id> [camera] [fovy_deg]}
REPO=${2:?usage: annotate_dataset.sh <dataset root> <repo id> [camera] [fovy_deg]}
CAMERA=${3:-front}
FOVY=${4:-60}
OUT="${SRC%/}_normals"

# 1. Normals from the dataset's native depth feature (observation.images.${CAMERA}_depth), through a
#    pinhole of vertical FOV $FOVY, or ("recorded") the camera the dataset records (lerobot-normals generate
#    writes its fisheye there). A calibrated fisheye instead:
#      --intrinsics='[[fx,0,cx],[0,fy,cy],[0,0,1]]' --camera_model=opencv_fisheye --distortion='[k1,k2,k3,k4]'
CAMERA_FLAGS=()
[[ "$FOVY" != recorded ]] && CAMERA_FLAGS=(--fovy_deg="$FOVY")
lerobot-normals annotate \
  --root="$SRC" --repo_id="$REPO" --output_root="$OUT" \
  --estimator=depth --camera="$CAMERA" "${CAMERA_FLAGS[@]}" --batch_size=64

# RGB-only datasets: a learned estimator instead, e.g.
#   --estimator=marigold --estimator_options='{device: cuda}'   (pip install 'lerobot_policy_normals[marigold]')
#   --estimator=dsine                                            (non-commercial weights, fetched via torch.hub)

# 2. Read it back: observation.normal is a PNG image feature (float in [0, 1] = (n + 1) / 2).
python - "$OUT" "$REPO" <<'PY'
import sys
from lerobot.datasets import LeRobotDataset
from lerobot_normals.normals import decode_normals

ds = LeRobotDataset(sys.argv[2] + "_normals", root=sys.argv[1])
normals, valid = decode_normals(ds[0]["observation.normal"])
print(f"{len(ds)} frames; observation.normal {tuple(normals.shape)}, {valid.float().mean():.0%} valid")
PY
