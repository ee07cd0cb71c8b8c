#!/usr/bin/env bash
# Run the simulated robustness study. Every command is resumable: rerun it after a crash and only
# unfinished steps (data, training, evaluation) are redone. Reports land in results/<name>/.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1
# DEVICE=cuda runs the cells' pretraining, training and rollouts on a GPU (default: the CPU)
LN=".venv/bin/lerobot-normals"
DEV="--device=${DEVICE:-cpu}"

case "${1:-demo}" in
  quick) # pipeline smoke test, a few minutes; numbers mean nothing
    $LN study --preset=quick $DEV ;;
  demo)  # what `make demo` runs: plug_in_socket, rgb vs late fusion, green-screen aug, held-out appearance
    $LN study --preset=demo $DEV ;;
  paper) # the paper's rows (rgb vs early fusion, with and without aug) at its data size, 3 tasks, 3 seeds: results/paper
    $LN study --preset=paper $DEV ;;
  vision) # issue 18's regime, where the image is needed: 2 tasks, 5 fusions, aug or not, 3 seeds, in 2 h pieces
    $LN study --preset=vision --max_hours="${MAX_HOURS:-2}" $DEV ;;
  pretrained) # the paper's pretrained encoders (DynaMo for RGB, BYOL for normals) with the fixture's pose varied
    $LN study --preset=paper --placement=varied --grid.tasks='[plug_in_socket]' --grid.augs='[false]' \
      --grid.fusions='[rgb,late]' --grid.seeds='[0,1]' --eval.conditions='[train,heldout,geometry_shift,greenscreen]' \
      --train.pretrain=byol --train.pretrain_by_modality='{rgb: dynamo}' --name=paper_plug_varied_paper_ssl $DEV ;;
  full)  # the whole grid: 4 fusions x 2 augs x 3 tasks x 3 seeds, 50 demos, 50 eval episodes per condition
    $LN study --preset=full $DEV ;;
  *) echo "usage: [DEVICE=cuda] [MAX_HOURS=2] $0 [quick|demo|paper|vision|pretrained|full]" >&2; exit 2 ;;
esac
