"""``lerobot-normals annotate``: write a copy of a LeRobotDataset with surface normals added.

    lerobot-normals annotate --root=data/sim --repo_id=local/sim --output_root=data/sim_normals \
        --estimator=depth --camera=front --fovy_deg=60 --batch_size=64

What it writes: a NEW dataset (the source is only read) with every source feature copied as is
(parquet columns carried over unchanged, video files copied byte for byte, same chunk/file layout,
same episode metadata) plus ``observation.normal`` (one camera) or ``observation.normal.<cam>``
(several), stored as lossless PNG ``image`` features (``encode_normals``: round((n+1)/2*255),
invalid = 0), never as video, with per-episode and global stats so ``lerobot-train`` (which patches
ImageNet stats into every camera key) can read it.

Normals for LeRobot's own image policies (``--normal_image_keys=true``): each camera's normals are
also written as ``observation.images.<cam>_normal``, the same kind of lossless PNG ``image`` feature,
which LeRobot reads back as a float (3, H, W) image in [0, 1], the storage encoding (n + 1) / 2 with
invalid pixels 0, as it reads any camera. ACT, Diffusion Policy, VQ-BeT and SmolVLA take any
``observation.images.<name>`` as a camera, and ``normal_estimation`` with ``image_keys`` gives the same
values live. The pixels are stored twice, once per key, on purpose: a LeRobot v3 dataset holds one
parquet column per feature and has no way to let two keys share one, and both keys are needed, because
``observation.normal*`` is what this project reads (``visuo_normal``, ``pretrain``, the validation
below) and its meaning stays as it is, while ``observation.images.<cam>_normal`` is the LeRobot camera
convention (as ``<cam>_depth`` is for depth) that robots, env processors and LeRobot's policies follow.
The cost is the normal PNG column once more, a copy of the same bytes (encoded once, written twice).
LeRobot 0.6.1's policies take *every* image feature as a camera, so train them with the
``--policy.input_features`` the command prints: RGB cameras, normal images and state, without the
depth cameras (one channel, which ACT's ResNet cannot take) and without ``observation.normal*`` (the
same pixels a second time).

Why it is resumable: work is done one source data file at a time. Each finished output parquet
file is moved into place atomically, next to a sidecar with its episodes' stats, and a progress
file in ``<output_root>/.annotate/`` records the source fingerprint and the settings. After a
crash or SIGKILL the same command skips finished files, drops partial ones and continues; all
outputs are deterministic, so the result equals an uninterrupted run. The metadata is written
last, then the progress directory is removed: an output without it is a finished dataset.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import draccus
import numpy as np

logger = logging.getLogger("lerobot_normals.annotate")

PROGRESS_DIR = ".annotate"
PROGRESS_FILE = "progress.json"
FORMAT_VERSION = 1
NORMAL_FEATURE_INFO = {
    "normal_frame": "opencv (x right, y down, z forward), camera-facing",
    "encoding": "uint8 round((n + 1) / 2 * 255); (0, 0, 0) = invalid; decode with lerobot_normals.normals.decode_normals",
}
# What a user of observation.images.<camera>_normal needs beyond NORMAL_FEATURE_INFO.
NORMAL_IMAGE_FEATURE_INFO = {
    "normal_image": "surface normals as a LeRobot camera image: LeRobot reads it as float (3, H, W) in [0, 1] "
    "= (n + 1) / 2 (8-bit storage), invalid pixels 0; n ~ 2 * image - 1: decode_normals(image) renormalises and gives the validity mask",
}
# 8-bit storage moves a unit vector's length by at most ~0.0066; anything further is corrupt.
UNIT_TOLERANCE = 0.02
# Debug/test hook: seconds to sleep after each finished data file (lets a test SIGKILL a run mid-way).
FILE_DELAY_ENV = "LEROBOT_NORMALS_ANNOTATE_FILE_DELAY_S"


@dataclass
class AnnotateConfig:
    """Settings of ``lerobot-normals annotate`` (flags are ``--<field>=<value>``)."""

    # Source dataset: a local root (with any repo_id) or a Hub repo id.
    repo_id: str | None = None
    root: str | None = None
    # Where the new dataset goes (must not exist, unless it is an unfinished annotation of the same source).
    output_root: str | None = None
    # repo id of the new dataset (default: <repo_id>_normals); used for --push_to_hub.
    output_repo_id: str | None = None
    # Registered estimator (depth | dsine | marigold) and its options, e.g. --estimator_options='{device: cpu}'.
    estimator: str = "depth"
    estimator_options: dict = field(default_factory=dict)
    # Camera name(s), the suffix of observation.images.<camera>; comma separated for several.
    # None = every RGB camera. One camera -> observation.normal, several -> observation.normal.<camera>.
    camera: str | None = None
    # Camera: a 3x3 pixel matrix at the image resolution (with its lens, --camera_model = pinhole |
    # equidistant | opencv_fisheye, and --distortion = k1..k4 for opencv_fisheye), or a vertical FOV in
    # degrees (pinhole). Neither: the camera recorded in the source's feature info (info.camera, which
    # `lerobot-normals generate` writes), else a 60 degree FOV across the longer side is assumed.
    intrinsics: list[list[float]] | None = None
    fovy_deg: float | None = None
    camera_model: str = "pinhole"
    distortion: list[float] | None = None
    # Frames per estimator call.
    batch_size: int = 64
    # zlib level of the PNG frames (lossless at every level; 1 is fastest).
    png_compress_level: int = 1
    push_to_hub: bool = False
    private: bool = False
    # Skip the final read-back validation (not recommended).
    skip_validation: bool = False
    # Also write each camera's normals as observation.images.<camera>_normal (same PNG pixels as
    # observation.normal*), the camera key LeRobot's own image policies (ACT, Diffusion, ...) take.
    normal_image_keys: bool = False


# ---------------------------------------------------------------------------------------------
# Planning and validation (everything that can fail does so before any work starts)
# ---------------------------------------------------------------------------------------------


@dataclass
class _Plan:
    cfg: AnnotateConfig
    src_root: Path
    out_root: Path
    repo_id: str
    out_repo_id: str
    info: dict
    cameras: list[str]
    normal_keys: dict[str, str]  # camera -> output key
    read_keys: dict[str, str]  # camera -> the source key the estimator reads
    data_files: list[Path]  # relative to src_root
    total_frames: int
    fingerprint: str
    new_features: dict = field(default_factory=dict)
    # camera -> observation.images.<camera>_normal (empty without --normal_image_keys)
    normal_image_keys: dict[str, str] = field(default_factory=dict)
    # camera -> the Camera its frames are estimated with (None: a 60 degree pinhole is assumed)
    cameras_used: dict = field(default_factory=dict)


def _load_source(cfg: AnnotateConfig) -> tuple[Any, Path]:
    from lerobot.datasets import LeRobotDatasetMetadata

    if cfg.repo_id is None and cfg.root is None:
        raise ValueError(
            "give the source dataset with --root=<local dataset dir> and/or --repo_id=<hub repo id>"
        )
    repo_id = cfg.repo_id or f"local/{Path(cfg.root).name}"
    if cfg.root is not None:
        root = Path(cfg.root).expanduser().resolve()
        if not (root / "meta" / "info.json").is_file():
            raise ValueError(
                f"--root={cfg.root}: no LeRobot dataset there (missing {root / 'meta' / 'info.json'})"
            )
        meta = LeRobotDatasetMetadata(repo_id, root=root)
        return meta, root
    # Hub dataset: let LeRobot download it into its cache (read-only for us).
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset(repo_id)
    return ds.meta, Path(ds.root)


def _source_fingerprint(src_root: Path, data_files: list[Path]) -> str:
    """Cheap identity of the source: metadata bytes plus names and sizes of the data files."""
    h = hashlib.sha256()
    for rel in [
        "meta/info.json",
        *sorted(str(p.relative_to(src_root)) for p in (src_root / "meta/episodes").rglob("*.parquet")),
    ]:
        h.update(rel.encode())
        h.update((src_root / rel).read_bytes())
    for rel in data_files:
        h.update(f"{rel}:{(src_root / rel).stat().st_size}".encode())
    return h.hexdigest()


def plan_annotation(cfg: AnnotateConfig) -> _Plan:
    """Resolve and check every input; raises ValueError naming the offending key/path."""
    from lerobot_normals.normals.cameras import Camera, check_camera_model
    from lerobot_normals.normals.estimators import make_estimator
    from lerobot_normals.transforms import (
        IMAGE_PREFIX,
        NORMAL_IMAGE_SUFFIX,
        NormalAnnotator,
        camera_names,
        depth_key,
        image_key,
        is_normal_image_key,
        normal_image_key,
        normal_key,
        recorded_cameras,
    )

    if cfg.output_root is None:
        raise ValueError("--output_root is required: the annotated dataset is written to a new directory")
    if cfg.batch_size < 1:
        raise ValueError(f"--batch_size must be >= 1, got {cfg.batch_size}")
    if not 0 <= cfg.png_compress_level <= 9:
        raise ValueError(f"--png_compress_level must be in 0..9, got {cfg.png_compress_level}")
    if cfg.intrinsics is not None and np.asarray(cfg.intrinsics, dtype=float).shape != (3, 3):
        raise ValueError(f"--intrinsics must be a 3x3 matrix, got {cfg.intrinsics}")
    if cfg.fovy_deg is not None and not 0 < cfg.fovy_deg < 180:
        raise ValueError(f"--fovy_deg must be in (0, 180), got {cfg.fovy_deg}")
    try:
        check_camera_model(cfg.camera_model).check_coefficients(cfg.distortion)
    except ValueError as err:
        raise ValueError(f"--camera_model={cfg.camera_model} / --distortion: {err}") from err
    if cfg.camera_model != "pinhole" and cfg.intrinsics is None:
        raise ValueError(
            f"--camera_model={cfg.camera_model} needs --intrinsics (that model's 3x3 matrix at the image "
            "resolution); leave both unset to use the camera recorded in the source dataset"
        )
    if not isinstance(cfg.normal_image_keys, bool):
        raise ValueError(
            f"--normal_image_keys must be true or false, got {cfg.normal_image_keys!r}; true also writes "
            "observation.images.<camera>_normal for LeRobot's image policies"
        )
    estimator = make_estimator(cfg.estimator, **cfg.estimator_options)  # validates name and options

    meta, src_root = _load_source(cfg)
    features = meta.features
    depth_keys = list(meta.depth_keys)
    out_root = Path(cfg.output_root).expanduser().resolve()
    if out_root == src_root or src_root in out_root.parents or out_root in src_root.parents:
        raise ValueError(
            f"--output_root={out_root} overlaps the source dataset at {src_root}; choose a separate directory"
        )

    available = camera_names(list(features), depth_keys)
    if cfg.camera is None:
        cameras = available
    else:
        cameras = [c.strip().removeprefix(IMAGE_PREFIX) for c in cfg.camera.split(",") if c.strip()]
    if not cameras:
        raise ValueError(
            f"source dataset has no camera feature 'observation.images.<camera>'; features: {sorted(features)}"
        )
    multi = len(cameras) > 1
    read_keys, normal_keys, image_keys = {}, {}, {}
    for cam in cameras:
        if is_normal_image_key(image_key(cam)):
            raise ValueError(
                f"--camera={cam}: {image_key(cam)!r} holds normals as an image, not an RGB camera; give the "
                f"camera they were computed from ({cam.removesuffix(NORMAL_IMAGE_SUFFIX)!r}); "
                f"the source's cameras are {available}"
            )
        if image_key(cam) not in features:
            raise ValueError(
                f"--camera={cam}: the source dataset has no feature {image_key(cam)!r}; its cameras are {available} "
                f"(camera features: {meta.camera_keys})"
            )
        key = depth_key(cam) if estimator.requires_depth else image_key(cam)
        if key not in features:
            raise ValueError(
                f"estimator {cfg.estimator!r} needs the depth feature {key!r} for camera {cam!r}, which the source "
                f"dataset does not have; its camera features are {meta.camera_keys} (depth: {depth_keys})"
            )
        if estimator.requires_depth:
            rgb_hw = tuple(features[image_key(cam)]["shape"][:2])
            d_hw = tuple(features[key]["shape"][:2])
            if rgb_hw != d_hw:
                raise ValueError(
                    f"resolution mismatch for camera {cam!r}: {image_key(cam)} is {rgb_hw} but {key} is {d_hw}"
                )
        out_key = normal_key(cam, multi)
        if out_key in features:
            raise ValueError(f"the source dataset already has a feature {out_key!r}; nothing to annotate")
        read_keys[cam], normal_keys[cam] = key, out_key
        if cfg.normal_image_keys:
            image_keys[cam] = normal_image_key(cam)
            if image_keys[cam] in features:
                raise ValueError(
                    f"the source dataset already has a feature {image_keys[cam]!r}, which "
                    "--normal_image_keys=true would write; annotate without it or from a source without it"
                )
    if cfg.intrinsics is not None:
        K = np.asarray(cfg.intrinsics, dtype=float)
        for cam in cameras:
            h, w = features[image_key(cam)]["shape"][:2]
            if not (0 <= K[0, 2] <= w - 1 and 0 <= K[1, 2] <= h - 1):
                raise ValueError(
                    f"--intrinsics principal point ({K[0, 2]}, {K[1, 2]}) lies outside camera {cam!r}'s image "
                    f"{w}x{h}; intrinsics must be given at the image resolution"
                )

    # The camera each frame is estimated with, resolved by the annotator itself (NormalAnnotator.camera_for:
    # explicit intrinsics, the recorded camera, a FOV), and recorded with its normals.
    recorded = recorded_cameras(features)
    resolver = NormalAnnotator(
        cfg.estimator,
        cfg.estimator_options,
        cameras,
        cfg.intrinsics,
        cfg.fovy_deg,
        camera_model=cfg.camera_model,
        distortion=cfg.distortion,
        camera_info=recorded,
    )
    cameras_used: dict[str, Camera | None] = {}
    for cam in cameras:
        h, w = (int(v) for v in features[image_key(cam)]["shape"][:2])
        used = resolver.camera_for(cam, h, w)
        cameras_used[cam] = None if used is None else used.with_size(h, w)
        if used is None:
            logger.warning(
                "camera %r: no intrinsics, no recorded camera and no FOV; assuming a 60 degree pinhole (give "
                "--intrinsics or --fovy_deg for exact normals)",
                cam,
            )
        else:
            logger.info(
                "camera %r: %s camera, intrinsics %s", cam, used.model, [list(r) for r in used.intrinsics]
            )

    data_files = sorted(p.relative_to(src_root) for p in (src_root / "data").glob("*/*.parquet"))
    if not data_files:
        raise ValueError(f"source dataset at {src_root} has no data files under data/*/*.parquet")
    settings = {
        k: v
        for k, v in asdict(cfg).items()
        if k in ("estimator", "estimator_options", "camera", "intrinsics", "fovy_deg", "png_compress_level")
    }
    settings["cameras"] = cameras
    # recorded only when not the defaults: unfinished runs from before camera models still resume
    if cfg.camera_model != "pinhole" or cfg.distortion:
        settings["camera_model"], settings["distortion"] = cfg.camera_model, cfg.distortion
    if any(cam in recorded for cam in cameras) and cfg.intrinsics is None:
        settings["recorded_cameras"] = {c: recorded[c].to_info() for c in cameras if c in recorded}
    if cfg.normal_image_keys:  # recorded only when set: unfinished runs from before the option still resume
        settings["normal_image_keys"] = True
    fingerprint = hashlib.sha256(
        json.dumps(
            {
                "source": _source_fingerprint(src_root, data_files),
                "settings": settings,
                "format": FORMAT_VERSION,
            },
            sort_keys=True,
        ).encode()
    ).hexdigest()

    new_features = {}
    for cam in cameras:
        h, w = features[image_key(cam)]["shape"][:2]
        new_features[normal_keys[cam]] = {
            "dtype": "image",
            "shape": (int(h), int(w), 3),
            "names": ["height", "width", "channels"],
            "info": {
                **NORMAL_FEATURE_INFO,
                "estimator": cfg.estimator,
                "source_camera": image_key(cam),
                **({} if cameras_used[cam] is None else {"camera": cameras_used[cam].to_info()}),
            },
        }
    for cam, key in image_keys.items():
        spec = new_features[normal_keys[cam]]
        new_features[key] = {
            **spec,
            "info": {**spec["info"], **NORMAL_IMAGE_FEATURE_INFO, "same_pixels_as": normal_keys[cam]},
        }
    repo_id = meta.repo_id
    return _Plan(
        cfg=cfg,
        src_root=src_root,
        out_root=out_root,
        repo_id=repo_id,
        out_repo_id=cfg.output_repo_id or f"{repo_id}_normals",
        info=json.loads((src_root / "meta/info.json").read_text()),
        cameras=cameras,
        normal_keys=normal_keys,
        read_keys=read_keys,
        data_files=data_files,
        total_frames=int(meta.total_frames),
        fingerprint=fingerprint,
        new_features=new_features,
        normal_image_keys=image_keys,
        cameras_used=cameras_used,
    )


def _prepare_output(plan: _Plan) -> bool:
    """Create the output (or accept a resumable one). Returns True when resuming."""
    progress = plan.out_root / PROGRESS_DIR / PROGRESS_FILE
    if plan.out_root.exists() and any(plan.out_root.iterdir()):
        if not progress.is_file():
            raise ValueError(
                f"--output_root={plan.out_root} already exists and is not an unfinished annotation "
                f"(no {PROGRESS_DIR}/{PROGRESS_FILE}); remove it or choose another path"
            )
        state = json.loads(progress.read_text())
        if state.get("fingerprint") != plan.fingerprint:
            raise ValueError(
                f"--output_root={plan.out_root} holds an unfinished annotation of a different source or with "
                f"different settings (started as {state.get('command')}); remove it or choose another path"
            )
        shutil.rmtree(plan.out_root / PROGRESS_DIR / "tmp", ignore_errors=True)
        return True
    (plan.out_root / PROGRESS_DIR).mkdir(parents=True, exist_ok=True)
    _atomic_write(
        progress,
        json.dumps(
            {"fingerprint": plan.fingerprint, "source": str(plan.src_root), "command": sys.argv[1:]}
        ).encode(),
        plan,
    )
    return False


def _atomic_write(path: Path, data: bytes, plan: _Plan) -> None:
    tmp_dir = plan.out_root / PROGRESS_DIR / "tmp"
    tmp_dir.mkdir(parents=True, exist_ok=True)
    tmp = tmp_dir / (path.name + f".{os.getpid()}.part")
    tmp.write_bytes(data)
    path.parent.mkdir(parents=True, exist_ok=True)
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------
# Reading frames, estimating, encoding
# ---------------------------------------------------------------------------------------------


def _decode_image_bytes(data: bytes) -> np.ndarray:
    """PNG/TIFF bytes -> (H, W) or (H, W, C) array; colour images come back RGB."""
    import cv2

    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if arr is None:  # format cv2 cannot read: fall back to PIL
        import io

        from PIL import Image

        arr = np.asarray(Image.open(io.BytesIO(data)))
    elif arr.ndim == 3 and arr.shape[2] == 3:
        arr = arr[:, :, ::-1]
    elif arr.ndim == 3 and arr.shape[2] == 4:
        arr = arr[:, :, [2, 1, 0]]
    return arr


class _FrameSource:
    """Reads the estimator's input key for rows of one source data file.

    ``image`` features are decoded straight from the parquet bytes (fast); ``video`` features are
    read through LeRobotDataset (which knows the video layout and depth quantisation).
    """

    def __init__(self, plan: _Plan) -> None:
        self.plan = plan
        self._dataset = None

    @property
    def dataset(self):  # type: ignore[no-untyped-def]
        if self._dataset is None:
            from lerobot.datasets import LeRobotDataset

            self._dataset = LeRobotDataset(self.plan.repo_id, root=self.plan.src_root, depth_output_unit="m")
        return self._dataset

    def read(self, key: str, table: Any, rows: slice) -> torch.Tensor:  # noqa: F821
        import torch

        ft = self.plan.info["features"][key]
        is_depth = bool((ft.get("info") or {}).get("is_depth_map"))
        if ft["dtype"] == "image":
            cells = table.column(key).slice(rows.start, rows.stop - rows.start).to_pylist()
            arrays = [_decode_image_bytes(c["bytes"]) for c in cells]
            if is_depth:
                unit = (ft.get("info") or {}).get("depth_unit") or (
                    "m" if arrays[0].dtype.kind == "f" else "mm"
                )
                depth = np.stack([a.reshape(a.shape[0], a.shape[1]) for a in arrays]).astype(np.float32)
                if unit == "mm":
                    depth /= 1000.0
                return torch.from_numpy(depth).unsqueeze(1)
            rgb = np.stack(arrays)
            return torch.from_numpy(rgb).permute(0, 3, 1, 2).float().div_(255.0)
        # video: go through the dataset, one item per frame
        index = table.column("index").slice(rows.start, rows.stop - rows.start).to_pylist()
        frames = []
        for idx in index:
            item = self.dataset[int(idx)]
            if int(item["index"]) != int(idx):
                raise RuntimeError(f"source dataset position {idx} holds frame index {int(item['index'])}")
            frames.append(item[key])
        out = torch.stack(frames).float()
        return out


def _encode_png(q: np.ndarray, level: int) -> bytes:
    """(H, W, 3) uint8 RGB -> PNG bytes (lossless, deterministic)."""
    import cv2

    ok, buf = cv2.imencode(
        ".png", np.ascontiguousarray(q[:, :, ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, int(level)]
    )
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _episode_image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-episode image stats in LeRobot's layout ((3, 1, 1) in [0, 1], count (1,)) for (N, 3, H, W) uint8.

    Exact, from a 256-bin histogram per channel over every pixel of every frame (LeRobot samples
    frames and approximates quantiles with a running histogram; on uint8 data this is both exact
    and ~100x cheaper). Quantiles use the inverted-CDF rule on the discrete values.
    """
    channels = frames.shape[1]
    hist = np.stack([np.bincount(frames[:, c].reshape(-1), minlength=256) for c in range(channels)]).astype(
        np.float64
    )
    values = np.arange(256, dtype=np.float64)
    total = hist.sum(axis=1)
    mean = (hist * values).sum(axis=1) / total
    var = (hist * (values - mean[:, None]) ** 2).sum(axis=1) / total
    cdf = np.cumsum(hist, axis=1) / total[:, None]
    present = hist > 0
    stats = {
        "min": values[present.argmax(axis=1)],
        "max": values[255 - present[:, ::-1].argmax(axis=1)],
        "mean": mean,
        "std": np.sqrt(var),
    }
    for name, q in (("q01", 0.01), ("q10", 0.10), ("q50", 0.50), ("q90", 0.90), ("q99", 0.99)):
        stats[name] = values[(cdf < q).sum(axis=1).clip(max=255)]
    out = {k: (v / 255.0).reshape(channels, 1, 1) for k, v in stats.items()}
    out["count"] = np.array([frames.shape[0]])
    return out


