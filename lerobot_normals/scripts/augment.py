"""``lerobot-normals augment``: write a green-screen-augmented COPY of a LeRobotDataset.

For inspection and Hub upload; training itself should augment on the fly (``greenscreen_augment``).

    lerobot-normals augment --root=data/xarm_gs --output_root=data/xarm_gs_aug --camera=wrist \\
        --backgrounds=procedural --seed=0 [--p=1.0] [--mask_key=observation.mask.wrist] [--push_to_hub=true]

How it stays safe: the source is only read. The output is built in ``<output_root>.partial`` (a
full copy of the source, then only the chosen cameras' files are rewritten), each file via a
temporary file and an atomic ``os.replace``, with progress recorded after each file. A killed run
resumes where it stopped when started again with the same flags (each file's randomness depends
only on the seed and the file, so a resumed run gives the same bytes as an uninterrupted one); other
flags give a clear error. The finished folder is renamed to ``output_root`` in one step, so
``output_root`` only ever holds a complete dataset. Everything except the augmented cameras
(normals, depth, state, actions, other cameras) is copied byte for byte. The augmented cameras'
entries in ``meta/stats.json`` are recomputed; their per-episode stats in ``meta/episodes`` keep the
source values.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from lerobot_normals.augment.processor import build_augmenter, is_protected_key

__all__ = ["AugmentConfig", "augment_dataset", "main"]

logger = logging.getLogger(__name__)

_MARKER = ".lerobot_normals_augment.json"  # lives in the .partial folder: config + progress
_MANIFEST = "meta/greenscreen_augment.json"  # lives in the finished output


@dataclass
class AugmentConfig:
    root: str = ""  # source dataset folder (read only)
    output_root: str = (
        ""  # where the augmented copy goes; must not exist (or be a finished copy with the same flags)
    )
    repo_id: str | None = None  # repo id of the copy (for --push_to_hub); default "<source repo>_greenscreen"
    camera: str | None = (
        None  # camera name(s), comma separated ("wrist" or "observation.images.wrist"); default all RGB
    )
    backgrounds: str = "procedural"
    background_dir: str | None = None  # for --backgrounds=folder
    mask_source: str = "chroma"  # "chroma" or "given" (needs --mask_key)
    mask_key: str | None = (
        None  # dataset key holding the background mask (image feature), for --mask_source=given
    )
    mask_is_foreground: bool = False
    p: float = 1.0  # probability per frame
    seed: int = 0
    key_rgb: list[int] | None = None  # default: estimated per frame (augment/keying.py); "[r,g,b]": fixed
    tol_inner: float = 30.0
    tol_outer: float = 48.0
    spill: bool = True
    batch_size: int = 64
    push_to_hub: bool = False
    private: bool = False
    preview: int = 0  # N > 0: write a contact sheet of N frames to <output_root>.preview.png, no dataset

    def fingerprint(self) -> dict:
        """The flags that determine the output bytes (resume is only allowed when these agree)."""
        d = asdict(self)
        for k in ("output_root", "repo_id", "batch_size", "push_to_hub", "private", "preview"):
            d.pop(k)
        d["root"] = str(Path(self.root).resolve())
        return d


def _read_json(path: Path) -> dict:
    with open(path) as f:
        return json.load(f)


def _write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _resolve_cameras(cfg: AugmentConfig, features: dict) -> list[str]:
    visual = [k for k, ft in features.items() if ft.get("dtype") in ("image", "video")]
    rgb = [
        k
        for k in visual
        if not is_protected_key(k) and not (features[k].get("info") or {}).get("is_depth_map")
    ]
    rgb = [k for k in rgb if k != cfg.mask_key and "mask" not in k.rsplit(".", 1)[-1]]
    if cfg.camera is None:
        if not rgb:
            raise ValueError(f"no RGB camera keys in the dataset; visual keys are {visual}")
        return rgb
    keys = []
    for name in (c.strip() for c in cfg.camera.split(",") if c.strip()):
        key = name if name.startswith("observation.") else f"observation.images.{name}"
        if key not in features:
            raise ValueError(f"camera {name!r} ({key}) is not in the dataset; RGB cameras are {rgb}")
        if key not in rgb:
            raise ValueError(f"{key} is a normal/depth/mask key, not an RGB camera; it is never augmented")
        keys.append(key)
    return keys


def _units(root: Path, info: dict, keys: list[str]) -> list[tuple[str, str]]:
    """(camera key, file relative to root): the files that hold each camera's frames."""
    units = []
    for key in keys:
        if info["features"][key]["dtype"] == "video":
            files = sorted((root / "videos" / key).rglob("*.mp4"))
        else:
            files = sorted((root / "data").rglob("*.parquet"))
        if not files:
            raise ValueError(f"no files found for {key} under {root}")
        units += [(key, str(f.relative_to(root))) for f in files]
    return units


