"""Sim suite throughput and expert success.

Prints env steps/s (one 1/6 s control period incl. physics sub-steps, IK, 128x128 fisheye RGB + depth)
for the ``fast`` and ``default`` render profiles in the same run, their ratio, and the scripted
expert's success rate per task over ``--seeds`` resets (with the demo noise that ``generate`` uses).

    .venv/bin/python benchmarks/bench_sim.py --seeds 100 --steps 200
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from lerobot_normals.envs.xarm_insertion import TASK_NAMES
from lerobot_normals.envs.xarm_insertion.experts import add_action_noise, noise_weight
from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim


def steps_per_second(profile: str, steps: int, task: str = "plug_in_socket") -> float:
    with XArmInsertionSim(task, render_profile=profile) as sim:
        sim.reset(seed=0)
        sim.observation()
        t0 = time.perf_counter()
        for k in range(steps):
            sim.apply_action(sim.expert_action())
            sim.observation()
            if sim.is_success():
                sim.reset(seed=k)
        return steps / (time.perf_counter() - t0)


def expert_success(task: str, seeds: int, noise: float) -> tuple[float, float]:
    wins, lengths = 0, []
    with XArmInsertionSim(task) as sim:
        for seed in range(seeds):
            sim.reset(seed=seed)
            rng = np.random.default_rng([seed, 7])
            for k in range(60):
                a = sim.expert_action()
                sim.apply_action(add_action_noise(a, rng, noise * noise_weight(sim)) if noise > 0 else a)
                if sim.is_success():
                    wins += 1
                    lengths.append(k + 1)
                    break
    return wins / seeds, float(np.mean(lengths)) if lengths else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--noise", type=float, default=1.0)
    parser.add_argument("--skip-success", action="store_true")
    args = parser.parse_args()
    fast = steps_per_second("fast", args.steps)
    default = steps_per_second("default", max(20, args.steps // 4))
    print(
        f"env steps/s at 128x128 (RGB + depth): fast {fast:.1f}, default {default:.1f}, ratio {fast / default:.1f}x"
    )
    if args.skip_success:
        return
    for task in TASK_NAMES:
        rate, length = expert_success(task, args.seeds, args.noise)
        print(
            f"expert success {task}: {rate * 100:.1f}% over {args.seeds} seeds (noise {args.noise}), mean {length:.1f} steps"
        )


if __name__ == "__main__":
    main()