def _sidecar_path(plan: _Plan, rel: Path) -> Path:
    return plan.out_root / PROGRESS_DIR / "stats" / (str(rel).replace("/", "__") + ".json")


def _annotate_file(plan: _Plan, rel: Path, source: _FrameSource, annotator: Any, pbar: Any) -> None:
    import datasets
    import pyarrow as pa
    import pyarrow.parquet as pq
    import torch

    from lerobot_normals.normals.codec import encode_normals

    table = pq.read_table(plan.src_root / rel)
    n = table.num_rows
    frame_index = table.column("frame_index").to_numpy()
    episode_index = table.column("episode_index").to_numpy()
    encoded: dict[str, list[np.ndarray]] = {key: [] for key in plan.normal_keys.values()}
    for start in range(0, n, plan.cfg.batch_size):
        rows = slice(start, min(start + plan.cfg.batch_size, n))
        for cam, out_key in plan.normal_keys.items():
            x = source.read(plan.read_keys[cam], table, rows)
            if annotator.estimator.requires_depth:
                normals, valid = annotator.estimate(None, x, cam)
            else:
                normals, valid = annotator.estimate(x, None, cam)
            q = encode_normals(normals, valid)  # (B, 3, H, W) uint8
            encoded[out_key].append(q.numpy() if isinstance(q, torch.Tensor) else q)
        pbar.update(rows.stop - rows.start)

    # Keep the source's columns and Hugging Face feature types exactly; append the PNG image columns.
    hf_features = datasets.Features.from_arrow_schema(table.schema)
    for key in plan.new_features:
        hf_features[key] = datasets.Image()
    schema = hf_features.arrow_schema
    # A normal image key holds its normal key's pixels: the same PNG bytes and stats, encoded once.
    same_as = {
        plan.normal_image_keys[cam]: key
        for cam, key in plan.normal_keys.items()
        if cam in plan.normal_image_keys
    }
    columns = []
    written: dict[str, pa.Array] = {}
    ep_stats: dict[str, dict[str, dict]] = {}
    for name in schema.names:
        if name in same_as:
            columns.append(written[same_as[name]])
            for stats in ep_stats.values():
                stats[name] = stats[same_as[name]]
        elif name in plan.new_features:
            q = np.concatenate(encoded[name])
            cells = [
                {
                    "bytes": _encode_png(q[i].transpose(1, 2, 0), plan.cfg.png_compress_level),
                    "path": f"frame-{int(frame_index[i]):06d}.png",
                }
                for i in range(n)
            ]
            written[name] = pa.array(cells, type=schema.field(name).type)
            columns.append(written[name])
            for ep in np.unique(episode_index):
                sel = episode_index == ep
                st = _episode_image_stats(q[sel])
                ep_stats.setdefault(str(int(ep)), {})[name] = {k: v.tolist() for k, v in st.items()}
        else:
            columns.append(table.column(name))
    out = pa.Table.from_arrays(columns, schema=schema)

    # Sidecar first, parquet last: a file counts as done only when its parquet is in place.
    _atomic_write(_sidecar_path(plan, rel), json.dumps(ep_stats, sort_keys=True).encode(), plan)
    tmp_dir = plan.out_root / PROGRESS_DIR / "tmp"
    tmp_dir.mkdir(parents=True, exist_ok=True)
    tmp = tmp_dir / (rel.name + ".part")
    pq.write_table(out, tmp, compression="snappy", use_dictionary=True)
    dst = plan.out_root / rel
    dst.parent.mkdir(parents=True, exist_ok=True)
    os.replace(tmp, dst)


