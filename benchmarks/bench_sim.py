"""Sim suite throughput and expert success.

Prints env steps/s (one 1/6 s control period incl. physics sub-steps, IK, 128x128 fisheye RGB + depth)
for the ``fast`` and ``default`` render profiles in the same run, their ratio, and the scripted
expert's success rate per task over ``--seeds`` resets (with the demo noise that ``generate`` uses).

Then the step's cost against its own render (issue 18's target: the env step through LeRobot's
``make_env`` at >= 0.8 of the rate of its offscreen RGB + depth render): renders/s of the wrist
camera (one pass, the fast profile), env steps/s through ``make_env`` with and without the env's
normals, and the physics-and-IK part alone, in the same run.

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


def render_and_step_rates(steps: int, image_size: int = 128) -> dict[str, float]:
    """Per second, same run: wrist renders (RGB + depth), physics + IK alone, and make_env steps."""
    from lerobot.envs.factory import make_env

    import lerobot_normals
    from lerobot_normals.envs.configs import XArmInsertionEnvConfig

    lerobot_normals.register_all()
    out: dict[str, float] = {}
    with XArmInsertionSim("plug_in_socket", image_size=image_size) as sim:
        sim.reset(seed=0)
        sim.renderer.render(sim.data)
        t0 = time.perf_counter()
        for _ in range(steps):
            sim.renderer.render(sim.data)
        out["render"] = steps / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        for k in range(steps):
            sim.apply_action(sim.expert_action())
            if sim.is_success():
                sim.reset(seed=k)
        out["physics"] = steps / (time.perf_counter() - t0)
    for normals in (False, True):
        cfg = XArmInsertionEnvConfig(image_size=image_size, normals=normals)
        env = next(iter(next(iter(make_env(cfg, n_envs=1, use_async_envs=False).values())).values()))
        env.reset(seed=0)
        action = np.zeros((1, 7), dtype=np.float32)
        action[0, 6] = 1.0  # keep the grasp
        t0 = time.perf_counter()
        for k in range(steps):
            _, _, terminated, truncated, _ = env.step(action)
            if terminated.any() or truncated.any():
                env.reset(seed=k)
        out[f"env_normals_{normals}"] = steps / (time.perf_counter() - t0)
        env.close()
    return out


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
    r = render_and_step_rates(max(30, args.steps // 2))
    print(
        f"renders/s (wrist RGB + depth, one pass): {r['render']:.1f}; physics + IK alone: {r['physics']:.1f}/s"
    )
    for normals in (False, True):
        rate = r[f"env_normals_{normals}"]
        state = "on " if normals else "off"
        print(
            f"make_env steps/s, env normals {state}: {rate:.1f} = {rate / r['render']:.2f} of the render rate"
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
