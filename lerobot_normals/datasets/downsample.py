"""Downsample an xarm dataset recorded at a high rate (e.g. 30 Hz VR teleop) to the policy rate (6 Hz).

The work of ``lerobot-normals downsample``. The paper records at 30 Hz and trains at 6 Hz. Keeping
every k-th frame is not enough for EE-frame delta actions: the action of a kept frame must cover the
whole new interval. Two ways:

- ``actions="composed"`` (default): compose the k recorded tool-frame deltas of the interval,
  ``dT = dT_t dT_{t+1} ... dT_{t+k-1}`` — what the operator commanded over 1/6 s;
- ``actions="states"``: the delta between the measured EE poses k frames apart,
  ``dT = T_t^-1 T_{t+k}`` (ViSk/BAKU style) — what the arm actually did.
The gripper is the last commanded value of the interval. Frames without a complete interval at the
end of an episode are dropped. Observations (state, images, depth) are those of the kept frame.

Videos are decoded and re-encoded (one more lossy generation for RGB; depth is decoded to metres and
re-quantised).

Writing: the source is only read, and first checked (every data and video file its episodes name
exists and reads, :func:`lerobot_normals.datasets.derived.check_source_files`: a missing or damaged
file is named before anything is written); the new dataset is built by LeRobot's own writer in
``<output_root>.partial`` and renamed to ``output_root`` when finalized
(:func:`lerobot_normals.fileio.replace_dir`), so ``output_root`` never holds half a dataset. Unlike
``annotate`` and ``augment`` (:mod:`lerobot_normals.datasets.derived`), a killed run cannot resume,
since LeRobot's writer cannot continue a dataset it did not finalize: the next run removes the
``.partial`` folder it recognises as a downsample's (``.lerobot_normals/job.json`` in it) and starts
over; any other folder there is refused.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np

from lerobot_normals.datasets.derived import (
    JOB_FILE,
    PROGRESS_DIR,
    check_output_root,
    check_source_files,
    check_source_root,
    partial_dir,
    source_metadata,
)
from lerobot_normals.fileio import atomic_write, replace_dir
from lerobot_normals.geometry.pose import (
    compose_ee_delta,
    matrix_to_rpy,
    relative_ee_delta,
    rpy_to_matrix,
)
from lerobot_normals.robots.xarm.config_xarm import ACTION_KEYS, STATE_KEYS

__all__ = [
    "ACTION_MODES",
    "action_from_states",
    "compose_actions",
    "downsample_dataset",
    "downsample_episode",
]

logger = logging.getLogger(__name__)

ACTION_MODES = ("composed", "states")


def _start_work(out_root: Path) -> Path:
    """The empty work folder ``<output_root>.partial`` (LeRobot creates it); a killed downsample's is removed."""
    work = partial_dir(out_root)
    if work.exists():
        marker = work / PROGRESS_DIR / JOB_FILE
        if not marker.is_file() or json.loads(marker.read_text()).get("job") != "downsample":
            raise FileExistsError(
                f"{work} exists but was not made by `lerobot-normals downsample` (no {PROGRESS_DIR}/{JOB_FILE}); "
                "remove it"
            )
        logger.warning("%s is a killed downsample's (LeRobot's writer cannot resume it): starting over", work)
        shutil.rmtree(work)
    work.parent.mkdir(parents=True, exist_ok=True)
    return work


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


def check_options(fps: int, actions: str) -> None:
    """The checks that need no dataset (``DownsampleConfig`` runs them when parsed)."""
    if actions not in ACTION_MODES:
        raise ValueError(f"--actions={actions!r}: expected one of {list(ACTION_MODES)}")
    if not isinstance(fps, int) or fps < 1:
        raise ValueError(f"--fps={fps!r}: expected a whole number of frames per second >= 1")


def downsample_dataset(
    root: str | Path,
    output_root: str | Path,
    fps: int = 6,
    actions: str = "composed",
    repo_id: str | None = None,
    output_repo_id: str | None = None,
    max_translation: float | None = None,
    max_rotation: float | None = None,
) -> Path:
    """Write ``output_root``: the dataset at ``root`` at ``fps`` (which must divide its rate), with
    ``actions`` composed over each new interval or taken from the states; returns ``output_root``.

    ``max_translation`` / ``max_rotation`` (m, rad): warn when a new step exceeds the robot's limit.
    """
    from lerobot.datasets import LeRobotDataset

    check_options(fps, actions)
    mode = actions
    root = check_source_root(root, "--root")
    out_root = check_output_root(root, output_root, "--output_root")
    if out_root.exists():
        raise FileExistsError(f"--output_root={out_root} already exists; refusing to overwrite it")
    repo_id = repo_id or f"local/{root.name}"
    check_source_files(source_metadata(root, repo_id), root)  # before the work folder is made
    work = _start_work(out_root)
    src = LeRobotDataset(repo_id, root=root, depth_output_unit="m")
    if src.fps % fps:
        raise ValueError(f"--fps={fps} must divide the dataset's fps={src.fps}")
    factor = src.fps // fps
    _check_names(src.meta.features)
    skip = {"timestamp", "frame_index", "episode_index", "index", "task_index"}
    features = {k: v for k, v in src.meta.features.items() if k not in skip}
    use_videos = any(f["dtype"] == "video" for f in features.values())
    dst = LeRobotDataset.create(
        output_repo_id or f"local/{out_root.name}",
        fps=fps,
        root=work,
        robot_type=src.meta.robot_type,
        features=features,
        use_videos=use_videos,
    )
    atomic_write(work / PROGRESS_DIR / JOB_FILE, json.dumps({"job": "downsample", "source": str(root)}))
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
    shutil.rmtree(work / PROGRESS_DIR)
    replace_dir(work, out_root)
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
