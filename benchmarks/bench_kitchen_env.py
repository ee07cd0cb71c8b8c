"""Franka Kitchen env throughput: env steps/s with RGB + depth against its render and physics parts.

Same run, same process, 128 px by default, DynaMo's camera, the ``fast`` profile, skybox off:

- physics alone: gymnasium-robotics' ``KitchenEnv.step`` (40 substeps of 2 ms), no rendering;
- renders/s: two passes as ``mujoco.Renderer`` does them (a colour render, then a depth render; the
  baseline the research note measured), and ``CameraRenderer``'s one pass (both buffers of one draw);
- the colour draw with the robot's visual meshes hidden (a diagnostic: where the draw's time goes);
- env steps/s of ``FrankaKitchenEnv`` (physics + one-pass RGB + depth), then with its normals too,
  then with the robot's meshes in 10 mm cells (``robot_mesh_cell_mm=10``), and through LeRobot's ``make_env`` (the vector env ``lerobot-eval`` steps), with the env
  preprocessor applied to each observation.

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_kitchen_env.py --steps 40
"""

from __future__ import annotations

import argparse
import os
import time

import mujoco
import numpy as np

_CPU: dict[str, float] = {}  # the same figures per CPU-second of this process (all its threads)


def _rate(fn, n: int, key: str | None = None) -> float:
    """Calls per wall-clock second; with ``key``, also per CPU-second of this process into ``_CPU``."""
    fn()  # warm-up
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        fn()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if key is not None:
        _CPU[key] = n / cpu
    return n / wall


