"""A copy of a LeRobotDataset with surface normals added (the work of ``lerobot-normals annotate``).

What it writes: a NEW dataset (the source is only read) with every source feature copied as is
(parquet columns carried over unchanged, video files copied byte for byte, same chunk/file layout,
same episode metadata) plus ``observation.normal`` (one camera) or ``observation.normal.<cam>``
(several), stored as lossless PNG ``image`` features (``encode_normals``: round((n+1)/2*255),
invalid = 0), never as video, with per-episode and global stats so ``lerobot-train`` (which patches
ImageNet stats into every camera key) can read it. The finished dataset carries
``meta/normals_annotate.json`` (the settings and the source's fingerprint).

Normals for LeRobot's own image policies (``normal_image_keys``): each camera's normals are also
written as ``observation.images.<cam>_normal``, the same kind of lossless PNG ``image`` feature, which
LeRobot reads back as a float (3, H, W) image in [0, 1], the storage encoding (n + 1) / 2 with invalid
pixels 0, as it reads any camera. ACT, Diffusion Policy, VQ-BeT and SmolVLA take any
``observation.images.<name>`` as a camera, and ``normal_estimation`` with ``image_keys`` gives the same
values live. The pixels are stored twice, once per key, on purpose: a LeRobot v3 dataset holds one
parquet column per feature and has no way to let two keys share one, and both keys are needed, because
``observation.normal*`` is what this project reads (``visuo_normal``, ``pretrain``, the validation
below) and its meaning stays as it is, while ``observation.images.<cam>_normal`` is the LeRobot camera
convention (as ``<cam>_depth`` is for depth) that robots, env processors and LeRobot's policies follow.
The cost is the normal PNG column once more, a copy of the same bytes (encoded once, written twice).
A source that has normal keys already (``lerobot-normals generate`` stores the sim's rendered ones) is
refused unless ``overwrite``, which recomputes them with the chosen estimator in the copy.
LeRobot 0.6.1's policies take *every* image feature as a camera, so train them with the
``--policy.input_features`` that :func:`image_policy_input_features` gives (the command prints it): RGB
cameras, normal images and state, without the depth cameras (one channel, which ACT's ResNet cannot
take) and without ``observation.normal*`` (the same pixels a second time).

Why it is resumable and never leaves half a dataset: :mod:`lerobot_normals.datasets.derived`. The work
is cut into blocks (:func:`plan_blocks`, the one plan of both executors): by default each source data
file is one block and one unit (its output parquet file, with its episodes' stats as the record). With
``--block_frames=N`` a file longer than N frames is cut into consecutive slices of whole episodes of at
most N frames (an episode longer than N is one slice of its own); each slice is a unit of its own (its
part, the normal columns of its rows, under the progress folder, and its episodes' stats as the record),
so a killed run redoes only the unrecorded slices, and once all of a file's slices are recorded its
output data file is assembled from the parts in row order by the same writer a whole file goes through
(:func:`_write_data_file`), with the source's columns read again: the same bytes and the same record as
a whole-file block, so the output does not depend on N. Everything is checked before any work starts
(:func:`plan_annotation`); the metadata is written last, the output is read back
(:func:`validate_output`) and only then renamed to ``output_root``.

Limits: a slice is never less than one episode (episodes are what the stats and LeRobot's metadata are
kept by); each slice reads its file's index and estimator-input columns whole, then keeps its rows
(cheap for a video-backed source, ~84 bytes a frame; for PNG image cameras that column is most of the
file, so a file of k slices is read about k times); a file is assembled in the driver, one file at a
time, holding it in memory as a whole-file block does.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_normals.datasets.derived import (
    DerivedDataset,
    check_output_root,
    check_source_files,
    check_source_root,
    decode_image,
    encode_png,
    merge_episode_records,
    select_cameras,
    stats_by_episode,
    write_episode_stats,
    write_global_stats,
)
from lerobot_normals.fileio import atomic_write
from lerobot_normals.normals.estimators.settings import ESTIMATION_FIELDS, NormalEstimationSettings

__all__ = [
    "MANIFEST",
    "NORMAL_FEATURE_INFO",
    "NORMAL_IMAGE_FEATURE_INFO",
    "AnnotateOptions",
    "annotate",
    "Block",
    "annotate_block",
    "block_done",
    "episode_slices",
    "finish_annotation",
    "image_policy_input_features",
    "make_annotator",
    "plan_annotation",
    "plan_blocks",
    "validate_output",
]

logger = logging.getLogger("lerobot_normals.annotate")

MANIFEST = "meta/normals_annotate.json"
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
# How annotate's users spell the estimation settings (its flags are the field names).
_FLAGS = {name: f"--{name}" for name in ESTIMATION_FIELDS}
# The options that decide the output's bytes (a resume must agree on them).
_OUTPUT_OPTIONS = (
    "estimator",
    "estimator_options",
    "camera",
    "intrinsics",
    "fovy_deg",
    "camera_model",
    "distortion",
    "png_compress_level",
    "normal_image_keys",
)


@dataclass
class AnnotateOptions(NormalEstimationSettings):
    """What to annotate and how (``lerobot-normals annotate``'s flags are ``--<field>=<value>``).

    The estimator and camera settings (``--estimator``, ``--estimator_options``, ``--intrinsics``,
    ``--fovy_deg``, ``--camera_model``, ``--distortion``) are inherited from
    :class:`~lerobot_normals.normals.estimators.NormalEstimationSettings`, which declares and checks them
    for every user of an estimator; with neither intrinsics nor a FOV, the camera recorded in the source's
    feature info (``info.camera``, which ``lerobot-normals generate`` writes) is used.
    """

    # Source dataset: a local root (with any repo_id) or a Hub repo id.
    repo_id: str | None = None
    root: str | None = None
    # Where the new dataset goes (must not exist, unless it is a finished annotation of the same source with
    # the same settings, which is left as it is); the work goes to <output_root>.partial until it is complete.
    output_root: str | None = None
    # repo id of the new dataset (default: <repo_id>_normals); used for --push_to_hub.
    output_repo_id: str | None = None
    # Camera name(s), the suffix of observation.images.<camera>; comma separated for several.
    # None = every RGB camera. One camera -> observation.normal, several -> observation.normal.<camera>.
    camera: str | None = None
    # Frames per estimator call.
    batch_size: int = 64
    # Frames per block at most (the executors' unit of work): None = one block per source data file; N cuts
    # each longer file into consecutive slices of whole episodes of <= N frames (an episode longer than N is
    # one slice), assembled into the same output data file. Same output bytes whatever N.
    block_frames: int | None = None
    # Who runs the blocks (data files, or --block_frames slices): local (this process, one after another;
    # needs nothing more) or ray
    # (a Ray Data actor pool, one estimator load per actor; needs the [ray] extra). Same output bytes.
    executor: str = "local"
    # --executor=ray: actors in the pool, and GPUs each one reserves (0: CPU only; 0.5: two per GPU).
    num_workers: int = 2
    gpus_per_worker: float = 0.0
    # zlib level of the PNG frames (lossless at every level; 1 is fastest).
    png_compress_level: int = 1
    # Skip the final read-back validation (not recommended).
    skip_validation: bool = False
    # Also write each camera's normals as observation.images.<camera>_normal (same PNG pixels as
    # observation.normal*), the camera key LeRobot's own image policies (ACT, Diffusion, ...) take.
    normal_image_keys: bool = False
    # Recompute the normal keys the source already has (observation.normal[.<camera>], and with
    # --normal_image_keys the image keys), replacing their pixels, stats and feature info in the copy: e.g.
    # a generated dataset's rendered normals redone with --estimator. Without it such a source is refused.
    overwrite: bool = False

    def output_repo(self) -> str:
        """The new dataset's repo id: ``output_repo_id``, else ``<source repo id>_normals``."""
        return self.output_repo_id or f"{self.source_repo()}_normals"

    def source_repo(self) -> str:
        """The source's repo id: ``repo_id``, else ``local/<root folder name>``."""
        return self.repo_id or f"local/{Path(self.root or '').name}"


# ---------------------------------------------------------------------------------------------
# Planning and validation (everything that can fail does so before any work starts)
# ---------------------------------------------------------------------------------------------


@dataclass
class _Plan:
    cfg: AnnotateOptions
    src_root: Path
    out_root: Path
    repo_id: str
    out_repo_id: str
    info: dict
    cameras: list[str]
    normal_keys: dict[str, str]  # camera -> output key
    read_keys: dict[str, str]  # camera -> the source key the estimator reads
    data_files: list[Path]  # relative to src_root
    blocks: list[Block]  # the block plan of every executor (plan_blocks), in data-file and row order
    total_frames: int
    ds: DerivedDataset
    new_features: dict = field(default_factory=dict)
    # camera -> observation.images.<camera>_normal (empty without --normal_image_keys)
    normal_image_keys: dict[str, str] = field(default_factory=dict)
    # camera -> the Camera its frames are estimated with (None: a 60 degree pinhole is assumed)
    cameras_used: dict = field(default_factory=dict)


EXECUTORS = ("local", "ray")


def _check_executor(cfg: AnnotateOptions) -> None:
    """``--executor`` and its pool settings; ``--executor=ray`` without Ray installed is one clear error."""
    if cfg.executor not in EXECUTORS:
        raise ValueError(f"--executor must be one of {list(EXECUTORS)}, got {cfg.executor!r}")
    if cfg.executor != "ray":
        return
    if isinstance(cfg.num_workers, bool) or not isinstance(cfg.num_workers, int) or cfg.num_workers < 1:
        raise ValueError(
            f"--num_workers must be an integer >= 1 (Ray actors in the pool), got {cfg.num_workers!r}"
        )
    if not cfg.gpus_per_worker >= 0:
        raise ValueError(f"--gpus_per_worker must be >= 0 (0: CPU only), got {cfg.gpus_per_worker!r}")
    from lerobot_normals.datasets.annotate_ray import require_ray

    require_ray()


def _load_source(cfg: AnnotateOptions) -> tuple[Any, Path]:
    from lerobot.datasets import LeRobotDatasetMetadata

    if cfg.repo_id is None and cfg.root is None:
        raise ValueError(
            "give the source dataset with --root=<local dataset dir> and/or --repo_id=<hub repo id>"
        )
    repo_id = cfg.source_repo()
    if cfg.root is not None:
        root = check_source_root(cfg.root, "--root")
        return LeRobotDatasetMetadata(repo_id, root=root), root
    # Hub dataset: let LeRobot download it into its cache (read-only for us).
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset(repo_id)
    return ds.meta, Path(ds.root)


def plan_annotation(cfg: AnnotateOptions) -> _Plan:
    """Resolve and check every input; raises ValueError naming the offending flag or key. Writes nothing."""
    from lerobot_normals.normals.cameras import Camera
    from lerobot_normals.transforms import (
        IMAGE_PREFIX,
        NormalAnnotator,
        depth_key,
        image_key,
        normal_image_key,
        normal_key,
        recorded_cameras,
    )

    if cfg.output_root is None:
        raise ValueError("--output_root is required: the annotated dataset is written to a new directory")
    if cfg.batch_size < 1:
        raise ValueError(f"--batch_size must be >= 1, got {cfg.batch_size}")
    _check_executor(cfg)
    if cfg.block_frames is not None and (
        isinstance(cfg.block_frames, bool) or not isinstance(cfg.block_frames, int) or cfg.block_frames < 1
    ):
        raise ValueError(
            f"--block_frames must be an integer >= 1 (the most frames per block; leave it out for one block "
            f"per data file), got {cfg.block_frames!r}"
        )
    if not 0 <= cfg.png_compress_level <= 9:
        raise ValueError(f"--png_compress_level must be in 0..9, got {cfg.png_compress_level}")
    cfg.check(flags=_FLAGS, registry=False)  # the estimation settings (the estimator itself just below)
    if not isinstance(cfg.overwrite, bool):
        raise ValueError(f"--overwrite must be true or false, got {cfg.overwrite!r}")
    if not isinstance(cfg.normal_image_keys, bool):
        raise ValueError(
            f"--normal_image_keys must be true or false, got {cfg.normal_image_keys!r}; true also writes "
            "observation.images.<camera>_normal for LeRobot's image policies"
        )
    estimator = cfg.make_estimator()  # validates the name and the options

    meta, src_root = _load_source(cfg)
    features = meta.features
    depth_keys = list(meta.depth_keys)
    out_root = check_output_root(src_root, cfg.output_root, "--output_root")
    check_source_files(meta, src_root)

    camera_keys = select_cameras(features, cfg.camera, "--camera")
    legacy = [k for k in camera_keys if not k.startswith(IMAGE_PREFIX)]
    if legacy:
        raise ValueError(
            f"--camera: {legacy} is not a camera named '{IMAGE_PREFIX}<camera>', which annotate needs to name the "
            f"normal key after it; rename the feature, or give the cameras with --camera=<name>"
        )
    cameras = [k.removeprefix(IMAGE_PREFIX) for k in camera_keys]
    multi = len(cameras) > 1
    read_keys, normal_keys, image_keys = {}, {}, {}
    for cam in cameras:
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
        if out_key in features and not cfg.overwrite:
            raise ValueError(
                f"the source dataset already has a feature {out_key!r}; nothing to annotate (--overwrite=true "
                "recomputes it with --estimator)"
            )
        read_keys[cam], normal_keys[cam] = key, out_key
        if cfg.normal_image_keys:
            image_keys[cam] = normal_image_key(cam)
            if image_keys[cam] in features and not cfg.overwrite:
                raise ValueError(
                    f"the source dataset already has a feature {image_keys[cam]!r}, which "
                    "--normal_image_keys=true would write; annotate without it or from a source without it"
                )
    # The camera each frame is estimated with, resolved by the annotator itself (NormalAnnotator.camera_for:
    # explicit intrinsics, the recorded camera, a FOV), and recorded with its normals.
    recorded = recorded_cameras(features)
    resolver = NormalAnnotator.from_settings(cfg, cameras, camera_info=recorded)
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
    settings = {k: v for k, v in asdict(cfg).items() if k in _OUTPUT_OPTIONS}
    if cfg.overwrite:  # recorded only when set, so annotations made before the option keep their settings
        settings["overwrite"] = True
    settings["cameras"] = cameras
    settings["cameras_used"] = {
        c: None if used is None else used.to_info() for c, used in cameras_used.items()
    }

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
    ds = DerivedDataset(
        src_root,
        out_root,
        job="annotate",
        settings=settings,
        manifest=MANIFEST,
        legacy=[out_root / ".annotate"],
    )
    return _Plan(
        cfg=cfg,
        src_root=src_root,
        out_root=out_root,
        repo_id=repo_id,
        out_repo_id=cfg.output_repo_id or f"{repo_id}_normals",  # repo_id: the metadata's
        info=json.loads((src_root / "meta/info.json").read_text()),
        cameras=cameras,
        normal_keys=normal_keys,
        read_keys=read_keys,
        data_files=data_files,
        blocks=plan_blocks(src_root, data_files, cfg.block_frames),
        total_frames=int(meta.total_frames),
        ds=ds,
        new_features=new_features,
        normal_image_keys=image_keys,
        cameras_used=cameras_used,
    )


# ---------------------------------------------------------------------------------------------
# Reading frames, estimating, encoding
# ---------------------------------------------------------------------------------------------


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
            arrays = [decode_image(c["bytes"]) for c in cells]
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
        return torch.stack(frames).float()


@dataclass(frozen=True)
class Block:
    """One unit of work of every executor: rows ``start:stop`` of source data file ``rel``, whole episodes.

    ``parts == 1``: the whole file, written straight to its output data file (unit ``rel``, as before
    ``--block_frames``); else slice ``part`` of ``parts``, written as a part (unit :attr:`unit`) that
    :func:`_assemble_file` puts together with the file's other parts.
    """

    rel: Path
    start: int
    stop: int
    part: int = 0
    parts: int = 1

    @property
    def frames(self) -> int:
        return self.stop - self.start

    @property
    def whole(self) -> bool:
        return self.parts == 1

    @property
    def unit(self) -> str:
        """The block's unit (and record) name: the data file, or
        ``<data file>/rows-<start>-<stop>.parquet`` for a slice."""
        return str(self.rel) if self.whole else f"{self.rel}/rows-{self.start:09d}-{self.stop:09d}.parquet"

    @property
    def label(self) -> str:
        """How messages name the block: the data file, and the rows of a slice."""
        return str(self.rel) if self.whole else f"{self.rel} rows {self.start}:{self.stop}"


def episode_slices(episode_index: np.ndarray, block_frames: int | None) -> list[tuple[int, int]]:
    """Consecutive ``(start, stop)`` row ranges of one data file, each of whole episodes and at most
    ``block_frames`` rows, except that an episode longer than that is one range of its own; None (or a
    file no longer than ``block_frames``): one range, the whole file. ``ValueError`` if an episode's rows
    are not contiguous (slicing would cut it)."""
    n = len(episode_index)
    if block_frames is None or n <= block_frames:
        return [(0, n)]
    episode_index = np.asarray(episode_index)
    cuts = np.flatnonzero(episode_index[1:] != episode_index[:-1]) + 1
    starts = np.concatenate([[0], cuts]).astype(int)
    stops = np.concatenate([cuts, [n]]).astype(int)
    if len(np.unique(episode_index[starts])) != len(starts):
        raise ValueError("an episode's rows are not contiguous in the data file, so it cannot be sliced")
    slices: list[tuple[int, int]] = []
    lo = hi = 0
    for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
        if hi > lo and b - lo > block_frames:
            slices.append((lo, hi))
            lo = a
        hi = b
    slices.append((lo, hi))
    return slices


def plan_blocks(src_root: Path, data_files: list[Path], block_frames: int | None) -> list[Block]:
    """The block plan of both executors: each data file whole (``block_frames`` None), or cut by
    :func:`episode_slices` into slices of whole episodes of at most ``block_frames`` frames."""
    import pyarrow.parquet as pq

    blocks: list[Block] = []
    for rel in data_files:
        if block_frames is None:
            blocks.append(Block(rel, 0, pq.read_metadata(src_root / rel).num_rows))
            continue
        episodes = pq.read_table(src_root / rel, columns=["episode_index"]).column("episode_index")
        try:
            ranges = episode_slices(episodes.to_numpy(), block_frames)
        except ValueError as err:
            raise ValueError(f"--block_frames: {rel}: {err}; annotate it without --block_frames") from err
        blocks += [Block(rel, a, b, i, len(ranges)) for i, (a, b) in enumerate(ranges)]
    return blocks


def _encode_rows(
    plan: _Plan, table: Any, source: _FrameSource, annotator: Any, pbar: Any
) -> tuple[dict[str, Any], dict]:
    """Normals of every row of ``table`` (a source data file, or a slice of one) -> the PNG column of
    each normal key (not the normal image keys, which repeat them) and their per-episode stats."""
    import pyarrow as pa
    import torch

    from lerobot_normals.normals.codec import encode_normals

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
    columns: dict[str, Any] = {}
    stats: dict[str, dict] = {}
    for key, chunks in encoded.items():
        q = np.concatenate(chunks)
        cells = [
            {
                "bytes": encode_png(q[i].transpose(1, 2, 0), plan.cfg.png_compress_level),
                "path": f"frame-{int(frame_index[i]):06d}.png",
            }
            for i in range(n)
        ]
        columns[key] = pa.array(cells, type=_image_type())
        stats[key] = stats_by_episode(q, episode_index)
    return columns, stats


def _image_type() -> Any:
    import datasets

    return datasets.Features({"x": datasets.Image()}).arrow_schema.field("x").type


def _write_data_file(plan: _Plan, table: Any, normals: dict[str, Any], stats: dict, dst: Path) -> dict:
    """The one writer of output data files: source data file ``table`` with the normal columns
    ``normals`` (one array per normal key) appended, atomically to ``dst``; returns the file's record
    (``stats`` with the normal image keys' entries added)."""
    import datasets
    import pyarrow as pa
    import pyarrow.parquet as pq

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
    record = dict(stats)
    for name in schema.names:
        if name in same_as:
            columns.append(normals[same_as[name]])
            record[name] = stats[same_as[name]]
        elif name in plan.new_features:
            columns.append(normals[name])
        else:
            columns.append(table.column(name))
    out = pa.Table.from_arrays(columns, schema=schema)
    atomic_write(dst, lambda tmp: pq.write_table(out, tmp, compression="snappy", use_dictionary=True))
    return record


def _annotate_file(
    plan: _Plan, rel: Path, dst: Path, source: _FrameSource, annotator: Any, pbar: Any
) -> dict:
    """One source data file -> its output parquet file (atomically); returns its per-episode stats."""
    import pyarrow.parquet as pq

    table = pq.read_table(plan.src_root / rel)
    normals, stats = _encode_rows(plan, table, source, annotator, pbar)
    return _write_data_file(plan, table, normals, stats, dst)


def _annotate_slice(
    plan: _Plan, block: Block, dst: Path, source: _FrameSource, annotator: Any, pbar: Any
) -> dict:
    """One slice of a source data file -> its part (the normal columns only, atomically); returns the
    slice's per-episode stats. Reads only the columns the estimator needs, of the slice's rows."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = pq.read_schema(plan.src_root / block.rel).names
    wanted = {"index", "frame_index", "episode_index", *plan.read_keys.values()}
    table = read_rows(plan.src_root / block.rel, [c for c in names if c in wanted], block.start, block.stop)
    normals, stats = _encode_rows(plan, table, source, annotator, pbar)
    part = pa.table(normals)
    atomic_write(dst, lambda tmp: pq.write_table(part, tmp, compression="snappy", use_dictionary=True))
    return stats


def read_rows(path: Path, columns: list[str], start: int, stop: int):
    """Rows ``[start, stop)`` of parquet file ``path``'s ``columns``, reading only the row groups that
    hold them. Why: a slice of an image-in-parquet file read as the whole column and then sliced costs
    the whole file's images per slice (its memory, and the file's bytes once per slice); LeRobot v3
    writes one row group per episode and a slice is whole episodes, so this reads the slice's own."""
    import pyarrow.parquet as pq

    f = pq.ParquetFile(path)
    groups, first, offset = [], None, 0
    for i in range(f.metadata.num_row_groups):
        n = f.metadata.row_group(i).num_rows
        if offset < stop and offset + n > start:
            groups.append(i)
            first = offset if first is None else first
        offset += n
    if stop > offset or start < 0 or start > stop:
        raise ValueError(f"{path}: rows [{start}, {stop}) are not in its {offset} rows")
    if not groups:
        return f.schema_arrow.empty_table().select(columns)
    return f.read_row_groups(groups, columns=columns).slice(start - first, stop - start)


