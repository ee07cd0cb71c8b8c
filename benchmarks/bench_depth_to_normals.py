"""Speed and accuracy of depth_to_normals beside kornia.geometry.depth_to_normals, in the same run.

    .venv/bin/python benchmarks/bench_depth_to_normals.py [--seconds 2]

Prints frames/s at 128x128 and 224x224, batch 1 and 64, on the CPU, for the default (fused native
kernel) and the torch implementation, beside kornia, with the ratios; then the accuracy of ours and
kornia's on the rendered reference scene (interior pixels and pixels near depth edges). Last, the
fisheye rows: the sim's 100-degree equidistant wrist camera through the ray-map path
(``camera_model="equidistant"``) beside the pinhole path on the same depth, in the same run, and the
accuracy of both against the pinhole render's normals on interior pixels.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import kornia
import torch

from lerobot_normals.envs.reference_scene import ReferenceScene
from lerobot_normals.normals import _native, depth_to_normals, intrinsics_from_fovy, normal_error_stats


def frames_per_second(fn, batch: int, seconds: float) -> float:
    fn()
    best = 0.0
    for _ in range(3):  # best of three windows: the machine is shared and noisy
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds / 3:
            fn()
            n += 1
        best = max(best, n * batch / (time.perf_counter() - start))
    return best


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=2.0)
    args = parser.parse_args()
    load = os.getloadavg()[0]
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, load average {load:.1f}, torch {torch.__version__}"
    )

    default_threads = torch.get_num_threads()
    print("\nspeed (frames/s, CPU; OpenMP with 2 threads suffers badly when the machine is shared, so both)")
    reason = _native.unavailable_reason()
    print(
        "native kernel: "
        + ("built" if reason is None else f"UNAVAILABLE ({reason}); 'native' column is torch")
    )
    print(
        f"{'threads':>8}{'size':>6}{'batch':>7}{'native':>10}{'torch':>10}{'kornia':>10}{'nat/kornia':>12}{'nat/torch':>11}"
    )
    for threads in sorted({1, default_threads}):
        torch.set_num_threads(threads)
        for size in (128, 224):
            scene = ReferenceScene(size, size)
            view = scene.render("front")
            scene.close()
            for batch in (1, 64):
                depth = torch.from_numpy(view.depth)[None, None].repeat(batch, 1, 1, 1)
                K = intrinsics_from_fovy(size, size, 60.0).expand(batch, 3, 3)
                ours = frames_per_second(lambda d=depth, k=K: depth_to_normals(d, k), batch, args.seconds)
                eager = frames_per_second(
                    lambda d=depth, k=K: depth_to_normals(d, k, backend="torch"), batch, args.seconds
                )
                theirs = frames_per_second(
                    lambda d=depth, k=K: kornia.geometry.depth.depth_to_normals(d, k), batch, args.seconds
                )
                print(
                    f"{threads:>8}{size:>6}{batch:>7}{ours:>10.0f}{eager:>10.0f}{theirs:>10.0f}"
                    f"{ours / theirs:>11.1f}x{ours / eager:>10.1f}x"
                )
    torch.set_num_threads(default_threads)
    scene = ReferenceScene(224, 224)

    print(
        "\naccuracy on the reference scene, 224x224 (degrees; edges = within 2 px of a silhouette or crease)"
    )
    print(
        f"{'camera':<9}{'ours interior':>14}{'kornia interior':>16}{'ours edges':>12}{'kornia edges':>14}{'ratio':>7}"
    )
    for camera in scene.cameras:
        view = scene.render(camera)
        depth = torch.from_numpy(view.depth)[None, None]
        K = torch.from_numpy(view.intrinsics).float()[None]
        gt = torch.from_numpy(view.normals)[None]
        truth, edges = torch.from_numpy(view.valid), torch.from_numpy(view.edge_mask())
        ours, valid = depth_to_normals(depth, K)
        theirs = -kornia.geometry.depth.depth_to_normals(depth, K)  # kornia's normals face away
        keep = valid[0, 0]
        oi = normal_error_stats(ours, gt, (truth & ~edges & keep)[None])["mean"]
        ki = normal_error_stats(theirs, gt, (truth & ~edges)[None])["mean"]
        oe = normal_error_stats(ours, gt, (truth & edges & keep)[None])["mean"]
        ke = normal_error_stats(theirs, gt, (truth & edges)[None])["mean"]
        print(f"{camera:<9}{oi:>14.3f}{ki:>16.3f}{oe:>12.2f}{ke:>14.2f}{ke / oe:>6.1f}x")
    scene.close()
    fisheye(args.seconds)


def fisheye(seconds: float) -> None:
    import numpy as np

    from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim

    print(
        "\nfisheye (the sim's equidistant wrist camera): frames/s, ray-map path vs the pinhole path, same depth"
    )
    print(f"{'size':>6}{'batch':>7}{'fisheye':>10}{'pinhole':>10}{'fish/pin':>10}{'fish torch':>12}")
    accuracy = {}
    for size in (64, 128):
        sim = XArmInsertionSim("plug_in_socket", image_size=size)
        depths, errors = [], {"equidistant": [], "pinhole": []}
        for seed in (1, 2, 3):
            obs = sim.reset(seed=seed)
            ref, ref_valid = sim.normals()
            seg = sim.fisheye.remap_nearest(sim._render(segmentation=True).segmentation).astype(np.float32)
            import cv2

            box = np.ones((3, 3), np.uint8)
            inside = (cv2.dilate(seg, box) == seg) & (cv2.erode(seg, box) == seg)
            inside &= cv2.erode(ref_valid.astype(np.uint8), box).astype(bool)
            depth = torch.from_numpy(obs["wrist_depth"][..., 0])[None, None]
            depths.append(depth)
            K = torch.from_numpy(sim.intrinsics).float()
            for model in errors:
                n, v = depth_to_normals(depth, K, camera_model=model)
                keep = inside & v[0, 0].numpy()
                dot = np.einsum("hwc,hwc->hw", n[0].permute(1, 2, 0).numpy(), ref)[keep]
                errors[model].append(np.degrees(np.arccos(np.clip(dot, -1, 1))))
        accuracy[size] = {m: float(np.concatenate(e).mean()) for m, e in errors.items()}
        sim.close()
        for batch in (1, 64):
            d = torch.cat(depths).repeat(-(-batch // 3), 1, 1, 1)[:batch].contiguous()
            fish = frames_per_second(
                lambda d=d, K=K: depth_to_normals(d, K, camera_model="equidistant"), batch, seconds
            )
            pin = frames_per_second(lambda d=d, K=K: depth_to_normals(d, K), batch, seconds)
            eager = frames_per_second(
                lambda d=d, K=K: depth_to_normals(d, K, camera_model="equidistant", backend="torch"),
                batch,
                seconds,
            )
            print(f"{size:>6}{batch:>7}{fish:>10.0f}{pin:>10.0f}{fish / pin:>9.2f}x{eager:>12.0f}")
    print("\nfisheye accuracy: mean interior error (deg) against the pinhole render's normals, 3 views")
    print(f"{'size':>6}{'equidistant model':>19}{'pinhole back-projection':>25}")
    for size, acc in accuracy.items():
        print(f"{size:>6}{acc['equidistant']:>19.3f}{acc['pinhole']:>25.2f}")


if __name__ == "__main__":
    main()
