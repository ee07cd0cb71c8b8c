"""Downsample an xarm dataset recorded at a high rate (e.g. 30 Hz VR teleop) to the policy rate (6 Hz).

The paper records at 30 Hz and trains at 6 Hz. Keeping every k-th frame is not enough for EE-frame
delta actions: the action of a kept frame must cover the whole new interval. Two ways:

- ``--actions composed`` (default): compose the k recorded tool-frame deltas of the interval,
  ``dT = dT_t dT_{t+1} ... dT_{t+k-1}`` — what the operator commanded over 1/6 s;
- ``--actions states``: the delta between the measured EE poses k frames apart,
  ``dT = T_t^-1 T_{t+k}`` (ViSk/BAKU style) — what the arm actually did.
The gripper is the last commanded value of the interval. Frames without a complete interval at the
end of an episode are dropped. Observations (state, images, depth) are those of the kept frame.

Videos are decoded and re-encoded (one more lossy generation for RGB; depth is decoded to metres and
re-quantised). Run it as ``python -m lerobot_normals.scripts.downsample`` or through ``main(argv)``:

    python -m lerobot_normals.scripts.downsample --root data/xarm_vr_30hz --out-root data/xarm_vr_6hz --fps 6
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from lerobot_normals.geometry.pose import (
    compose_ee_delta,
    matrix_to_rpy,
    relative_ee_delta,
    rpy_to_matrix,
)
from lerobot_normals.robots.xarm.config_xarm import ACTION_KEYS, STATE_KEYS

logger = logging.getLogger(__name__)


def compose_actions(actions: np.ndarray) -> np.ndarray:
    """(k, 7) consecutive tool-frame delta actions -> one (7,) action over the whole interval."""
    p, R = np.zeros(3), np.eye(3)
    for a in actions:
        p, R = compose_ee_delta(p, R, a[:3], rpy_to_matrix(a[3:6]))
    return np.concatenate([p, matrix_to_rpy(R), [actions[-1, 6]]])


def action_from_states(s0: np.ndarray, s1: np.ndarray, gripper: float) -> np.ndarray:
    """Tool-frame delta between two measured states [x, y, z, roll, pitch, yaw, gripper]."""
    dp, dR = relative_ee_delta(s0[:3], rpy_to_matrix(s0[3:6]), s1[:3], rpy_to_matrix(s1[3:6]))
    return np.concatenate([dp, matrix_to_rpy(dR), [gripper]])


def downsample_episode(
    states: np.ndarray, actions: np.ndarray, factor: int, mode: str
) -> tuple[list[int], np.ndarray]:
    """Indices of the kept frames and their new actions, for one episode."""
    n = len(actions)
    last = n - factor if mode == "composed" else n - 1 - factor
    keep = list(range(0, last + 1, factor))
    new = []
    for t in keep:
        if mode == "composed":
            new.append(compose_actions(actions[t : t + factor]))
        else:
            new.append(action_from_states(states[t], states[t + factor], actions[t + factor - 1, 6]))
    return keep, np.asarray(new, dtype=np.float32).reshape(len(keep), 7)


def _check_names(features: dict) -> None:
    for key, names in (("action", ACTION_KEYS), ("observation.state", STATE_KEYS)):
        have = features.get(key, {}).get("names")
        if have != list(names):
            raise ValueError(
                f"dataset feature {key!r} has names {have}; expected the xarm names {list(names)}"
            )


def _to_frame_value(value, feature: dict):
    """Dataset item value (torch, CHW float) -> what add_frame takes (numpy, HWC)."""
    arr = value.numpy() if hasattr(value, "numpy") else np.asarray(value)
    if feature["dtype"] in ("image", "video"):
        arr = np.moveaxis(arr, 0, -1) if arr.ndim == 3 and arr.shape[0] in (1, 3) else arr
        if feature.get("info", {}).get("is_depth_map"):
            return arr.astype(np.float32)  # metres (the source is opened with depth_output_unit="m")
        return np.clip(np.round(arr * 255.0), 0, 255).astype(np.uint8)
    return arr.astype(np.float32) if arr.dtype.kind == "f" else arr


def downsample_dataset(
    root: Path,
    out_root: Path,
    fps: int = 6,
    mode: str = "composed",
    repo_id: str | None = None,
    out_repo_id: str | None = None,
    max_translation: float | None = None,
    max_rotation: float | None = None,
):
    from lerobot.datasets import LeRobotDataset

    if mode not in ("composed", "states"):
        raise ValueError(f"--actions={mode!r} must be 'composed' or 'states'")
    root, out_root = Path(root), Path(out_root)
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(
            f"--root={root} is not a local LeRobotDataset folder (no meta/info.json); give the folder a dataset "
            "was recorded or downloaded to"
        )
    if out_root.exists():
        raise FileExistsError(f"{out_root} already exists; refusing to overwrite it")
    repo_id = repo_id or f"local/{root.name}"
    src = LeRobotDataset(repo_id, root=root, depth_output_unit="m")
    if src.fps % fps:
        raise ValueError(f"--fps={fps} must divide the dataset's fps={src.fps}")
    factor = src.fps // fps
    _check_names(src.meta.features)
    skip = {"timestamp", "frame_index", "episode_index", "index", "task_index"}
    features = {k: v for k, v in src.meta.features.items() if k not in skip}
    use_videos = any(f["dtype"] == "video" for f in features.values())
    dst = LeRobotDataset.create(
        out_repo_id or f"local/{out_root.name}",
        fps=fps,
        root=out_root,
        robot_type=src.meta.robot_type,
        features=features,
        use_videos=use_videos,
    )
    import pandas as pd

    data = pd.concat(pd.read_parquet(p) for p in sorted((root / "data").rglob("*.parquet")))
    n_frames, worst = 0, np.zeros(2)
    try:
        for ep in sorted(data["episode_index"].unique()):
            rows = data[data["episode_index"] == ep].sort_values("frame_index")
            states = np.stack(rows["observation.state"].to_numpy()).astype(float)
            actions = np.stack(rows["action"].to_numpy()).astype(float)
            keep, new_actions = downsample_episode(states, actions, factor, mode)
            if not keep:
                logger.warning(
                    "episode %d has %d frames, fewer than one %d-frame interval: dropped",
                    ep,
                    len(rows),
                    factor,
                )
                continue
            worst = np.maximum(worst, [np.abs(new_actions[:, :3]).max(), np.abs(new_actions[:, 3:6]).max()])
            for t, action in zip(keep, new_actions, strict=True):
                item = src[int(rows["index"].iloc[t])]
                frame = {k: _to_frame_value(item[k], f) for k, f in features.items() if k != "action"}
                frame["action"] = action
                frame["task"] = item["task"]
                dst.add_frame(frame)
            dst.save_episode()
            n_frames += len(keep)
    finally:
        dst.finalize()
    for name, limit, value in (
        ("translation", max_translation, worst[0]),
        ("rotation", max_rotation, worst[1]),
    ):
        if limit is not None and value > limit + 1e-9:
            logger.warning(
                "largest %s per %d Hz step is %.4f, above the robot's limit %.4f: the robot would clip these "
                "actions; raise --robot.max_%s when deploying at %d Hz",
                name,
                fps,
                value,
                limit,
                name,
                fps,
            )
    print(
        f"wrote {n_frames} frames at {fps} Hz ({factor}x fewer, actions={mode}) to {out_root}; "
        f"largest step: {worst[0]:.4f} m, {worst[1]:.4f} rad"
    )
    return out_root


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="lerobot-normals downsample",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--root", required=True, help="source dataset folder (e.g. recorded at 30 Hz)")
    ap.add_argument("--out-root", required=True, help="new dataset folder (must not exist)")
    ap.add_argument("--fps", type=int, default=6, help="target rate; must divide the source fps")
    ap.add_argument("--actions", choices=("composed", "states"), default="composed")
    ap.add_argument("--repo-id", default=None)
    ap.add_argument("--out-repo-id", default=None)
    ap.add_argument("--max-translation", type=float, default=None, help="warn if a new step exceeds this (m)")
    ap.add_argument("--max-rotation", type=float, default=None, help="warn if a new step exceeds this (rad)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    downsample_dataset(
        Path(args.root),
        Path(args.out_root),
        args.fps,
        args.actions,
        args.repo_id,
        args.out_repo_id,
        args.max_translation,
        args.max_rotation,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