def _assemble_file(plan: _Plan, rel: Path, blocks: list[Block]) -> None:
    """Unit ``rel`` from its slices' parts, in row order, through the same writer as a whole file (the
    source columns read again, the normal columns concatenated into one array each), so the file's
    bytes and record are those of a whole-file block. Every part must be recorded (its commit point)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    ds = plan.ds
    if ds.is_done(str(rel)):
        return
    blocks = sorted(blocks, key=lambda b: b.start)
    if [b.start for b in blocks[1:]] != [b.stop for b in blocks[:-1]] or blocks[0].start != 0:
        raise RuntimeError(f"{rel}: the slices {[b.label for b in blocks]} do not cover the file in order")
    missing = [b.label for b in blocks if not ds.is_done(b.unit)]
    if missing:
        raise RuntimeError(
            f"{rel}: {len(missing)} slice(s) not annotated, e.g. {missing[0]}; run the command again"
        )

    def make(dst: Path) -> dict:
        table = pq.read_table(plan.src_root / rel)
        if table.num_rows != blocks[-1].stop:
            raise RuntimeError(f"{rel} has {table.num_rows} rows, its slices end at row {blocks[-1].stop}")
        parts = [pq.read_table(ds.part_path(b.unit)) for b in blocks]
        stats: dict[str, dict] = {}
        for b in blocks:
            for key, episodes in ds.record(b.unit).items():
                both = set(stats.get(key, {})) & set(episodes)
                if both:
                    raise RuntimeError(f"{rel}: episode {sorted(both)[0]} is in two slices of the file")
                stats.setdefault(key, {}).update(episodes)
        normals = {
            key: pa.concat_arrays([c for part in parts for c in part.column(key).chunks])
            for key in plan.normal_keys.values()
        }
        return _write_data_file(plan, table, normals, stats, dst)

    ds.unit(str(rel), make)


# ---------------------------------------------------------------------------------------------
# Metadata, validation
# ---------------------------------------------------------------------------------------------


def _write_metadata(plan: _Plan) -> None:
    ds = plan.ds
    per_episode = merge_episode_records(ds.record(str(rel)) for rel in plan.data_files)
    keys = list(plan.new_features)
    write_episode_stats(ds, per_episode, keys)  # meta/episodes: source rows plus stats/<key>/<stat>
    info = json.loads(json.dumps(plan.info))
    for key, spec in plan.new_features.items():
        info["features"][key] = {**spec, "shape": list(spec["shape"])}
    atomic_write(ds.work / "meta" / "info.json", json.dumps(info, indent=4) + "\n")
    write_global_stats(ds, per_episode, keys)


# |v| of v = 2q/255 - 1 is |2q - 255| / 255, so "unit within tolerance" is a range on the integer sum
# of squares, which a lookup table gives without any float or temporary arrays.
_SQUARES = ((2 * np.arange(256, dtype=np.int32) - 255) ** 2).astype(np.int32)
_UNIT_RANGE = (((1.0 - UNIT_TOLERANCE) * 255.0) ** 2, ((1.0 + UNIT_TOLERANCE) * 255.0) ** 2)


def _check_unit_normals(cells: list[dict], rel: str, key: str, chunk: int = 256) -> None:
    """Every stored pixel of these PNG cells decodes to a unit vector or is (0, 0, 0); bounded memory."""
    lo, hi = _UNIT_RANGE
    for start in range(0, len(cells), chunk):
        q = np.stack([decode_image(c["bytes"]) for c in cells[start : start + chunk]])
        sq = _SQUARES[q].sum(axis=-1, dtype=np.int32)
        bad = ((sq < lo) | (sq > hi)) & q.any(axis=-1)
        if bad.any():
            i = int(np.flatnonzero(bad.reshape(len(q), -1).any(axis=1))[0])
            raise RuntimeError(
                f"validation: {rel} row {start + i} key {key}: {int(bad[i].sum())} pixels decode to non-unit vectors"
            )


def validate_output(plan: _Plan, root: Path | None = None) -> None:
    """Read back the dataset at ``root`` (default: ``plan.out_root``): frame counts match the source,
    every stored normal decodes to unit length or is invalid, and every normal image key holds exactly
    its normal key's pixels."""
    import pyarrow.parquet as pq
    import torch
    from lerobot.datasets import LeRobotDataset

    root = plan.out_root if root is None else Path(root)
    same_as = {plan.normal_image_keys[cam]: plan.normal_keys[cam] for cam in plan.normal_image_keys}
    total = 0
    for rel in plan.data_files:
        src_rows = pq.read_metadata(plan.src_root / rel).num_rows
        table = pq.read_table(root / rel, columns=list(plan.new_features))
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
    ds = LeRobotDataset(plan.out_repo_id, root=root)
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


