"""Small LeRobot v3 datasets rendered from the reference scene, for the annotate tests."""

from __future__ import annotations

import hashlib
from pathlib import Path

import mujoco
import numpy as np

from lerobot_normals.envs.reference_scene import ReferenceScene

H, W, FOVY = 48, 64, 60.0  # non-square on purpose: catches H/W swaps


def render_views(n: int) -> list:
    """n views of the reference scene from a slowly moving 'front' camera (fovy 60)."""
    scene = ReferenceScene(H, W)
    cid = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_CAMERA, "front")
    base = scene.model.cam_pos[cid].copy()
    views = []
    for i in range(n):
        scene.model.cam_pos[cid] = base + np.array([0.04 * i, 0.0, 0.015 * i])
        mujoco.mj_forward(scene.model, scene.data)
        views.append(scene.render("front"))
    scene.close()
    return views


def build_dataset(
    root: Path,
    views: list,
    episodes: int,
    *,
    rgb_video: bool = False,
    depth: bool = True,
    depth_hw: tuple[int, int] | None = None,
    one_file_per_episode: bool = False,
) -> Path:
    from lerobot.datasets import LeRobotDataset

    img = {
        "dtype": "video" if rgb_video else "image",
        "shape": (H, W, 3),
        "names": ["height", "width", "channels"],
    }
    features = {
        "observation.images.front": img,
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    dh, dw = depth_hw or (H, W)
    if depth:
        features["observation.images.front_depth"] = {
            "dtype": "image",
            "shape": (dh, dw, 1),
            "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True},
        }
    kwargs = {"data_files_size_in_mb": 1e-6} if one_file_per_episode else {}
    ds = LeRobotDataset.create(
        "test/normals_src", fps=10, features=features, root=root, use_videos=rgb_video, **kwargs
    )
    per_ep = len(views) // episodes
    for ep in range(episodes):
        for i, v in enumerate(views[ep * per_ep : (ep + 1) * per_ep]):
            frame = {
                "observation.images.front": v.rgb,
                "observation.state": np.array([ep, i], np.float32),
                "action": np.array([i, -ep], np.float32),
                "task": "look at the scene",
            }
            if depth:
                d = v.depth if depth_hw is None else v.depth[:dh, :dw]
                frame["observation.images.front_depth"] = d[..., None].astype(np.float32)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


def tree_hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def args(src: Path, out: Path, *extra: str) -> list[str]:
    return [
        f"--root={src}",
        "--repo_id=test/normals_src",
        f"--output_root={out}",
        "--estimator=depth",
        "--camera=front",
        f"--fovy_deg={FOVY}",
        "--batch_size=3",
        *extra,
    ]
