"""`lerobot-normals demo` (what `make demo` runs): the main job on the embedded default.

1. Normals check (seconds): renders the built-in MuJoCo reference scene (floor, walls, a tilted
   panel, a sphere, a box) from each of its cameras, estimates normals from the rendered depth,
   compares them with the exact normals of the geometry, prints the accuracy and writes an
   RGB | estimated | exact picture.
2. The small but real study (``--study=true``, the default; about 5 min on an idle 2-core CPU):
   the `demo` preset of `lerobot-normals study` (plug_in_socket, rgb vs late fusion, green-screen
   augmentation, evaluated on held-out appearances), written under ``<output_dir>/study``. It is
   resumable: a second run reuses finished data, policies and evaluations and just prints the table.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import draccus
import numpy as np
import torch

from lerobot_normals.normals import depth_to_normals, normal_error_stats


@dataclass
class DemoConfig:
    output_dir: Path = Path("demo_output")
    image_size: int = 128
    cameras: tuple[str, ...] = ("front", "oblique", "top")
    render_profile: str = "fast"
    # run the demo preset of the study after the normals check
    study: bool = True


def normals_to_rgb(normals: np.ndarray) -> np.ndarray:
    """(3, H, W) normals -> (H, W, 3) uint8 picture as (n + 1) / 2; invalid pixels black."""
    rgb = np.round((normals.transpose(1, 2, 0) + 1.0) * 127.5).astype(np.uint8)
    rgb[(normals == 0).all(0)] = 0
    return rgb


def run_demo(cfg: DemoConfig) -> dict[str, dict[str, float]]:
    from PIL import Image

    from lerobot_normals.envs.reference_scene import ReferenceScene

    cfg.output_dir.mkdir(parents=True, exist_ok=True)
    scene = ReferenceScene(cfg.image_size, cfg.image_size, profile=cfg.render_profile)
    results: dict[str, dict[str, float]] = {}
    rows = []
    try:
        for camera in cfg.cameras:
            view = scene.render(camera)
            start = time.perf_counter()
            normals, valid = depth_to_normals(
                torch.from_numpy(view.depth)[None, None], torch.from_numpy(view.intrinsics).float()
            )
            elapsed_ms = (time.perf_counter() - start) * 1e3
            gt = torch.from_numpy(view.normals)[None]
            truth = torch.from_numpy(view.valid)
            edges = torch.from_numpy(view.edge_mask())
            interior = normal_error_stats(normals, gt, (valid[0, 0] & truth & ~edges)[None])
            near_edges = normal_error_stats(normals, gt, (valid[0, 0] & truth & edges)[None])
            results[camera] = {
                "interior_mean_deg": interior["mean"],
                "interior_median_deg": interior["median"],
                "interior_pct_under_11.25": interior["pct_under_11.25"],
                "edge_mean_deg": near_edges["mean"],
                "valid_fraction": float(valid.float().mean()),
                "estimate_ms": elapsed_ms,
            }
            rows.append(
                np.concatenate(
                    [view.rgb, normals_to_rgb(normals[0].numpy()), normals_to_rgb(view.normals)], 1
                )
            )
    finally:
        scene.close()
    picture = cfg.output_dir / "rgb_estimated_exact.png"
    Image.fromarray(np.concatenate(rows, 0)).save(picture)
    (cfg.output_dir / "accuracy.json").write_text(json.dumps(results, indent=2))

    print(f"normals from rendered depth vs exact geometry ({cfg.image_size}x{cfg.image_size}, degrees)")
    print(
        f"{'camera':<10}{'interior mean':>15}{'median':>9}{'<11.25°':>9}{'near edges':>12}{'valid':>8}{'ms':>7}"
    )
    for camera, r in results.items():
        print(
            f"{camera:<10}{r['interior_mean_deg']:>15.3f}{r['interior_median_deg']:>9.3f}"
            f"{r['interior_pct_under_11.25']:>8.1f}%{r['edge_mean_deg']:>12.2f}{100 * r['valid_fraction']:>7.1f}%"
            f"{r['estimate_ms']:>7.1f}"
        )
    print(f"wrote {picture} (rows: cameras; columns: RGB | estimated normals | exact normals)")
    return results


def main(argv: list[str] | None = None) -> int:
    cfg = draccus.parse(config_class=DemoConfig, args=argv)
    run_demo(cfg)
    if cfg.study:
        from lerobot_normals.study.runner import run_demo_study

        study_dir = cfg.output_dir / "study"
        print(
            f"\nrunning the study's demo preset under {study_dir} (about 5 min on an idle 2-core CPU, longer when it is shared) ..."
        )
        run_demo_study(results_root=str(study_dir / "results"), work_dir=str(study_dir / "work"))
    return 0