# ---------------------------------------------------------------------------------------------
# The job
# ---------------------------------------------------------------------------------------------


class _NoProgress:
    def update(self, n: int) -> None:
        pass


def make_annotator(plan: _Plan) -> Any:
    """The plan's :class:`~lerobot_normals.transforms.NormalAnnotator` (its estimator not loaded yet)."""
    from lerobot_normals.transforms import NormalAnnotator

    camera_info = {cam: c for cam, c in plan.cameras_used.items() if c is not None}
    return NormalAnnotator.from_settings(plan.cfg, plan.cameras, camera_info=camera_info)


def annotate_block(
    plan: _Plan,
    block: Block,
    source: _FrameSource,
    annotator: Any,
    progress: Any = None,
    after_write: Any = None,
) -> dict:
    """One block, the unit of work of every executor: a whole source data file -> its output data file
    in the work folder, or a slice of one -> its part; then its record (the rows' per-episode stats),
    unless the record exists already (or, for a slice, its file is assembled already).

    ``progress.update(frames)`` is called as frames are done; ``after_write()`` (a test hook) between the
    file's write and its record. Reads only the source, so any process may run any block, and again.
    """
    progress = _NoProgress() if progress is None else progress
    ds = plan.ds
    if block.whole:

        def make(dst: Path) -> dict:
            record = _annotate_file(plan, block.rel, dst, source, annotator, progress)
            if after_write is not None:
                after_write()
            return record

        return ds.unit(block.unit, make)
    if ds.is_done(str(block.rel)):
        return {}

    def make_part(dst: Path) -> dict:
        record = _annotate_slice(plan, block, dst, source, annotator, progress)
        if after_write is not None:
            after_write()
        return record

    return ds.unit(block.unit, make_part, path=ds.part_path(block.unit))


