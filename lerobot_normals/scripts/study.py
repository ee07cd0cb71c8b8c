"""``lerobot-normals study``: the paper's robustness grid (xArm) or its Table 3 (Franka Kitchen) in simulation,
resumable, with a report.

Examples::

    lerobot-normals study --preset=quick                     # CI smoke test (~minutes)
    lerobot-normals study --preset=demo                      # what `make demo` runs (~15 min on 2 cores)
    lerobot-normals study --preset=full                      # the full grid (days on a CPU)
    lerobot-normals study --preset=full --grid.tasks='[plug_in_socket]' --grid.fusions='[rgb,early]' \\
        --grid.seeds='[0]' --name=plug_rgb_early
    lerobot-normals study --preset=kitchen --max_hours=2     # Franka Kitchen, the paper's Table 3 (issue 19)
    lerobot-normals study --preset=kitchen_quick             # its CI smoke test
    lerobot-normals study --preset=vision --device=cuda      # any preset on a GPU (default: --device=cpu)

The report goes to ``results/<name>/`` (study.md, study.json, study.png); datasets, checkpoints and
logs to ``outputs/study/<name>/``. Rerunning a command redoes only what did not finish.
"""

from __future__ import annotations

import logging

import draccus

from lerobot_normals.study.config import StudyConfig

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cfg = draccus.parse(config_class=StudyConfig, args=argv)
    from lerobot_normals.study.runner import run_study

    out = run_study(cfg)  # --preset=demo is run_demo_study's configuration
    print(out["markdown"].read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