def _unit_generator(seed: int, key: str, rel: str) -> torch.Generator:
    return torch.Generator().manual_seed(zlib.crc32(f"{seed}:{key}:{rel}".encode()) + (seed << 32))


def _augment_frames(
    aug, frames: np.ndarray, masks: np.ndarray | None, gen: torch.Generator, batch_size: int
) -> np.ndarray:
    """uint8 (N, H, W, 3) -> uint8 (N, H, W, 3)."""
    out = np.empty_like(frames)
    for s in range(0, len(frames), batch_size):
        x = torch.from_numpy(frames[s : s + batch_size]).permute(0, 3, 1, 2).float() / 255.0
        m = None if masks is None else torch.from_numpy(masks[s : s + batch_size])
        y = aug(x, m, generator=gen).images
        out[s : s + batch_size] = (
            (y.permute(0, 2, 3, 1) * 255.0).round().clamp(0, 255).to(torch.uint8).numpy()
        )
    return out


def _frame_stats(frames: np.ndarray) -> dict:
    from lerobot.datasets.compute_stats import get_feature_stats

    step = max(1, len(frames) // 256)
    x = frames[::step].transpose(0, 3, 1, 2).astype(np.float32) / 255.0
    stats = get_feature_stats(x, axis=(0, 2, 3), keepdims=True)
    stats = {k: np.squeeze(v, 0) if k != "count" else v for k, v in stats.items()}
    stats["count"] = np.array([len(frames)])
    return {k: np.asarray(v).tolist() for k, v in stats.items()}


def _decode_png_column(values: list[dict], flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    out = []
    for v in values:
        img = cv2.imdecode(np.frombuffer(v["bytes"], np.uint8), flags)
        if img is None:
            raise ValueError("could not decode an image stored in the dataset")
        out.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img.ndim == 3 else img)
    return np.stack(out)


def _process_parquet(path: Path, key: str, cfg: AugmentConfig, aug, gen: torch.Generator) -> dict:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    col = table.column(key)
    values = col.to_pylist()
    frames = _decode_png_column(values)
    masks = None
    if cfg.mask_source == "given":
        if cfg.mask_key not in table.column_names:
            raise ValueError(f"mask key {cfg.mask_key!r} is not stored as an image column next to {key}")
        masks = _decode_png_column(table.column(cfg.mask_key).to_pylist(), cv2.IMREAD_GRAYSCALE)
        if masks.shape[1:3] != frames.shape[1:3]:
            raise ValueError(
                f"mask {cfg.mask_key} is {masks.shape[1:3]}, camera {key} is {frames.shape[1:3]}"
            )
    out = _augment_frames(aug, frames, masks, gen, cfg.batch_size)
    encoded = []
    for v, img in zip(values, out, strict=True):
        ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        if not ok:
            raise RuntimeError("PNG encoding failed")
        encoded.append({**v, "bytes": buf.tobytes()})
    new_col = pa.array(encoded, type=col.type)
    table = table.set_column(table.column_names.index(key), table.schema.field(key), new_col)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return _frame_stats(out)


def _process_video(path: Path, key: str, cfg: AugmentConfig, aug, gen: torch.Generator, fps: int) -> dict:
    import av
    from lerobot.datasets.video_utils import encode_video_frames

    if cfg.mask_source == "given":
        raise ValueError("--mask_source=given is supported for cameras stored as images, not videos")
    with av.open(str(path)) as container:
        frames = np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])
    out = _augment_frames(aug, frames, None, gen, cfg.batch_size)
    with tempfile.TemporaryDirectory(dir=path.parent) as tmp_dir:
        for i, img in enumerate(out):
            cv2.imwrite(str(Path(tmp_dir) / f"frame-{i:06d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        tmp = path.with_name(path.stem + ".tmp.mp4")
        encode_video_frames(tmp_dir, tmp, fps, overwrite=True)
        with av.open(str(tmp)) as container:
            n_out = container.streams.video[0].frames or sum(1 for _ in container.decode(video=0))
        if n_out != len(frames):
            raise RuntimeError(f"re-encoded {path.name} has {n_out} frames, expected {len(frames)}")
        os.replace(tmp, path)
    return _frame_stats(out)


def augment_dataset(cfg: AugmentConfig) -> Path:
    """Build (or resume) the augmented copy; returns ``output_root`` (with ``--preview``: the PNG)."""
    src, out = Path(cfg.root), Path(cfg.output_root)
    if not (src / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"{src} is not a LeRobotDataset folder (no meta/info.json)")
    if not cfg.output_root:
        raise ValueError("--output_root is required")
    if out.resolve() == src.resolve() or src.resolve() in out.resolve().parents:
        raise ValueError("--output_root must not be the source dataset or inside it")
    if cfg.mask_source == "given" and not cfg.mask_key:
        raise ValueError("--mask_source=given needs --mask_key")
    info = _read_json(src / "meta" / "info.json")
    keys = _resolve_cameras(cfg, info["features"])
    if cfg.mask_key is not None and cfg.mask_key not in info["features"]:
        raise ValueError(f"mask key {cfg.mask_key!r} is not in the dataset")
    aug = build_augmenter(
        p=cfg.p, backgrounds=cfg.backgrounds, background_dir=cfg.background_dir, mask_source=cfg.mask_source,
        key_rgb=cfg.key_rgb, tol_inner=cfg.tol_inner, tol_outer=cfg.tol_outer,
        morph_radius=1, feather_sigma=0.7, spill=cfg.spill, spill_band=2, min_key_fraction=0.002,
    )  # fmt: skip
    if cfg.mask_source == "given":
        aug.mask_source.foreground = cfg.mask_is_foreground
    if cfg.preview:  # the keying of a few frames as a PNG, instead of the copy (augment/preview.py)
        from lerobot_normals.augment.preview import write_preview

        mask_key = cfg.mask_key if cfg.mask_source == "given" else None
        return write_preview(
            src, keys, aug, cfg.preview, f"{out}.preview.png", mask_key=mask_key, seed=cfg.seed
        )
    fingerprint = cfg.fingerprint()

    if out.exists():
        manifest = out / _MANIFEST
        if manifest.is_file() and _read_json(manifest).get("config") == fingerprint:
            logger.info("%s is already a finished copy with these flags; nothing to do", out)
            return out
        raise FileExistsError(
            f"{out} already exists and is not a finished copy made with these flags; choose another --output_root or remove it"
        )

    partial = out.with_name(out.name + ".partial")
    marker = partial / _MARKER
    state = _read_json(marker) if marker.is_file() else None
    if state is not None and state.get("config") != fingerprint:
        raise RuntimeError(
            f"{partial} holds an unfinished run with different flags ({state.get('config')}); "
            "rerun with those flags to resume, or delete that folder to start over"
        )
    if state is None or not state.get("copied"):
        if partial.exists():
            if state is None and any(partial.iterdir()):
                raise FileExistsError(
                    f"{partial} exists but was not made by `lerobot-normals augment`; remove it"
                )
            shutil.rmtree(partial)  # our own interrupted copy: start the copy again
        partial.mkdir(parents=True)
        state = {"config": fingerprint, "copied": False, "done": {}}
        _write_json_atomic(marker, state)
        shutil.copytree(src, partial, dirs_exist_ok=True, ignore=shutil.ignore_patterns(_MARKER))
        state["copied"] = True
        _write_json_atomic(marker, state)
    else:
        logger.info("resuming %s: %d file(s) already done", partial, len(state["done"]))

    units = _units(partial, info, keys)
    for i, (key, rel) in enumerate(units):
        uid = f"{key}::{rel}"
        if uid in state["done"]:
            continue
        gen = _unit_generator(cfg.seed, key, rel)
        if info["features"][key]["dtype"] == "video":
            stats = _process_video(partial / rel, key, cfg, aug, gen, int(info["fps"]))
        else:
            stats = _process_parquet(partial / rel, key, cfg, aug, gen)
        state["done"][uid] = stats
        _write_json_atomic(marker, state)
        logger.info("[%d/%d] %s %s", i + 1, len(units), key, rel)

    _finish(partial, out, state, keys, aug)
    return out


def _finish(partial: Path, out: Path, state: dict, keys: list[str], aug) -> None:
    from lerobot.datasets.compute_stats import aggregate_stats

    stats_path = partial / "meta" / "stats.json"
    stats = _read_json(stats_path) if stats_path.is_file() else {}
    for key in keys:
        per_unit = [
            {key: {k: np.asarray(v) for k, v in s.items()}}
            for uid, s in state["done"].items()
            if uid.startswith(key + "::")
        ]
        agg = aggregate_stats(per_unit)[key]
        stats[key] = {k: np.asarray(v).tolist() for k, v in agg.items()}
    _write_json_atomic(stats_path, stats)
    _write_json_atomic(
        partial / _MANIFEST,
        {
            "config": state["config"],
            "augmented_keys": keys,
            "files": sorted(state["done"]),
            "augmenter": aug.stats(),
        },
    )
    (partial / _MARKER).unlink()
    os.replace(partial, out)


def main(argv: list[str] | None = None) -> int:
    import draccus

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    cfg = draccus.parse(config_class=AugmentConfig, args=argv)
    out = augment_dataset(cfg)
    if cfg.preview:
        print(f"preview contact sheet written to {out}; no dataset was written")
        return 0
    print(f"augmented copy written to {out}")
    if cfg.push_to_hub:
        from lerobot.datasets import LeRobotDataset

        src_repo = _read_json(Path(cfg.root) / "meta" / "info.json").get("repo_id")
        repo_id = cfg.repo_id or f"{src_repo or Path(cfg.root).name}_greenscreen"
        LeRobotDataset(repo_id, root=out).push_to_hub(
            private=cfg.private, tags=["lerobot-normals", "greenscreen"]
        )
        print(f"pushed to https://huggingface.co/datasets/{repo_id}")
    return 0