# ---------------------------------------------------------------------------------------------
# Metadata, copying, validation
# ---------------------------------------------------------------------------------------------


def _copy_file(plan: _Plan, rel: Path) -> None:
    dst = plan.out_root / rel
    src = plan.src_root / rel
    if dst.is_file() and dst.stat().st_size == src.stat().st_size:
        return  # copied by an earlier run (copies land atomically)
    tmp_dir = plan.out_root / PROGRESS_DIR / "tmp"
    tmp_dir.mkdir(parents=True, exist_ok=True)
    tmp = tmp_dir / (rel.name + ".part")
    shutil.copyfile(src, tmp)
    dst.parent.mkdir(parents=True, exist_ok=True)
    os.replace(tmp, dst)


def _write_metadata(plan: _Plan) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.compute_stats import aggregate_stats

    # Per-episode stats of the new keys, from the sidecars.
    per_episode: dict[int, dict[str, dict[str, np.ndarray]]] = {}
    for rel in plan.data_files:
        for ep, keys in json.loads(_sidecar_path(plan, rel).read_text()).items():
            for key, st in keys.items():
                per_episode.setdefault(int(ep), {})[key] = {k: np.asarray(v) for k, v in st.items()}

    # meta/episodes: source rows plus stats/<key>/<stat> columns.
    for src in sorted((plan.src_root / "meta/episodes").rglob("*.parquet")):
        rel = src.relative_to(plan.src_root)
        table = pq.read_table(src)
        eps = table.column("episode_index").to_pylist()
        for key in plan.new_features:
            for stat in ("min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"):
                values = [per_episode[int(ep)][key][stat].tolist() for ep in eps]
                table = table.append_column(f"stats/{key}/{stat}", pa.array(values))
        tmp = plan.out_root / PROGRESS_DIR / "tmp" / (rel.name + ".part")
        tmp.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, tmp)
        (plan.out_root / rel).parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, plan.out_root / rel)

    # Everything else under meta/ (tasks, subtasks, ...) is copied unchanged.
    for src in sorted((plan.src_root / "meta").rglob("*")):
        rel = src.relative_to(plan.src_root)
        if src.is_file() and rel.parts[1] != "episodes" and rel.name not in ("info.json", "stats.json"):
            _copy_file(plan, rel)

    info = json.loads(json.dumps(plan.info))
    for key, spec in plan.new_features.items():
        info["features"][key] = {**spec, "shape": list(spec["shape"])}
    _atomic_write(plan.out_root / "meta/info.json", (json.dumps(info, indent=4) + "\n").encode(), plan)

    stats_path = plan.src_root / "meta/stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.is_file() else {}
    ordered = [per_episode[ep] for ep in sorted(per_episode)]
    agg = aggregate_stats(ordered)
    for key in plan.new_features:
        stats[key] = {k: np.asarray(v).tolist() for k, v in agg[key].items()}
    _atomic_write(plan.out_root / "meta/stats.json", (json.dumps(stats, indent=4) + "\n").encode(), plan)


