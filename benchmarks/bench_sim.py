"""Sim suite throughput and expert success.

Prints env steps/s (one 1/6 s control period incl. physics sub-steps, IK, 128x128 fisheye RGB + depth)
for the ``fast`` and ``default`` render profiles in the same run, their ratio, and the scripted
expert's success rate per task over ``--seeds`` resets (with the demo noise that ``generate`` uses).

Then the step's cost against its own render (issue 18's target: the env step through LeRobot's
``make_env`` at >= 0.8 of the rate of its offscreen RGB + depth render), per ``--sizes``: renders/s of
the env's own wrist camera (the default pass: one in the fast profile), env steps/s through
``make_env`` with and without the env's normals, and the physics-and-IK part alone (``apply_action``).
The env is driven by the scripted expert (so the contact-rich insertion is in the mix, resets after
success), and only ``env.step`` is timed (not the expert). A step that ends an episode also runs
LeRobot's autoreset (``SAME_STEP``: a full reset, IK to the start pose included); those are left out
of the steps/s and printed apart, in seconds. Renders and steps alternate in ``--blocks`` blocks so
that a change of load on the shared machine hits both alike.

``--against TREE`` measures the same in the source tree TREE (a directory holding ``lerobot_normals``,
e.g. ``git archive <commit> lerobot_normals | tar -x -C TREE``), alternating child processes of the
two trees ``--rounds`` times in one invocation: before/after under the same load.

    .venv/bin/python benchmarks/bench_sim.py --seeds 100 --steps 200
    .venv/bin/python benchmarks/bench_sim.py --steps-only --against /tmp/base --rounds 2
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


def _vector_env(image_size: int, normals: bool):
    from lerobot.envs.factory import make_env

    import lerobot_normals
    from lerobot_normals.envs.configs import XArmInsertionEnvConfig

    lerobot_normals.register_all()
    cfg = XArmInsertionEnvConfig(image_size=image_size, normals=normals)
    return next(iter(next(iter(make_env(cfg, n_envs=1, use_async_envs=False).values())).values()))


def render_and_step_rates(steps: int, image_size: int = 128, blocks: int = 4) -> dict[str, float]:
    """Per second, same run: the env's wrist renders, physics + IK alone, and make_env steps (expert-driven)."""
    out: dict[str, float] = {}
    per = max(1, steps // blocks)
    for normals in (False, True):
        env = _vector_env(image_size, normals)
        sim = env.envs[0].unwrapped.sim
        seed = 0
        env.reset(seed=seed)
        sim.renderer.render(sim.data)
        t_render = t_step = t_end = 0.0
        n_steps = n_end = 0
        for _ in range(blocks):
            t0 = time.perf_counter()
            for _ in range(per):
                sim.renderer.render(sim.data)
            t_render += time.perf_counter() - t0
            for _ in range(per):
                action = sim.expert_action().astype(np.float32)[None]
                t0 = time.perf_counter()
                _, _, terminated, truncated, _ = env.step(action)
                dt = time.perf_counter() - t0
                if terminated.any() or truncated.any():  # LeRobot's SAME_STEP autoreset ran inside this step
                    t_end, n_end = t_end + dt, n_end + 1
                    seed += 1
                    env.reset(seed=seed)
                else:
                    t_step, n_steps = t_step + dt, n_steps + 1
        out[f"render_normals_{normals}"] = blocks * per / t_render
        out[f"env_normals_{normals}"] = n_steps / t_step
        out[f"end_step_s_normals_{normals}"] = t_end / n_end if n_end else float("nan")
        env.close()
    import mujoco

    from lerobot_normals.envs.xarm_insertion import sim as sim_module

    mj_time = [0.0]

    class _TimedMujoco:  # the sim module's ``mujoco`` with mj_step timed: MuJoCo's own C physics
        def __getattr__(self, name):
            return getattr(mujoco, name)

        @staticmethod
        def mj_step(*args):
            t0 = time.perf_counter()
            mujoco.mj_step(*args)
            mj_time[0] += time.perf_counter() - t0

    with XArmInsertionSim("plug_in_socket", image_size=image_size) as sim:
        sim.reset(seed=0)
        t_phys = 0.0
        sim_module.mujoco = _TimedMujoco()
        try:
            for k in range(blocks * per):
                action = sim.expert_action()
                t0 = time.perf_counter()
                sim.apply_action(action)
                t_phys += time.perf_counter() - t0
                if sim.is_success():
                    sim.reset(seed=k)
        finally:
            sim_module.mujoco = mujoco
        out["physics"] = blocks * per / t_phys
        out["mj_step_ms"] = 1000 * mj_time[0] / (blocks * per)
    return out


def _print_rates(size: int, r: dict[str, float], label: str = "") -> None:
    tag = f"[{label}] " if label else ""
    print(
        f"{tag}{size} px: renders/s (wrist RGB + depth, the env's own renderer) {r['render_normals_False']:.1f}; "
        f"physics + IK alone {r['physics']:.1f}/s ({1000 / r['physics']:.1f} ms, of which MuJoCo's mj_step "
        f"{r['mj_step_ms']:.1f} ms: the step/render ratio cannot pass "
        f"{1 / (1 + r['mj_step_ms'] * r['render_normals_False'] / 1000):.2f} while physics is unchanged)"
    )
    for normals in (False, True):
        rate, render = r[f"env_normals_{normals}"], r[f"render_normals_{normals}"]
        state = "on " if normals else "off"
        print(
            f"{tag}{size} px: make_env steps/s, env normals {state}: {rate:.1f} = {rate / render:.2f} of the "
            f"render rate ({render:.1f}/s in its blocks); a step ending an episode (+ autoreset) "
            f"{r[f'end_step_s_normals_{normals}']:.2f} s"
        )


def _against(args: argparse.Namespace) -> None:
    """Alternate child processes of this tree and ``--against``'s, the same measurement in each."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    trees = {"this": str(Path(__file__).resolve().parents[1]), "against": str(Path(args.against).resolve())}
    if not (Path(trees["against"]) / "lerobot_normals").is_dir():
        raise SystemExit(
            f"--against: {trees['against']} holds no lerobot_normals package; pass a source tree"
        )
    print(f"this tree: {trees['this']}; against: {trees['against']}")
    print(f"load average at start: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    results: dict[str, list[dict]] = {name: [] for name in trees}
    for round_ in range(args.rounds):
        for name, tree in trees.items() if round_ % 2 == 0 else reversed(trees.items()):
            env = dict(os.environ, PYTHONPATH=tree)
            cmd = [
                sys.executable,
                __file__,
                "--child-json",
                "--steps",
                str(args.steps),
                "--blocks",
                str(args.blocks),
            ]
            cmd += ["--sizes", *map(str, args.sizes)]
            line = subprocess.run(
                cmd, env=env, check=True, capture_output=True, text=True
            ).stdout.splitlines()[-1]
            res = json.loads(line)
            results[name].append(res)
            for size in args.sizes:
                _print_rates(size, res[str(size)], f"{name}, round {round_ + 1}")
    print(f"load average at end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    for size in args.sizes:
        for normals in (False, True):
            key = f"env_normals_{normals}"
            ratios = {
                name: [r[str(size)][key] / r[str(size)][f"render_normals_{normals}"] for r in rs]
                for name, rs in results.items()
            }
            state = "on " if normals else "off"
            print(
                f"{size} px, env normals {state}: step/render ratio this "
                + ", ".join(f"{v:.2f}" for v in ratios["this"])
                + " against "
                + ", ".join(f"{v:.2f}" for v in ratios["against"])
                + "; steps/s this/against "
                + ", ".join(
                    f"{a[str(size)][key] / b[str(size)][key]:.2f}x"
                    for a, b in zip(results["this"], results["against"], strict=True)
                )
            )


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
    parser.add_argument("--steps-only", action="store_true", help="only the step-against-render rows")
    parser.add_argument("--sizes", type=int, nargs="+", default=[128], help="image sizes of those rows")
    parser.add_argument("--blocks", type=int, default=4)
    parser.add_argument("--against", help="a source tree to measure the same rows in, alternating")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--child-json", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child_json:
        import json

        print(json.dumps({str(n): render_and_step_rates(args.steps, n, args.blocks) for n in args.sizes}))
        return
    if args.against:
        _against(args)
        return
    if not args.steps_only:
        fast = steps_per_second("fast", args.steps)
        default = steps_per_second("default", max(20, args.steps // 4))
        print(
            f"env steps/s at 128x128 (RGB + depth): fast {fast:.1f}, default {default:.1f}, ratio {fast / default:.1f}x"
        )
    for size in args.sizes:
        _print_rates(size, render_and_step_rates(max(30, args.steps // 2), size, args.blocks))
    if args.skip_success or args.steps_only:
        return
    for task in TASK_NAMES:
        rate, length = expert_success(task, args.seeds, args.noise)
        print(
            f"expert success {task}: {rate * 100:.1f}% over {args.seeds} seeds (noise {args.noise}), mean {length:.1f} steps"
        )


if __name__ == "__main__":
    main()