def block_done(plan: _Plan, block: Block) -> bool:
    """``block`` has its record, or (a slice) its data file is assembled already."""
    return plan.ds.is_done(block.unit) or plan.ds.is_done(str(block.rel))


def annotate(cfg: AnnotateOptions) -> Path:
    """Run (or resume, or find finished) the annotation; returns the output root. See the module docstring."""
    import time

    from tqdm import tqdm

    plan = plan_annotation(cfg)
    ds = plan.ds
    if ds.finished():
        return plan.out_root
    annotator = None
    if cfg.executor == "local":
        annotator = make_annotator(plan)
        annotator.estimator.load()  # a learned estimator's missing weights fail here, before any output
    if not ds.open():
        return plan.out_root  # a killed run's last step (the rename) is done now

    todo = [block for block in plan.blocks if not block_done(plan, block)]
    done_frames = sum(block.frames for block in plan.blocks if block not in todo)
    if ds.resumed:
        logger.info(
            "resuming: %d of %d blocks already annotated", len(plan.blocks) - len(todo), len(plan.blocks)
        )
    start = time.perf_counter()
    with tqdm(
        total=plan.total_frames,
        initial=done_frames,
        unit="frame",
        desc=f"annotate ({cfg.estimator}, {cfg.executor})",
        dynamic_ncols=True,
        smoothing=0.1,
    ) as pbar:
        if annotator is not None:
            source = _FrameSource(plan)
            for block in todo:
                annotate_block(plan, block, source, annotator, pbar)
        else:
            from lerobot_normals.datasets.annotate_ray import run_blocks

            run_blocks(plan, todo, pbar)
    elapsed = time.perf_counter() - start
    finish_annotation(plan)
    frames = plan.total_frames - done_frames
    if frames and elapsed > 0:
        logger.info("annotated %d frames in %.1f s (%.0f frames/s)", frames, elapsed, frames / elapsed)
    return plan.out_root


