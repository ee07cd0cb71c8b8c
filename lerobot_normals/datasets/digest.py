"""A content digest of a LeRobot dataset: two datasets with the same digest hold the same frames.

Why not hash the files: two runs of the same ``lerobot-normals generate`` (2 episodes, 64 px, the same
seed, the same machine, 2026-12-18) wrote frames equal to the last bit, yet their data parquet file
differed in its bytes and ``meta/stats.json`` in its key order (the same values). So the digest is over
what a policy is trained on, decoded:

* every column of the data parquet files, rows in the dataset's ``index`` order, columns by name;
* an image cell (PNG or other bytes that PIL reads) as its decoded pixel array, dtype, shape and bytes;
  any other column as its numpy array (dtype, shape, bytes);
* the dataset's features (``meta/info.json``'s ``features``, keys sorted), fps and the task strings;
* a video-backed feature by the sha256 of each of its files' bytes (decoding every frame would cost
  more than the rest put together; an encoder's output bytes are the identity there is).

Statistics are left out: they are a function of the frames. The study records the digest of every
dataset its cells train on (``study.json``'s ``datasets``), so a report carried to another machine
(``--reuse_report``) says whether the demos regenerated there are the ones its cells were trained on.
Reading 200 episodes of the vision preset's demos (6.6k frames, three 64 px PNG images each) takes
about 10 s on the 2-core VM.
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["dataset_digest"]


def _update_array(h: Any, name: str, value: np.ndarray) -> None:
    value = np.ascontiguousarray(value)
    h.update(f"{name}|{value.dtype.str}|{value.shape}|".encode())
    h.update(value.tobytes())


def _cell_array(cell: object) -> np.ndarray:
    """One parquet cell as an array: an image struct ({"bytes", "path"}) decoded, anything else as is."""
    if isinstance(cell, dict) and "bytes" in cell:
        from PIL import Image

        if cell["bytes"] is None:
            raise ValueError(
                f"an image cell holds no bytes (path {cell.get('path')!r}); expected embedded images"
            )
        return np.asarray(Image.open(io.BytesIO(cell["bytes"])))
    return np.asarray(cell)


def dataset_digest(root: str | Path) -> str:
    """The sha256 hex digest of the dataset at ``root`` (module docstring: what it covers and why)."""
    import pyarrow.parquet as pq

    root = Path(root)
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"dataset_digest: {info_path} not found; expected a LeRobot dataset root")
    info = json.loads(info_path.read_text())
    h = hashlib.sha256()
    h.update(json.dumps({"features": info.get("features"), "fps": info.get("fps")}, sort_keys=True).encode())
    tasks = root / "meta" / "tasks.parquet"
    if tasks.is_file():
        table = pq.read_table(tasks).to_pandas()  # the task strings are its index, one row each
        rows = sorted(
            json.dumps([str(i), *map(str, row)]) for i, row in zip(table.index, table.values, strict=True)
        )
        h.update(json.dumps(rows).encode())
    files = sorted((root / "data").rglob("*.parquet"))
    if not files:
        raise FileNotFoundError(f"dataset_digest: no data parquet files under {root / 'data'}")
    columns: list[str] | None = None
    tables = []  # (first index, file): a file is read whole only while its rows are hashed
    for f in files:
        names = sorted(pq.read_schema(f).names)
        if columns is None:
            columns = names
        if names != columns:
            raise ValueError(f"dataset_digest: {f} has columns {names}, {files[0]} has {columns}")
        if "index" not in names:
            raise ValueError(f"dataset_digest: {f} has no 'index' column; expected a LeRobot data file")
        index = pq.read_table(f, columns=["index"]).column("index").to_numpy()
        if len(index):
            tables.append((int(index.min()), f))
    # Rows in index order (LeRobot's files hold consecutive index ranges), so the digest does not depend
    # on how the rows are cut into files.
    for _, f in sorted(tables):
        table = pq.read_table(f)
        cells = {name: table.column(name).to_pylist() for name in columns}
        for i in np.argsort(np.asarray(cells["index"]), kind="stable"):
            for name in columns:
                _update_array(h, name, _cell_array(cells[name][i]))
    for video in sorted((root / "videos").rglob("*")) if (root / "videos").is_dir() else []:
        if video.is_file():
            h.update(f"video|{video.relative_to(root).as_posix()}|".encode())
            h.update(hashlib.sha256(video.read_bytes()).digest())
    return h.hexdigest()
