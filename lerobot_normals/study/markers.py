"""Completion markers: each step writes ``DONE.json`` into its artefact directory as its very last act.

A directory without the marker is treated as unfinished (a killed run) and redone, so a rerun never
trusts half-written data, checkpoints or eval results.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from lerobot_normals.fileio import atomic_write

__all__ = ["MARKER", "is_done", "read_marker", "update_marker", "write_marker"]

MARKER = "DONE.json"


def is_done(directory: str | Path) -> bool:
    return (Path(directory) / MARKER).is_file()


def read_marker(directory: str | Path) -> dict[str, Any]:
    return json.loads((Path(directory) / MARKER).read_text())


def write_marker(directory: str | Path, payload: dict[str, Any]) -> Path:
    """Write the marker atomically and durably (:func:`lerobot_normals.fileio.atomic_write`), with a timestamp."""
    payload = {**payload, "finished_at": time.time()}
    return _write(directory, payload)


def update_marker(directory: str | Path, fields: dict[str, Any]) -> dict[str, Any]:
    """Add ``fields`` to an existing marker, keeping everything else, its ``finished_at`` too (the step is
    not redone: a later step that compares that time, e.g. the normal images', stays valid)."""
    payload = {**read_marker(directory), **fields}
    _write(directory, payload)
    return payload


def _write(directory: str | Path, payload: dict[str, Any]) -> Path:
    return atomic_write(Path(directory) / MARKER, json.dumps(payload, indent=2, sort_keys=True))
