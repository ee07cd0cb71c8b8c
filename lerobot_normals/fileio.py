"""Crash-safe writes: after a crash, a kill or a power cut a file holds its old bytes or its new bytes.

:func:`atomic_write` is the one way this project replaces a file that a later run, another process or
a user reads (dataset files, progress records, checkpoints, completion markers, the compiled kernel):

1. the new bytes go to a temporary file in the target's own directory (the same filesystem, so the
   rename below is atomic; a temporary file elsewhere could land on another device, where
   ``os.replace`` fails or copies);
2. the temporary file is fsync'ed, so its bytes are on disk before any name points at them (without
   it, a power cut after the rename can leave the new name on an empty or truncated file);
3. ``os.replace`` puts it in place in one step: readers see the old file or the new one, never half;
4. the directory is fsync'ed, so the rename itself is durable.

A writer killed between 1 and 3 leaves its temporary file behind (never the target): its name
starts with ``.`` and contains :data:`TEMP_TAG` and keeps the target's suffix (``.x.parquet.<id>.atomic-tmp.parquet``,
as some writers choose the format from the suffix); :func:`remove_temp_files` clears such leftovers,
which a resumable job does before it publishes a directory. Temporary files are created with the
process's umask (0644 usually), like the file they replace, not ``tempfile``'s 0600.

This module imports nothing from the project, so every layer (the geometry core included) may use it.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable
from pathlib import Path

__all__ = [
    "TEMP_TAG",
    "atomic_write",
    "fsync_dir",
    "fsync_tree",
    "remove_temp_files",
    "replace_dir",
    "temp_path",
]

TEMP_TAG = ".atomic-tmp"


def temp_path(path: str | Path) -> Path:
    """A fresh temporary name beside ``path``: hidden, tagged with :data:`TEMP_TAG`, same suffix."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}{TEMP_TAG}{path.suffix}")


def fsync_dir(directory: str | Path) -> None:
    """Make the entries of ``directory`` (a rename into it) durable."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError:  # a filesystem that cannot sync a directory (some network mounts): nothing more to do
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(root: str | Path) -> None:
    """Make every file under ``root`` and every directory entry there durable: for a directory written
    by a library that does not sync (LeRobot's dataset writer), before it is renamed into place."""
    root = Path(root)
    entries = sorted(root.rglob("*"))
    for path in entries:
        if path.is_file() and not path.is_symlink():
            _fsync_file(path)
    for directory in sorted({root, *(p for p in entries if p.is_dir())}, reverse=True):
        fsync_dir(directory)


def atomic_write(path: str | Path, data: bytes | str | Callable[[Path], object]) -> Path:
    """Replace ``path`` with ``data`` atomically and durably (see the module docstring); returns ``path``.

    ``data``: the bytes (``str`` is written as UTF-8), or a writer called with the temporary path,
    which it must create (``lambda tmp: pq.write_table(table, tmp)``, ``lambda tmp: torch.save(obj, tmp)``).
    If the writer raises, the temporary file is removed and ``path`` is left as it was. The parent
    directory is created when missing.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        if callable(data):
            data(tmp)
            if not tmp.is_file():
                raise RuntimeError(f"atomic_write({path}): the writer did not create its file {tmp}")
        else:
            payload = data.encode() if isinstance(data, str) else bytes(data)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            with os.fdopen(fd, "wb") as f:
                f.write(payload)
        _fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def replace_dir(src: str | Path, dst: str | Path) -> Path:
    """Rename directory ``src`` to ``dst`` (absent or empty) in one step, durably; returns ``dst``.

    Both must be on one filesystem (siblings are). Readers see no ``dst`` or the whole of it.
    """
    src, dst = Path(src), Path(dst)
    os.replace(src, dst)
    fsync_dir(dst.parent)
    return dst


def remove_temp_files(root: str | Path) -> list[Path]:
    """Delete the temporary files that killed :func:`atomic_write` calls left under ``root``; returns them."""
    removed = []
    for p in sorted(Path(root).rglob(f".*{TEMP_TAG}*")):
        if p.is_file():
            p.unlink()
            removed.append(p)
    return removed
