"""Scripted kitchen expert: success per task and for task chains, over seeds (physics only, no images).

Each episode is gymnasium-robotics' kitchen with all 7 tasks scored, as ``FrankaKitchenEnv`` runs it
(reward = completions, 280 steps). A seed changes only the env's observation noise, which enters the
position targets (the start state is fixed), so seeds test robustness to that noise, not to placement.

    .venv/bin/python benchmarks/bench_kitchen_expert.py --seeds 5
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from lerobot_normals.envs.franka_kitchen import DEFAULT_EPISODE_STEPS, TASK_NAMES
from lerobot_normals.envs.franka_kitchen.expert import EXPERT_TASKS, KitchenExpert

CHAINS = (
    ("kettle", "bottom burner", "top burner", "slide cabinet"),
    ("kettle", "bottom burner", "top burner", "light switch"),
    ("bottom burner", "top burner", "light switch", "slide cabinet"),
    ("microwave", "bottom burner", "top burner", "light switch"),
    ("bottom burner", "top burner", "slide cabinet", "light switch"),
    ("microwave", "light switch", "slide cabinet", "bottom burner"),
)


def episode(tasks: tuple[str, ...], seed: int) -> tuple[list[str], float, int]:
    """(tasks completed in order, return, steps until the expert finished or the limit)."""
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv

    env = KitchenEnv(tasks_to_complete=list(TASK_NAMES))
    env.reset(seed=seed)
    expert = KitchenExpert(env.model, env.data, env.robot_env.dt, list(tasks))
    total, steps = 0.0, 0
    while steps < DEFAULT_EPISODE_STEPS and not expert.done:
        _, reward, terminated, _, _ = env.step(expert.action())
        total += reward
        steps += 1
        if terminated:
            break
    done = list(env.episode_task_completions)
    env.close()
    return done, total, steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    t0 = time.perf_counter()
    print(f"load average {os.getloadavg()[0]:.2f}; {args.seeds} seeds each")
    for task in EXPERT_TASKS:
        results = [episode((task,), seed) for seed in range(args.seeds)]
        wins = sum(task in done for done, _, _ in results)
        extra = sorted({t for done, _, _ in results for t in done if t != task})
        steps = np.mean([s for _, _, s in results])
        print(
            f"{task}: {wins}/{args.seeds} (mean {steps:.0f} steps; also completed by the way: {extra or 'none'})"
        )
    for chain in CHAINS:
        results = [episode(chain, seed) for seed in range(args.seeds)]
        got = [sum(t in done for t in chain) for done, _, _ in results]
        ret = [r for _, r, _ in results]
        steps = [s for _, _, s in results]
        print(
            f"chain {' -> '.join(chain)}: chain tasks done per seed {got} of 4, returns {ret}, "
            f"success (>= 4) {sum(r >= 4 for r in ret)}/{args.seeds}, steps {steps}"
        )
    print(f"{time.perf_counter() - t0:.0f} s, load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
