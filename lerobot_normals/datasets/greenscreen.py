"""A green-screen-augmented copy of a LeRobot dataset (the work of ``lerobot-normals augment``).

For inspection and Hub upload; training itself should augment on the fly (``greenscreen_augment``).

What it writes: a new dataset where the chosen RGB cameras show new backgrounds behind what the key
colour (or a stored mask) marks as foreground; every other file (normals, depth, state, actions,
other cameras, videos of other cameras) is copied byte for byte. The augmented cameras' statistics
are recomputed exactly, per episode in ``meta/episodes`` and globally in ``meta/stats.json``. The
finished dataset carries ``meta/greenscreen_augment.json`` (settings, augmented keys, files, the
augmenter's counters).

How it stays safe and resumable: :mod:`lerobot_normals.datasets.derived` (the source is only read,
and checked first: a missing or damaged data or video file is named before anything is written; the
work goes to ``<output_root>.partial``, one unit per output file, renamed when complete). A unit
is a data parquet file (every augmented image camera in it) or one augmented camera's video file.
Each camera's randomness in a file depends only on the seed, the camera and the file, so a resumed
run writes the same frames as an uninterrupted one.
"""

from __future__ import annotations

import logging
import tempfile
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_normals.constants import KEY_GREEN_RGB
from lerobot_normals.datasets.derived import (
    DerivedDataset,
    check_output_root,
    check_source_files,
    check_source_root,
    decode_png_cells,
    encode_png,
    merge_episode_records,
    partial_dir,
    select_cameras,
    source_metadata,
    stats_by_episode,
    write_episode_stats,
    write_global_stats,
)
from lerobot_normals.fileio import atomic_write

__all__ = ["MANIFEST", "AugmentOptions", "augment_dataset", "preview_augmentation"]

logger = logging.getLogger(__name__)

MANIFEST = "meta/greenscreen_augment.json"
# Fields of AugmentOptions that do not change the output's bytes (kept out of the fingerprint).
_NOT_IN_FINGERPRINT = ("root", "output_root", "batch_size")


@dataclass
class AugmentOptions:
    """What the augmented copy is made of (``lerobot-normals augment``'s flags, ``--<field>=<value>``)."""

    root: str = ""  # source dataset folder (read only)
    # where the augmented copy goes; must not exist (or be a finished copy with the same flags)
    output_root: str = ""
    # camera name(s), comma separated ("wrist" or "observation.images.wrist"); default all RGB
    camera: str | None = None
    backgrounds: str = "procedural"
    background_dir: str | None = None  # for --backgrounds=folder
    mask_source: str = "chroma"  # "chroma" or "given" (needs --mask_key)
    # dataset key holding the background mask (image feature), for --mask_source=given
    mask_key: str | None = None
    mask_is_foreground: bool = False
    p: float = 1.0  # probability per frame
    seed: int = 0
    key_rgb: list[int] | None = None  # default: estimated per frame (augment/keying.py); "[r,g,b]": fixed
    # "normalized" (default: luminance-normalised chroma, tolerances rel_*, for real unevenly lit screens)
    # or "absolute" (plain CbCr distance, tol_*: with --key_rgb=[0,177,64] the old studio keyer)
    chroma: str = "normalized"
    rel_inner: float = 0.35
    rel_outer: float = 0.6
    # what the screen is near, for the per-frame key estimate ([0,71,187] for a blue screen)
    nominal_rgb: list[int] = field(default_factory=lambda: list(KEY_GREEN_RGB))
    tol_inner: float = 30.0
    tol_outer: float = 48.0
    spill: bool = True
    batch_size: int = 64

    def output_settings(self) -> dict[str, Any]:
        """The options that decide the output's bytes (a resume must agree on these)."""
        return {
            k: v for k, v in asdict(self).items() if k in _option_names() and k not in _NOT_IN_FINGERPRINT
        }


def _option_names() -> set[str]:
    from dataclasses import fields

    return {f.name for f in fields(AugmentOptions)}


def _build_augmenter(opts: AugmentOptions):  # noqa: ANN202  (a GreenScreenAugmenter)
    from lerobot_normals.augment.processor import build_augmenter

    aug = build_augmenter(
        p=opts.p, backgrounds=opts.backgrounds, background_dir=opts.background_dir, mask_source=opts.mask_source,
        key_rgb=opts.key_rgb, tol_inner=opts.tol_inner, tol_outer=opts.tol_outer, morph_radius=1,
        feather_sigma=0.7, spill=opts.spill, spill_band=2, min_key_fraction=0.002, chroma=opts.chroma,
        rel_inner=opts.rel_inner, rel_outer=opts.rel_outer, nominal_rgb=opts.nominal_rgb,
    )  # fmt: skip
    if opts.mask_source == "given":
        aug.mask_source.foreground = opts.mask_is_foreground
    return aug


