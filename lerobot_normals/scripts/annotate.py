"""``lerobot-normals annotate``: write a copy of a LeRobotDataset with surface normals added.

    lerobot-normals annotate --root=data/sim --repo_id=local/sim --output_root=data/sim_normals \
        --estimator=depth --camera=front --fovy_deg=60 --batch_size=64

The work (what is written, why normals are lossless PNG ``image`` features, the normal image keys for
LeRobot's own policies, and how a killed run resumes while ``output_root`` only ever holds a complete
dataset) is :mod:`lerobot_normals.datasets.annotate`, on the derived-dataset machinery of
:mod:`lerobot_normals.datasets.derived`. This module holds the flags and ``main``.
"""

from __future__ import annotations

import json
import logging
import sys
from dataclasses import dataclass

import draccus

from lerobot_normals.datasets.annotate import MANIFEST, AnnotateOptions, annotate, image_policy_input_features

__all__ = ["AnnotateConfig", "annotate", "main"]


@dataclass
class AnnotateConfig(AnnotateOptions):
    """Settings of ``lerobot-normals annotate`` (flags are ``--<field>=<value>``): the annotation's
    options (:class:`~lerobot_normals.datasets.annotate.AnnotateOptions`) and the upload."""

    push_to_hub: bool = False
    private: bool = False


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``lerobot-normals annotate``; returns a process exit code (2: bad input)."""
    from lerobot_normals.scripts.cli import report_user_error

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    argv = list(sys.argv[1:] if argv is None else argv)
    try:  # run as `python -m lerobot_normals.scripts.annotate` too, so bad input is reported here as well
        cfg = draccus.parse(AnnotateConfig, args=argv)
        out = annotate(cfg)
    except Exception as err:  # noqa: BLE001  (a user error exits 2; anything else is re-raised)
        if report_user_error("annotate", err) is None:
            raise
        return 2
    info = json.loads((out / "meta/info.json").read_text())
    keys = json.loads((out / MANIFEST).read_text())["keys"]
    print(f"wrote {out} ({info['total_frames']} frames, keys {keys})")
    if cfg.normal_image_keys:
        selected = json.dumps(image_policy_input_features(info["features"]))
        print(
            "LeRobot image policies (ACT, Diffusion Policy, VQ-BeT, SmolVLA) take every image feature as a "
            "camera; train them on RGB, normal images and state (no depth, no second copy of the normals) with\n"
            f"  --policy.input_features='{selected}'"
        )
    if cfg.push_to_hub:
        from lerobot.datasets import LeRobotDataset

        LeRobotDataset(cfg.output_repo(), root=out).push_to_hub(private=cfg.private)
    return 0


if __name__ == "__main__":
    sys.exit(main())
