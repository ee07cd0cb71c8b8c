"""Subprocess entry points of the study: ``python -m lerobot_normals.study.worker {train,eval} SPEC.json``.

Why a subprocess per step: each training or evaluation gets a process of its own (no leaked EGL
renderers, dataloaders or memory between cells), a crash fails one cell with its log kept, and the
parent stays a light orchestrator. The process is forked from :mod:`lerobot_normals.launch`'s fork
server, which has LeRobot's heavy imports done already, so a step skips their ~15 CPU-s
(``LEROBOT_NORMALS_FORKSERVER=0``: a fresh interpreter per step).

Training runs LeRobot's own ``lerobot_train.main()`` on a ``lerobot-train`` argv (green-screen
augmentation is the policy's own ``--policy.greenscreen_p``), with one study hook wrapped around its
processor factory (``make_pre_post_processors``), which no CLI flag of the ``visuo_normal`` policy
offers yet:

- ``recompute_normals``: make the live ``normal_estimation`` step *recompute* the normals
  (``overwrite=True``) during training too, with the cell's estimator on what it reads (the wrist
  depth for ``depth``, the wrist RGB for a learned estimator such as ``dsine`` or ``marigold``), so
  train and eval normals come from the same estimator on the same input. At eval the env runs with
  ``normals=False`` (RGB + depth only, set by :mod:`.evaluate`), so the normals are estimated live
  there too. (Studies before 2026-12-17 evaluated on the env's rendered normals while training on
  pinhole-approximated estimates, about 10 degrees apart; with the exact fisheye model the two agree to
  0.1-0.2 degrees.)
  (Spec files written before the rename call it ``normals_from_depth``; both are read.)

Training also applies :func:`lerobot_normals.lerobot_patches.fast_delta_queries` (the action chunk's
rows are read without decoding their images: the same samples, about 5x faster dataloading).

Evaluation uses LeRobot's eval loop (``lerobot_eval.eval_policy_all``) on the ``xarm_insertion``
env, or ``franka_kitchen`` (a job's ``env_type``), with the checkpoint's saved processors; only the depth
unit of the live estimator is switched to metres (the env's unit; LeRobot datasets read depth in
millimetres). Each result holds the per-episode successes and returns (LeRobot's ``sum_rewards``: in the
kitchen, the tasks completed).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["main", "run_train", "run_eval"]


def _patch_processor_factory(module: Any, recompute_normals: bool) -> None:
    original = module.make_pre_post_processors

    def make_pre_post_processors(*args: Any, **kwargs: Any):
        pre, post = original(*args, **kwargs)
        from lerobot_normals.processor import NormalEstimationProcessorStep

        if recompute_normals:
            for step in pre.steps:
                if isinstance(step, NormalEstimationProcessorStep) and not step.overwrite:
                    step.overwrite = True
                    step.__post_init__()  # rebuild the annotator with the new flag
        return pre, post

    module.make_pre_post_processors = make_pre_post_processors


def run_train(spec: dict[str, Any]) -> None:
    """Run ``lerobot-train`` with ``spec["argv"]`` and the study hooks of ``spec``."""
    import lerobot_normals

    lerobot_normals.register_all()
    from lerobot.scripts import lerobot_train

    _patch_processor_factory(
        lerobot_train, bool(spec.get("recompute_normals", spec.get("normals_from_depth")))
    )
    from lerobot_normals.lerobot_patches import fast_delta_queries

    fast_delta_queries()  # speed only: the same samples, without decoding the chunk's images
    sys.argv = ["lerobot-train", *spec["argv"]]
    lerobot_train.main()


def _set_depth_unit(pipeline: Any, unit: str) -> None:
    from lerobot_normals.processor import NormalEstimationProcessorStep

    for step in pipeline.steps:
        if isinstance(step, NormalEstimationProcessorStep) and step.depth_unit != unit:
            step.depth_unit = unit
            step.__post_init__()


def run_eval(spec: dict[str, Any]) -> list[dict[str, Any]]:
    """Run every job of ``spec["jobs"]`` (one env condition each) on ``spec["policy_dir"]``."""
    import lerobot_normals

    lerobot_normals.register_all()
    device = str(spec.get("device", "cpu"))  # specs written before the study's --device: the CPU
    return [_eval_one(str(spec["policy_dir"]), job, device) for job in spec["jobs"]]


def _eval_one(policy_dir: str, spec: dict[str, Any], device: str = "cpu") -> dict[str, Any]:
    """Evaluate ``policy_dir`` on ``spec["env"]`` with the policy on ``device``; write ``spec["output"]``
    and return per-episode successes."""
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.policies import make_policy, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy_all
    from lerobot.utils.random_utils import set_seed

    from lerobot_normals.envs.configs import FrankaKitchenEnvConfig, XArmInsertionEnvConfig

    env_class = {"xarm_insertion": XArmInsertionEnvConfig, "franka_kitchen": FrankaKitchenEnvConfig}
    env_cfg = env_class[spec.get("env_type", "xarm_insertion")](**spec["env"])
    policy_cfg = PreTrainedConfig.from_pretrained(policy_dir)
    policy_cfg.pretrained_path = policy_dir
    policy_cfg.device = device
    set_seed(int(spec["seed"]))
    envs = make_env(env_cfg, n_envs=int(spec.get("batch_size", 1)), use_async_envs=False)
    policy = make_policy(cfg=policy_cfg, env_cfg=env_cfg)
    policy.eval()
    pre, post = make_pre_post_processors(
        policy_cfg=policy_cfg,
        pretrained_path=policy_dir,
        preprocessor_overrides={
            "device_processor": {"device": device},
            "rename_observations_processor": {"rename_map": {}},
        },
    )
    _set_depth_unit(pre, "m")
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy_cfg)
    with torch.no_grad():
        info = eval_policy_all(
            envs=envs,
            policy=policy,
            env_preprocessor=env_pre,
            env_postprocessor=env_post,
            preprocessor=pre,
            postprocessor=post,
            n_episodes=int(spec["n_episodes"]),
            max_episodes_rendered=0,
            videos_dir=None,
            return_episode_data=False,
            start_seed=int(spec["seed"]),
        )
    n = int(spec["n_episodes"])
    successes = [bool(s) for t in info["per_task"] for s in t["metrics"]["successes"]]
    returns = [float(r) for t in info["per_task"] for r in t["metrics"]["sum_rewards"]]
    result = {
        "successes": successes[:n],
        "returns": returns[:n],
        "start_seed": int(spec["seed"]),
        "eval_s": float(info["overall"].get("eval_s", float("nan"))),
        "env": spec["env"],
        "policy_dir": policy_dir,
        "device": device,
    }
    if spec.get("env_type") == "franka_kitchen":
        # the env's reward counts the tasks completed that step (envs/franka_kitchen/gym_env.py), so the return
        # is the count; rounded, as rewards are summed in float
        result["tasks_completed"] = [int(round(r)) for r in returns[:n]]
        result["env_type"] = "franka_kitchen"
    Path(spec["output"]).write_text(json.dumps(result, indent=2))
    return result


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 2 or argv[0] not in ("train", "eval"):
        print("usage: python -m lerobot_normals.study.worker {train,eval} SPEC.json", file=sys.stderr)
        return 2
    spec = json.loads(Path(argv[1]).read_text())
    if argv[0] == "train":
        run_train(spec)
    else:
        run_eval(spec)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