def _video_files(plan: _Plan) -> list[Path]:
    videos = plan.src_root / "videos"
    return (
        sorted(p.relative_to(plan.src_root) for p in videos.rglob("*") if p.is_file())
        if videos.is_dir()
        else []
    )


# |v| of v = 2q/255 - 1 is |2q - 255| / 255, so "unit within tolerance" is a range on the integer sum
# of squares, which a lookup table gives without any float or temporary arrays.
_SQUARES = ((2 * np.arange(256, dtype=np.int32) - 255) ** 2).astype(np.int32)
_UNIT_RANGE = (((1.0 - UNIT_TOLERANCE) * 255.0) ** 2, ((1.0 + UNIT_TOLERANCE) * 255.0) ** 2)


def _check_unit_normals(cells: list[dict], rel: str, key: str, chunk: int = 256) -> None:
    """Every stored pixel of these PNG cells decodes to a unit vector or is (0, 0, 0); bounded memory."""
    lo, hi = _UNIT_RANGE
    for start in range(0, len(cells), chunk):
        q = np.stack([_decode_image_bytes(c["bytes"]) for c in cells[start : start + chunk]])
        sq = _SQUARES[q].sum(axis=-1, dtype=np.int32)
        bad = ((sq < lo) | (sq > hi)) & q.any(axis=-1)
        if bad.any():
            i = int(np.flatnonzero(bad.reshape(len(q), -1).any(axis=1))[0])
            raise RuntimeError(
                f"validation: {rel} row {start + i} key {key}: {int(bad[i].sum())} pixels decode to non-unit vectors"
            )