def _generator(seed: int, key: str, rel: str):  # noqa: ANN202  (a torch.Generator)
    import torch

    return torch.Generator().manual_seed(zlib.crc32(f"{seed}:{key}:{rel}".encode()) + (seed << 32))


def _augment_frames(aug, frames: np.ndarray, masks: np.ndarray | None, gen, batch_size: int) -> np.ndarray:
    """uint8 (N, H, W, 3) -> uint8 (N, H, W, 3)."""
    import torch

    out = np.empty_like(frames)
    for s in range(0, len(frames), batch_size):
        x = torch.from_numpy(frames[s : s + batch_size]).permute(0, 3, 1, 2).float() / 255.0
        m = None if masks is None else torch.from_numpy(masks[s : s + batch_size])
        y = aug(x, m, generator=gen).images
        out[s : s + batch_size] = (
            (y.permute(0, 2, 3, 1) * 255.0).round().clamp(0, 255).to(torch.uint8).numpy()
        )
    return out


def _counters(aug) -> dict[str, int]:
    return dict(aug.stats())


def _since(after: dict[str, int], before: dict[str, int]) -> dict[str, int]:
    return {k: int(after[k]) - int(before.get(k, 0)) for k in after}


def _process_parquet(
    source: Path, rel: str, dst: Path, keys: list[str], opts: AugmentOptions, aug
) -> dict[str, Any]:
    """One data file: each augmented camera's PNG column replaced; returns the unit's record."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(source / rel)
    episodes = table.column("episode_index").to_numpy()
    masks = None
    if opts.mask_source == "given":
        if opts.mask_key not in table.column_names:
            raise ValueError(f"mask key {opts.mask_key!r} is not stored as an image column next to {keys}")
        masks = decode_png_cells(table.column(opts.mask_key).to_pylist(), "gray")
    before = _counters(aug)
    stats = {}
    for key in keys:
        column = table.column(key)
        cells = column.to_pylist()
        frames = decode_png_cells(cells, "rgb")
        if masks is not None and masks.shape[1:3] != frames.shape[1:3]:
            raise ValueError(
                f"mask {opts.mask_key} is {masks.shape[1:3]}, camera {key} is {frames.shape[1:3]}"
            )
        out = _augment_frames(aug, frames, masks, _generator(opts.seed, key, rel), opts.batch_size)
        new = pa.array(
            [{**c, "bytes": encode_png(img)} for c, img in zip(cells, out, strict=True)], type=column.type
        )
        table = table.set_column(table.column_names.index(key), table.schema.field(key), new)
        stats[key] = stats_by_episode(out.transpose(0, 3, 1, 2), episodes)
    atomic_write(dst, lambda tmp: pq.write_table(table, tmp))
    return {"stats": stats, "augmenter": _since(_counters(aug), before)}


def _video_episodes(ds: DerivedDataset, info: dict, key: str) -> dict[str, list[tuple[int, int, int]]]:
    """video file (relative) -> [(episode, first frame in the file, frames)] of camera ``key``."""
    import pyarrow.parquet as pq

    fps = float(info["fps"])
    out: dict[str, list[tuple[int, int, int]]] = {}
    prefix = f"videos/{key}/"
    for path in sorted((ds.source / "meta" / "episodes").rglob("*.parquet")):
        for row in pq.read_table(path).to_pylist():
            rel = info["video_path"].format(
                video_key=key, chunk_index=row[prefix + "chunk_index"], file_index=row[prefix + "file_index"]
            )
            start = round(float(row[prefix + "from_timestamp"]) * fps)
            out.setdefault(rel, []).append((int(row["episode_index"]), start, int(row["length"])))
    return out


def _process_video(
    ds: DerivedDataset, rel: str, dst: Path, key: str, opts: AugmentOptions, aug, info: dict, episodes
) -> dict[str, Any]:
    """One camera's video file: decoded, augmented, re-encoded with LeRobot's encoder; returns the record."""
    import av
    import cv2
    from lerobot.datasets.video_utils import encode_video_frames

    if opts.mask_source == "given":
        raise ValueError("--mask_source=given is supported for cameras stored as images, not videos")
    with av.open(str(ds.source / rel)) as container:
        frames = np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])
    episode_of_frame = np.full(len(frames), -1)
    for ep, start, length in episodes:
        episode_of_frame[start : start + length] = ep
    if (episode_of_frame < 0).any():
        raise RuntimeError(
            f"{rel}: {int((episode_of_frame < 0).sum())} of its {len(frames)} frames belong to no episode in "
            "meta/episodes"
        )
    before = _counters(aug)
    out = _augment_frames(aug, frames, None, _generator(opts.seed, key, rel), opts.batch_size)
    scratch = ds.progress_dir / "scratch"
    scratch.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=scratch) as frames_dir:
        for i, img in enumerate(out):
            cv2.imwrite(str(Path(frames_dir) / f"frame-{i:06d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))

        def encode(tmp: Path) -> None:
            encode_video_frames(frames_dir, tmp, int(info["fps"]), overwrite=True)
            with av.open(str(tmp)) as container:
                n_out = container.streams.video[0].frames or sum(1 for _ in container.decode(video=0))
            if n_out != len(frames):
                raise RuntimeError(f"re-encoded {rel} has {n_out} frames, expected {len(frames)}")

        atomic_write(dst, encode)
    stats = {key: stats_by_episode(out.transpose(0, 3, 1, 2), episode_of_frame)}
    return {"stats": stats, "augmenter": _since(_counters(aug), before)}


def _plan(opts: AugmentOptions) -> tuple[Path, Path, dict, list[str], Any]:
    """Check every option before any work: (source, output_root, info, camera keys, augmenter)."""
    import json

    source = check_source_root(opts.root, "--root")
    out = check_output_root(source, opts.output_root, "--output_root")
    check_source_files(source_metadata(source), source)
    if opts.mask_source == "given" and not opts.mask_key:
        raise ValueError("--mask_source=given needs --mask_key")
    if opts.batch_size < 1:
        raise ValueError(f"--batch_size must be >= 1, got {opts.batch_size}")
    info = json.loads((source / "meta" / "info.json").read_text())
    features = info["features"]
    if opts.mask_key is not None and opts.mask_key not in features:
        raise ValueError(f"--mask_key={opts.mask_key}: mask key {opts.mask_key!r} is not in the dataset")
    keys = [k for k in select_cameras(features, opts.camera, "--camera") if k != opts.mask_key]
    return source, out, info, keys, _build_augmenter(opts)  # the augmenter checks background and keying


def preview_augmentation(opts: AugmentOptions, n: int) -> Path:
    """The keying of ``n`` frames as a contact sheet, ``<output_root>.preview.png``, instead of the copy
    (:func:`lerobot_normals.augment.preview.write_preview`); nothing else is written. Returns its path."""
    from lerobot_normals.augment.preview import write_preview

    source, out, _, keys, aug = _plan(opts)
    mask_key = opts.mask_key if opts.mask_source == "given" else None
    return write_preview(source, keys, aug, n, f"{out}.preview.png", mask_key=mask_key, seed=opts.seed)


def augment_dataset(opts: AugmentOptions) -> Path:
    """Build (or resume, or find finished) the augmented copy; returns ``output_root``."""
    source, out, info, keys, aug = _plan(opts)
    features = info["features"]
    ds = DerivedDataset(
        source,
        out,
        job="augment",
        settings=opts.output_settings(),
        manifest=MANIFEST,
        legacy=[partial_dir(out) / ".lerobot_normals_augment.json"],
    )
    if not ds.open():
        return out

    image_keys = [k for k in keys if features[k]["dtype"] == "image"]
    video_keys = [k for k in keys if features[k]["dtype"] == "video"]
    data_files = sorted(str(p.relative_to(source)) for p in (source / "data").rglob("*.parquet"))
    units: list[tuple[str, Any]] = []
    if image_keys:
        if not data_files:
            raise ValueError(f"no data files found for {image_keys} under {source / 'data'}")
        units += [(rel, ("parquet", image_keys)) for rel in data_files]
    for key in video_keys:
        videos = _video_episodes(ds, info, key)
        if not videos:
            raise ValueError(f"no video files found for {key} under {source / 'videos'}")
        units += [(rel, ("video", key, eps)) for rel, eps in sorted(videos.items())]
    for i, (rel, (kind, *what)) in enumerate(units):
        if ds.is_done(rel):
            continue
        if kind == "parquet":
            ds.unit(rel, lambda dst, rel=rel, k=what[0]: _process_parquet(source, rel, dst, k, opts, aug))
        else:
            key, eps = what
            ds.unit(
                rel, lambda dst, rel=rel, k=key, e=eps: _process_video(ds, rel, dst, k, opts, aug, info, e)
            )
        logger.info("[%d/%d] %s", i + 1, len(units), rel)

    rewritten = {rel for rel, _ in units} | {"meta/stats.json"}
    rewritten |= {str(p.relative_to(source)) for p in (source / "meta" / "episodes").rglob("*.parquet")}
    for rel in ds.source_files(exclude=rewritten):
        ds.copy(rel)

    records = [ds.record(rel) for rel, _ in units]
    per_episode = merge_episode_records(r["stats"] for r in records)
    write_episode_stats(ds, per_episode, keys)
    write_global_stats(ds, per_episode, keys)
    counters: dict[str, int] = {}
    for r in records:
        for k, v in r["augmenter"].items():
            counters[k] = counters.get(k, 0) + v
    return ds.publish(
        {"augmented_keys": keys, "files": sorted(rel for rel, _ in units), "augmenter": counters}
    )
