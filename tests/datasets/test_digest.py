"""``dataset_digest``: equal frames give equal digests whatever the file bytes; any changed frame changes it."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from lerobot_normals.datasets.digest import dataset_digest

N = 6  # frames


def _frames(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (N, 8, 8, 3), dtype=np.uint8), rng.normal(size=(N, 4)).astype(np.float32)


def _png(image: np.ndarray, compress_level: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG", compress_level=compress_level)
    return buf.getvalue()


def _write(
    root: Path,
    images: np.ndarray,
    actions: np.ndarray,
    *,
    compress_level: int = 6,
    split: int | None = None,
    column_order: tuple[str, ...] = ("index", "observation.images.wrist", "action"),
) -> Path:
    """A minimal LeRobot v3 layout: info.json's features, tasks.parquet, data files with PNG cells."""
    (root / "meta").mkdir(parents=True)
    features = {"observation.images.wrist": {"dtype": "image", "shape": [8, 8, 3]}, "action": {"shape": [4]}}
    (root / "meta" / "info.json").write_text(json.dumps({"fps": 6, "features": features}))
    tasks = pa.table({"task_index": [0], "__index_level_0__": ["insert the plug"]})
    pq.write_table(tasks, root / "meta" / "tasks.parquet")
    columns = {
        "index": list(range(N)),
        "observation.images.wrist": [{"bytes": _png(im, compress_level), "path": None} for im in images],
        "action": [a.tolist() for a in actions],
    }
    table = pa.table({k: columns[k] for k in column_order})
    cuts = [(0, N)] if split is None else [(split, N), (0, split)]  # later rows in the first file
    for j, (a, b) in enumerate(cuts):
        path = root / "data" / "chunk-000" / f"file-{j:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table.slice(a, b - a), path)
    return root


def test_equal_frames_equal_digest_across_png_bytes_file_split_and_column_order(tmp_path):
    images, actions = _frames()
    a = _write(tmp_path / "a", images, actions, compress_level=1)
    b = _write(
        tmp_path / "b",
        images,
        actions,
        compress_level=9,
        split=2,
        column_order=("action", "index", "observation.images.wrist"),
    )
    assert (a / "data/chunk-000/file-000.parquet").read_bytes() != (
        b / "data/chunk-000/file-000.parquet"
    ).read_bytes()
    assert dataset_digest(a) == dataset_digest(b)


def test_one_changed_pixel_or_action_changes_the_digest(tmp_path):
    images, actions = _frames()
    base = dataset_digest(_write(tmp_path / "base", images, actions))
    pixel = images.copy()
    pixel[3, 4, 5, 1] ^= 1
    assert dataset_digest(_write(tmp_path / "pixel", pixel, actions)) != base
    action = actions.copy()
    action[5, 2] = np.nextafter(action[5, 2], np.float32(np.inf))  # one ulp
    assert dataset_digest(_write(tmp_path / "action", images, action)) != base
    swapped = images[[1, 0, 2, 3, 4, 5]]  # the same frames in another order
    assert dataset_digest(_write(tmp_path / "order", swapped, actions)) != base


def test_a_changed_task_or_feature_changes_the_digest(tmp_path):
    images, actions = _frames()
    root = _write(tmp_path / "a", images, actions)
    base = dataset_digest(root)
    pq.write_table(
        pa.table({"task_index": [0], "__index_level_0__": ["insert the usb"]}), root / "meta/tasks.parquet"
    )
    assert dataset_digest(root) != base
    root = _write(tmp_path / "b", images, actions)
    info = json.loads((root / "meta/info.json").read_text())
    info["fps"] = 10
    (root / "meta/info.json").write_text(json.dumps(info))
    assert dataset_digest(root) != base


def test_bad_roots_name_what_is_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match="info.json"):
        dataset_digest(tmp_path)
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps({"fps": 6, "features": {}}))
    with pytest.raises(FileNotFoundError, match="no data parquet files"):
        dataset_digest(tmp_path)
    path = tmp_path / "data" / "chunk-000" / "file-000.parquet"
    path.parent.mkdir(parents=True)
    pq.write_table(
        pa.table({"index": [0], "observation.images.wrist": [{"bytes": None, "path": "x.png"}]}), path
    )
    with pytest.raises(ValueError, match="x.png"):
        dataset_digest(tmp_path)
