"""Annotation throughput: `lerobot-normals annotate` vs a naive one-frame-at-a-time loop.

Both read the same LeRobot v3 dataset (128x128 RGB + float32 depth image features, rendered from
the reference scene), estimate normals with the `depth` estimator on the CPU, encode them as PNG and
write a new dataset. The naive loop is the obvious route: `dataset[i]` -> estimate one frame ->
`add_frame` into `LeRobotDataset.create(...)` -> `save_episode` -> `finalize`.

    .venv/bin/python benchmarks/bench_annotate.py [--frames 1000] [--episodes 10]

Targets: >= 500 frames/s end to end and >= 5x the naive loop. DSINE latency needs its weights
(non-commercial, downloaded at run time); it is measured only when they are in the torch.hub cache.

With the ``[ray]`` extra installed, the same run adds ``--executor=ray`` on a local Ray cluster
(``--ray_workers`` actors, one CPU each) beside the local executor, on the same source, and prints its
overhead per block (a block is one data file; one per episode unless ``--single_file``): (ray - local) / blocks, where ray's
time excludes starting the cluster (printed apart) but includes starting the actors, which is what a
job pays. ``--no_ray`` skips it.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

SIZE, FOVY = 128, 60.0


def build_source(root: Path, frames: int, episodes: int, files_mb: float | None = None) -> None:
    from lerobot.datasets import LeRobotDataset

    from lerobot_normals.envs.reference_scene import ReferenceScene

    scene = ReferenceScene(SIZE, SIZE)
    cid = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_CAMERA, "front")
    base = scene.model.cam_pos[cid].copy()
    views = []
    for i in range(25):  # 25 distinct views, cycled (rendering is not what we measure)
        scene.model.cam_pos[cid] = base + np.array([0.02 * i, 0.0, 0.01 * i])
        mujoco.mj_forward(scene.model, scene.data)
        views.append(scene.render("front"))
    scene.close()
    features = {
        "observation.images.front": {
            "dtype": "image",
            "shape": (SIZE, SIZE, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.images.front_depth": {
            "dtype": "image",
            "shape": (SIZE, SIZE, 1),
            "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True},
        },
        "observation.state": {"dtype": "float32", "shape": (6,), "names": None},
        "action": {"dtype": "float32", "shape": (6,), "names": None},
    }
    kwargs = {} if files_mb is None else {"data_files_size_in_mb": files_mb}
    ds = LeRobotDataset.create(
        "bench/src", fps=30, features=features, root=root, use_videos=False, image_writer_threads=2, **kwargs
    )
    per = frames // episodes
    for ep in range(episodes):
        for i in range(per):
            v = views[(ep * per + i) % len(views)]
            ds.add_frame(
                {
                    "observation.images.front": v.rgb,
                    "observation.images.front_depth": v.depth[..., None].astype(np.float32),
                    "observation.state": np.zeros(6, np.float32),
                    "action": np.zeros(6, np.float32),
                    "task": "bench",
                }
            )
        ds.save_episode()
    ds.finalize()


def run_annotate(src: Path, out: Path, batch_size: int, validate: bool, **executor) -> float:
    from lerobot_normals.datasets.annotate import AnnotateOptions, annotate

    cfg = AnnotateOptions(
        root=str(src),
        repo_id="bench/src",
        output_root=str(out),
        estimator="depth",
        camera="front",
        fovy_deg=FOVY,
        batch_size=batch_size,
        skip_validation=not validate,
        **executor,
    )
    t0 = time.perf_counter()
    annotate(cfg)
    return time.perf_counter() - t0


def run_naive(src: Path, out: Path, episodes: list[int]) -> tuple[float, int]:
    """One frame at a time through LeRobot's public read/write API (on a subset of episodes: it is slow)."""
    from lerobot.datasets import LeRobotDataset

    from lerobot_normals.normals import encode_normals, make_estimator
    from lerobot_normals.normals.geometry import intrinsics_from_fovy

    t0 = time.perf_counter()
    source = LeRobotDataset("bench/src", root=src, depth_output_unit="m", episodes=episodes)
    features = dict(source.meta.features)
    features = {
        k: v
        for k, v in features.items()
        if k not in ("timestamp", "frame_index", "episode_index", "index", "task_index")
    }
    features["observation.normal"] = {
        "dtype": "image",
        "shape": (SIZE, SIZE, 3),
        "names": ["height", "width", "channels"],
    }
    dst = LeRobotDataset.create("bench/naive", fps=source.fps, features=features, root=out, use_videos=False)
    est = make_estimator("depth")
    K = intrinsics_from_fovy(SIZE, SIZE, FOVY)
    current = None
    for i in range(len(source)):
        item = source[i]
        ep = int(item["episode_index"])
        if current is not None and ep != current:
            dst.save_episode()
        current = ep
        n, valid = est(None, item["observation.images.front_depth"][None], K)
        q = encode_normals(n, valid)[0].permute(1, 2, 0).numpy()
        frame = {k: item[k] for k in features if k != "observation.normal"}
        frame["observation.images.front"] = (
            (item["observation.images.front"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        )
        frame["observation.images.front_depth"] = (
            item["observation.images.front_depth"].permute(1, 2, 0).numpy()
        )
        frame["observation.normal"] = q
        frame["task"] = item["task"]
        dst.add_frame(frame)
    dst.save_episode()
    dst.finalize()
    return time.perf_counter() - t0, len(source)


def dsine_latency() -> None:
    hub = Path(torch.hub.get_dir())
    if not (hub / "checkpoints" / "dsine.pt").is_file():
        print(f"DSINE latency: not measured - weights absent ({hub}/checkpoints/dsine.pt; no network here)")
        return
    from lerobot_normals.normals import make_estimator

    est = make_estimator("dsine", device="cpu")
    x = torch.rand(1, 3, SIZE, SIZE)
    est(x)
    t0 = time.perf_counter()
    for _ in range(5):
        est(x)
    print(
        f"DSINE latency (CPU, {SIZE}x{SIZE}, batch 1): {(time.perf_counter() - t0) / 5 * 1000:.1f} ms/frame"
    )


def ray_row(src: Path, tmp: Path, n: int, blocks: int, t_local: float, args: argparse.Namespace) -> None:
    """``--executor=ray`` on a local cluster, on the same source, against the local run ``t_local``."""
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        print("--executor=ray: not measured - Ray is not installed (pip install -e '.[ray]')")
        return
    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=args.ray_workers, include_dashboard=False, log_to_driver=False, logging_level="warning")
    t_init = time.perf_counter() - t0
    try:
        executor = {"executor": "ray", "num_workers": args.ray_workers}
        t_ray = run_annotate(src, tmp / "ray", args.batch_size, validate=True, **executor)
    finally:
        ray.shutdown()
    same = _tree(tmp / "ray") == _tree(tmp / "batched")
    print(
        f"lerobot-normals annotate --executor=ray ({args.ray_workers} workers, local cluster, incl. validation): "
        f"{n / t_ray:8.0f} frames/s ({t_ray:.2f} s; cluster start {t_init:.1f} s not included)"
    )
    print(
        f"ray overhead per block ({blocks} blocks of ~{n // blocks} frames): {(t_ray - t_local) / blocks * 1000:.0f} ms; "
        f"ratio (ray / local): {t_local / t_ray:.2f}x; output byte-identical to local: {same}"
    )


def _tree(root: Path) -> dict[str, bytes]:
    import hashlib

    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).digest()
        for p in root.rglob("*")
        if p.is_file()
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--batch_size", type=int, default=64)
    parser.add_argument(
        "--naive_episodes", type=int, default=2, help="episodes the (slow) naive loop processes"
    )
    parser.add_argument(
        "--single_file",
        action="store_true",
        help="LeRobot's default file size (one block) over one file per episode",
    )
    parser.add_argument("--ray_workers", type=int, default=2)
    parser.add_argument("--no_ray", action="store_true", help="skip the --executor=ray row")
    args = parser.parse_args()
    torch.set_num_threads(max(1, os.cpu_count() or 1))
    tmp = Path(tempfile.mkdtemp(prefix="bench_annotate_"))
    try:
        src = tmp / "src"
        build_source(src, args.frames, args.episodes, files_mb=None if args.single_file else 1e-6)
        n = args.frames // args.episodes * args.episodes
        blocks = len(list((src / "data").glob("*/*.parquet")))
        run_annotate(src, tmp / "warmup", args.batch_size, validate=True)  # imports and caches, not timed
        t_full = run_annotate(src, tmp / "batched", args.batch_size, validate=True)
        t_core = run_annotate(src, tmp / "batched_noval", args.batch_size, validate=False)
        t_naive, n_naive = run_naive(src, tmp / "naive", list(range(min(args.naive_episodes, args.episodes))))
        print(
            f"\n=== annotate throughput, depth estimator, {SIZE}x{SIZE}, {n} frames, CPU ({os.cpu_count()} cores) ==="
        )
        print(
            f"lerobot-normals annotate (batch {args.batch_size}, incl. validation): {n / t_full:8.0f} frames/s ({t_full:.2f} s)"
        )
        print(
            f"lerobot-normals annotate (batch {args.batch_size}, no validation):    {n / t_core:8.0f} frames/s ({t_core:.2f} s)"
        )
        naive_fps = n_naive / t_naive
        print(
            f"naive one-frame-at-a-time loop (LeRobot add_frame):       {naive_fps:8.0f} frames/s ({t_naive:.2f} s for {n_naive} frames)"
        )
        print(f"ratio (annotate incl. validation / naive): {n / t_full / naive_fps:.1f}x")
        print(f"ratio (annotate without validation / naive): {n / t_core / naive_fps:.1f}x")
        if not args.no_ray:
            ray_row(src, tmp, n, blocks, t_full, args)
        print(f"load average: {os.getloadavg()[0]:.1f}")
        dsine_latency()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
