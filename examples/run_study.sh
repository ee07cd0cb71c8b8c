#!/usr/bin/env bash
# Run the simulated robustness study. Every command is resumable: rerun it after a crash and only
# unfinished steps (data, training, evaluation) are redone. Reports land in results/<name>/.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1
LN=.venv/bin/lerobot-normals

case "${1:-demo}" in
  quick) # pipeline smoke test, a few minutes; numbers mean nothing
    $LN study --preset=quick ;;
  demo)  # what `make demo` runs: plug_in_socket, rgb vs late fusion, green-screen aug, held-out appearance
    $LN study --preset=demo ;;
  paper) # the paper's rows only (rgb vs early fusion, with and without aug), all tasks, 3 seeds
    $LN study --preset=full --name=paper --grid.fusions='[rgb,early]' ;;
  pretrained) # the paper's pretrained encoders (DynaMo for RGB, BYOL for normals) with the fixture's pose varied
    $LN study --preset=paper --placement=varied --grid.tasks='[plug_in_socket]' --grid.augs='[false]' \
      --grid.fusions='[rgb,late]' --grid.seeds='[0,1]' --eval.conditions='[train,heldout,geometry_shift,greenscreen]' \
      --train.pretrain=byol --train.pretrain_by_modality='{rgb: dynamo}' --name=paper_plug_varied_paper_ssl ;;
  full)  # the whole grid: 4 fusions x 2 augs x 3 tasks x 3 seeds, 50 demos, 50 eval episodes per condition
    $LN study --preset=full ;;
  *) echo "usage: $0 [quick|demo|paper|pretrained|full]" >&2; exit 2 ;;
esac