def validate_output(plan: _Plan) -> None:
    """Frame counts match the source, every stored normal decodes to unit length or is invalid, and
    every normal image key holds exactly its normal key's pixels."""
    import pyarrow.parquet as pq
    import torch
    from lerobot.datasets import LeRobotDataset

    same_as = {plan.normal_image_keys[cam]: plan.normal_keys[cam] for cam in plan.normal_image_keys}
    total = 0
    for rel in plan.data_files:
        src_rows = pq.read_metadata(plan.src_root / rel).num_rows
        table = pq.read_table(plan.out_root / rel, columns=list(plan.new_features))
        if table.num_rows != src_rows:
            raise RuntimeError(f"validation: {rel} has {table.num_rows} rows, the source has {src_rows}")
        total += table.num_rows
        for key in plan.new_features:
            if key in same_as:
                image, normal = table.column(key).to_pylist(), table.column(same_as[key]).to_pylist()
                bad = [
                    i for i, (a, b) in enumerate(zip(image, normal, strict=True)) if a["bytes"] != b["bytes"]
                ]
                if bad:
                    raise RuntimeError(
                        f"validation: {rel} row {bad[0]} key {key}: differs from {same_as[key]} "
                        f"({len(bad)} rows); both must hold the same normals"
                    )
            else:
                _check_unit_normals(table.column(key).to_pylist(), rel, key)
    if total != plan.total_frames:
        raise RuntimeError(f"validation: output has {total} frames, the source has {plan.total_frames}")
    ds = LeRobotDataset(plan.out_repo_id, root=plan.out_root)
    if len(ds) != plan.total_frames:
        raise RuntimeError(f"validation: LeRobotDataset reads {len(ds)} frames, expected {plan.total_frames}")
    for idx in {0, len(ds) - 1}:
        item = ds[idx]
        for key, spec in plan.new_features.items():
            h, w, _ = spec["shape"]
            if key not in item or tuple(item[key].shape) != (3, h, w):
                raise RuntimeError(f"validation: frame {idx} lacks {key!r} of shape (3, {h}, {w})")
            if key in same_as and not torch.equal(item[key], item[same_as[key]]):
                raise RuntimeError(f"validation: frame {idx}: LeRobot reads {key!r} unlike {same_as[key]!r}")


