"""Scripted kitchen expert: success per task and for task chains, over seeds (physics only, no images).

Each episode is gymnasium-robotics' kitchen with all 7 tasks scored, as ``FrankaKitchenEnv`` runs it
(reward = completions, 280 steps). A seed changes only the env's observation noise, which enters the
position targets (the start state is fixed), so seeds test robustness to that noise, not to placement.

    .venv/bin/python benchmarks/bench_kitchen_expert.py --seeds 5

``--sampled N`` measures instead what ``generate --env=franka_kitchen`` depends on: the fraction of N
sampled 4-task orders (``demos.sample_order``, seeds 0..N-1, uniform over the 840 orders of the
expert's 7 tasks, :data:`EXPERT_TASKS`; 6 tasks and 360 orders before the hinge cabinet joined them)
that the expert completes within 280 steps, with the generator's DART noise on the executed action
(``--noise_std``, the generator's default 0.1; 0 for the clean expert), per order and per task position
where the chains that failed stopped. ``--tasks`` samples from other primitives instead (``all``: the 7
of :data:`PRIMITIVES`, the same orders as the default now; a comma-separated list, e.g. the 6 without
the hinge cabinet for the orders the generator sampled before) and ``--k`` sets the order's length (1:
each attempt one task, alone).

    .venv/bin/python benchmarks/bench_kitchen_expert.py --sampled 40 --noise_std 0.1
    .venv/bin/python benchmarks/bench_kitchen_expert.py --sampled 60 --first_seed 40   # seeds 40-99
    .venv/bin/python benchmarks/bench_kitchen_expert.py --sampled 100 --tasks all      # = the default
    .venv/bin/python benchmarks/bench_kitchen_expert.py --sampled 100 --first_seed 100 \
        --tasks "kettle,slide cabinet,light switch,bottom burner,top burner,microwave"  # the 6 of before
    .venv/bin/python benchmarks/bench_kitchen_expert.py --sampled 100 --tasks "hinge cabinet" --k 1
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from lerobot_normals.envs.franka_kitchen import DEFAULT_EPISODE_STEPS, TASK_NAMES
from lerobot_normals.envs.franka_kitchen.expert import EXPERT_TASKS, PRIMITIVES, KitchenExpert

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


def sampled_chains(
    n: int, noise_std: float, first: int = 0, tasks: tuple[str, ...] = EXPERT_TASKS, k: int = 4
) -> None:
    """Chain rate over the sampled ``k``-task orders (from ``tasks``) of seeds ``first``..``first + n - 1``,
    as the generator's phase 1 runs them, with its 95% Wilson interval."""
    from lerobot_normals.envs.franka_kitchen.demos import rollout, sample_order
    from lerobot_normals.envs.franka_kitchen.gym_env import make_kitchen
    from lerobot_normals.study.stats import wilson_interval

    kitchen = make_kitchen()
    wins, steps, failed = 0, [], []
    t0 = time.perf_counter()
    for seed in range(first, first + n):
        order = sample_order(seed, tasks, k)
        episode, ok = rollout(kitchen, order, seed, noise_std=noise_std)
        wins += ok
        steps.append(len(episode))
        if not ok:
            done = sum(t in episode.completed for t in order)
            failed.append(f"seed {seed} {' -> '.join(order)}: {done}/{k} in {len(episode)} steps")
    kitchen.close()
    dt = time.perf_counter() - t0
    lo, hi = wilson_interval(wins, n)
    print(
        f"sampled {k}-task chains of {list(tasks)} (seeds {first}-{first + n - 1}), noise_std {noise_std}: "
        f"{wins}/{n} = {wins / n:.2f} [{lo:.2f}, {hi:.2f}] complete all {k}; "
        f"steps mean {np.mean(steps):.0f} (max {max(steps)}); {sum(steps) / dt:.0f} physics steps/s "
        f"incl. the expert ({dt:.0f} s)"
    )
    for line in failed:
        print(f"  failed: {line}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--sampled", type=int, default=0, help="measure N sampled 4-task orders instead")
    parser.add_argument("--first_seed", type=int, default=0, help="the first of the --sampled seeds")
    parser.add_argument("--noise_std", type=float, default=0.1)
    parser.add_argument(
        "--tasks", default="", help="--sampled from these (comma-separated, or 'all'); default EXPERT_TASKS"
    )
    parser.add_argument("--k", type=int, default=4, help="tasks per --sampled order")
    args = parser.parse_args()
    if args.sampled:
        if args.tasks == "all":
            tasks = tuple(PRIMITIVES)
        else:
            tasks = tuple(t.strip() for t in args.tasks.split(",") if t.strip()) or EXPERT_TASKS
        unknown = [t for t in tasks if t not in PRIMITIVES]
        if unknown or not 1 <= args.k <= len(tasks):
            parser.error(f"--tasks: no primitive for {unknown}" if unknown else f"--k: 1 to {len(tasks)}")
        print(f"load average {os.getloadavg()[0]:.2f}")
        sampled_chains(args.sampled, args.noise_std, args.first_seed, tasks, args.k)
        print(f"load average {os.getloadavg()[0]:.2f}")
        return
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