def finish_annotation(plan: _Plan) -> None:
    """After every block is done: assemble each sliced data file from its parts (:func:`_assemble_file`),
    copy the other source files, merge the metadata and the statistics from the data files' records,
    validate, publish. The same for every executor (it reads only the records and the parts)."""
    ds = plan.ds
    missing = [block.label for block in plan.blocks if not block_done(plan, block)]
    if missing:
        raise RuntimeError(f"{len(missing)} block(s) not annotated, e.g. {missing[0]}; run the command again")
    slices: dict[Path, list[Block]] = {}
    for block in plan.blocks:
        if not block.whole:
            slices.setdefault(block.rel, []).append(block)
    for rel, blocks in slices.items():
        _assemble_file(plan, rel, blocks)
    rewritten = {str(rel) for rel in plan.data_files} | {"meta/info.json", "meta/stats.json"}
    rewritten |= {
        str(p.relative_to(plan.src_root)) for p in (plan.src_root / "meta/episodes").rglob("*.parquet")
    }
    for rel in ds.source_files(exclude=rewritten):
        ds.copy(rel)
    _write_metadata(plan)
    if not plan.cfg.skip_validation:
        validate_output(plan, ds.work)
    ds.publish({"keys": list(plan.new_features), "frames": plan.total_frames})