def image_policy_input_features(features: dict[str, dict]) -> dict[str, dict]:
    """``--policy.input_features`` for LeRobot's image policies (ACT, Diffusion, ...) on a dataset.

    LeRobot 0.6.1 gives a policy every feature ``dataset_to_policy_features`` finds, and its image
    policies take every VISUAL one as a camera. Kept here: the 3-channel cameras that are not
    ``observation.normal*`` (RGB cameras and ``observation.images.<cam>_normal``) and the state /
    environment-state vectors, with LeRobot's own types and (C, H, W) shapes, as JSON-ready dicts. Left
    out: depth cameras (one channel; ACT's ResNet takes three) and ``observation.normal*`` (the same
    pixels as the normal image keys, which would reach the policy as a second copy of each).
    """
    from lerobot.configs import FeatureType
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_normals.transforms import DEPTH_SUFFIX, IMAGE_PREFIX, NORMAL_KEY

    selected = {}
    for key, ft in dataset_to_policy_features(features).items():
        is_depth = bool((features[key].get("info") or {}).get("is_depth_map")) or (
            key.startswith(IMAGE_PREFIX) and key.endswith(DEPTH_SUFFIX)
        )
        is_normal = key == NORMAL_KEY or key.startswith(NORMAL_KEY + ".")
        if (
            ft.type is FeatureType.VISUAL
            and not (is_depth or is_normal)
            and ft.shape[0] == 3
            or ft.type in (FeatureType.STATE, FeatureType.ENV)
        ):
            selected[key] = {"type": ft.type.value, "shape": list(ft.shape)}
    return selected