def measure(steps: int, image_size: int) -> dict[str, float]:
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv

    from lerobot_normals.envs.franka_kitchen.camera import free_camera
    from lerobot_normals.envs.franka_kitchen.gym_env import FrankaKitchenEnv
    from lerobot_normals.envs.rendering import CameraRenderer

    out: dict[str, float] = {}
    zero = np.zeros(9)
    kitchen = KitchenEnv()
    kitchen.reset(seed=0)
    m, d = kitchen.model, kitchen.data
    out["physics"] = _rate(lambda: kitchen.step(zero), steps, "physics")

    # the research note's path: mujoco.Renderer, one colour render and one depth render per frame
    m.vis.quality.shadowsize = 0
    m.vis.quality.offsamples = 0
    two = mujoco.Renderer(m, image_size, image_size)
    for flag in (
        mujoco.mjtRndFlag.mjRND_SHADOW,
        mujoco.mjtRndFlag.mjRND_REFLECTION,
        mujoco.mjtRndFlag.mjRND_SKYBOX,
    ):
        two.scene.flags[flag] = 0
    cam = free_camera()

    def two_passes() -> None:
        two.update_scene(d, camera=cam)
        two.render()
        two.enable_depth_rendering()
        two.render()
        two.disable_depth_rendering()

    def colour_only() -> None:
        two.update_scene(d, camera=cam)
        two.render()

    out["render_two_pass"] = _rate(two_passes, steps, "render_two_pass")
    out["render_colour"] = _rate(colour_only, steps, "render_colour")
    one = CameraRenderer(m, cam, image_size, image_size, skybox=False)
    out["render_one_pass"] = _rate(lambda: one.render(d), steps, "render_one_pass")
    robot = [
        g for g in range(m.ngeom) if m.geom_group[g] == 0 and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
    ]
    out["robot_triangles"] = float(sum(m.mesh_facenum[m.geom_dataid[g]] for g in robot))
    out["all_triangles"] = float(m.nmeshface)
    alpha = m.geom_rgba[robot, 3].copy()
    m.geom_rgba[robot, 3] = 0.0  # hidden (MuJoCo skips fully transparent geoms)
    out["render_colour_no_robot"] = _rate(colour_only, steps, "render_colour_no_robot")
    m.geom_rgba[robot, 3] = alpha
    one.close()
    two.close()
    kitchen.close()

    for normals in (False, True):
        env = FrankaKitchenEnv(image_size=image_size, depth=True, normals=normals)
        env.reset(seed=0)
        key = f"env_normals_{normals}"
        out[key] = _rate(lambda e=env: e.step(zero), steps, key)
        env.close()
    env = FrankaKitchenEnv(image_size=image_size, depth=True, normals=False, robot_mesh_cell_mm=10.0)
    env.reset(seed=0)
    out["robot_triangles_coarse"] = float(env.robot_triangles[1])
    out["render_one_pass_coarse"] = _rate(
        lambda: env.renderer.render(env.data), steps, "render_one_pass_coarse"
    )
    out["env_coarse"] = _rate(lambda: env.step(zero), steps, "env_coarse")
    env.close()

    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import preprocess_observation

    from lerobot_normals.envs.configs import FrankaKitchenEnvConfig

    cfg = FrankaKitchenEnvConfig(image_size=image_size, depth=True, normals=False)
    vec = make_env(cfg, n_envs=1, use_async_envs=False)["franka_kitchen"][0]
    pre, _ = cfg.get_env_processors()
    vec.reset(seed=[0])
    action = np.zeros((1, 9), dtype=np.float32)
    out["make_env"] = _rate(lambda: pre(preprocess_observation(vec.step(action)[0])), steps, "make_env")
    vec.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--image-size", type=int, default=128)
    args = parser.parse_args()
    load = os.getloadavg()[0]
    r = measure(args.steps, args.image_size)
    n = args.image_size
    print(f"Franka Kitchen at {n} px, {args.steps} steps each, load average {load:.2f} at the start")
    print(f"physics alone (KitchenEnv.step): {r['physics']:.1f} steps/s")
    print(
        f"renders/s: RGB + depth in two passes (mujoco.Renderer) {r['render_two_pass']:.1f}; "
        f"one pass (CameraRenderer) {r['render_one_pass']:.1f} "
        f"= {r['render_one_pass'] / r['render_two_pass']:.2f}x; RGB alone {r['render_colour']:.1f}"
    )
    print(
        f"colour draw with the robot's {r['robot_triangles']:.0f} of {r['all_triangles']:.0f} triangles hidden: "
        f"{r['render_colour_no_robot']:.1f}/s = {r['render_colour_no_robot'] / r['render_colour']:.1f}x"
    )
    base = 1.0 / (1.0 / r["physics"] + 1.0 / r["render_two_pass"])
    print(f"two-pass step predicted from its parts (physics + two passes): {base:.1f} steps/s")
    for normals in (False, True):
        rate = r[f"env_normals_{normals}"]
        print(
            f"FrankaKitchenEnv steps/s, RGB + depth{' + normals' if normals else ''}: {rate:.1f} "
            f"= {rate / base:.2f}x the two-pass step, {rate / r['render_one_pass']:.2f} of its render rate"
        )
    print(
        f"robot meshes in 10 mm cells ({r['robot_triangles_coarse']:.0f} triangles): one pass "
        f"{r['render_one_pass_coarse']:.1f}/s = {r['render_one_pass_coarse'] / r['render_one_pass']:.2f}x; "
        f"env RGB + depth {r['env_coarse']:.1f} steps/s = {r['env_coarse'] / base:.2f}x the two-pass step"
    )
    print(f"make_env (SyncVectorEnv) + env preprocessor, RGB + depth: {r['make_env']:.1f} steps/s")
    c = _CPU
    print(
        "per CPU-second of this process (what an idle core would give): "
        f"physics {c['physics']:.1f}, two passes {c['render_two_pass']:.1f}, one pass {c['render_one_pass']:.1f}, "
        f"env RGB + depth {c['env_normals_False']:.1f}, + normals {c['env_normals_True']:.1f}, "
        f"coarse robot: one pass {c['render_one_pass_coarse']:.1f}, env {c['env_coarse']:.1f}, "
        f"make_env {c['make_env']:.1f}"
    )
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