def annotate(cfg: AnnotateConfig) -> Path:
    """Run the annotation; returns the output root. See the module docstring."""
    from tqdm import tqdm

    from lerobot_normals.transforms import NormalAnnotator

    plan = plan_annotation(cfg)
    annotator = NormalAnnotator(
        estimator=cfg.estimator,
        estimator_options=cfg.estimator_options,
        cameras=plan.cameras,
        intrinsics=cfg.intrinsics,
        fovy_deg=cfg.fovy_deg,
        camera_model=cfg.camera_model,
        distortion=cfg.distortion,
        camera_info={cam: c for cam, c in plan.cameras_used.items() if c is not None},
    )
    annotator.estimator.load()  # a learned estimator's missing weights fail here, before any output
    resumed = _prepare_output(plan)
    import pyarrow.parquet as pq

    todo, done_frames = [], 0
    for rel in plan.data_files:
        if (plan.out_root / rel).is_file() and _sidecar_path(plan, rel).is_file():
            done_frames += pq.read_metadata(plan.out_root / rel).num_rows
        else:
            todo.append(rel)
    if resumed:
        logger.info(
            "resuming: %d of %d data files already annotated",
            len(plan.data_files) - len(todo),
            len(plan.data_files),
        )
    source = _FrameSource(plan)
    start = time.perf_counter()
    with tqdm(
        total=plan.total_frames,
        initial=done_frames,
        unit="frame",
        desc=f"annotate ({cfg.estimator})",
        dynamic_ncols=True,
        smoothing=0.1,
    ) as pbar:
        delay = float(os.environ.get(FILE_DELAY_ENV, "0") or 0)
        for rel in todo:
            _annotate_file(plan, rel, source, annotator, pbar)
            if delay:
                time.sleep(delay)
    elapsed = time.perf_counter() - start
    for rel in _video_files(plan):
        _copy_file(plan, rel)
    _write_metadata(plan)
    if not cfg.skip_validation:
        validate_output(plan)
    # Done: remove the progress directory (progress.json last, so a kill here stays resumable).
    progress_dir = plan.out_root / PROGRESS_DIR
    for child in sorted(progress_dir.iterdir()):
        if child.name != PROGRESS_FILE:
            shutil.rmtree(child) if child.is_dir() else child.unlink()
    (progress_dir / PROGRESS_FILE).unlink()
    progress_dir.rmdir()
    frames = plan.total_frames - done_frames
    if frames and elapsed > 0:
        logger.info("annotated %d frames in %.1f s (%.0f frames/s)", frames, elapsed, frames / elapsed)
    print(f"wrote {plan.out_root} ({plan.total_frames} frames, keys {list(plan.new_features)})")
    if plan.normal_image_keys:
        info = json.loads((plan.out_root / "meta/info.json").read_text())
        selected = json.dumps(image_policy_input_features(info["features"]))
        print(
            "LeRobot image policies (ACT, Diffusion Policy, VQ-BeT, SmolVLA) take every image feature as a "
            "camera; train them on RGB, normal images and state (no depth, no second copy of the normals) with\n"
            f"  --policy.input_features='{selected}'"
        )
    if cfg.push_to_hub:
        from lerobot.datasets import LeRobotDataset

        LeRobotDataset(plan.out_repo_id, root=plan.out_root).push_to_hub(private=cfg.private)
    return plan.out_root


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``lerobot-normals annotate``; returns a process exit code."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        cfg = draccus.parse(AnnotateConfig, args=argv)
    except draccus.ParsingError as err:  # e.g. --normal_image_keys=maybe: a usage error, not a crash
        print(f"lerobot-normals annotate: error: {err}", file=sys.stderr)
        return 2
    from lerobot_normals.normals.estimators import WeightsDownloadError

    try:
        annotate(cfg)
    except (ValueError, WeightsDownloadError) as err:  # bad input, or a learned estimator's weights offline
        print(f"lerobot-normals annotate: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
