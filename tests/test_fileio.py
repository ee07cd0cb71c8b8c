"""``lerobot_normals.fileio.atomic_write``: after a crash at any point the file is old or new, never half."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from lerobot_normals import fileio
from lerobot_normals.fileio import TEMP_TAG, atomic_write, remove_temp_files, replace_dir
from tests.subprocesses import sigkill_when


def test_writes_bytes_text_and_through_a_writer(tmp_path: Path) -> None:
    atomic_write(tmp_path / "a" / "b.bin", b"\x00\x01")  # the parent is created
    assert (tmp_path / "a" / "b.bin").read_bytes() == b"\x00\x01"
    atomic_write(tmp_path / "t.json", "{}")
    assert (tmp_path / "t.json").read_text() == "{}"
    seen = []

    def writer(tmp: Path) -> None:
        seen.append(tmp)
        tmp.write_text("from the writer")

    atomic_write(tmp_path / "w.parquet", writer)
    assert (tmp_path / "w.parquet").read_text() == "from the writer"
    # the temporary file sits beside the target (same filesystem), hidden, tagged, with the same suffix
    assert seen[0].parent == tmp_path and seen[0].name.startswith(".w.parquet.")
    assert TEMP_TAG in seen[0].name and seen[0].suffix == ".parquet"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "t.json", "w.parquet"]


def test_new_file_gets_the_umask_permissions_not_0600(tmp_path: Path) -> None:
    umask = os.umask(0o022)
    try:
        atomic_write(tmp_path / "f", b"x")
    finally:
        os.umask(umask)
    assert (tmp_path / "f").stat().st_mode & 0o777 == 0o644


@pytest.mark.parametrize("crash_at", ["writer", "fsync", "replace"])
def test_a_crash_before_the_rename_leaves_the_old_file(tmp_path: Path, monkeypatch, crash_at: str) -> None:
    """An exception at each step before ``os.replace`` (as a crash would stop there): old bytes, no temp."""
    path = tmp_path / "state.json"
    path.write_text("old")

    def boom(*args, **kwargs):
        raise OSError(f"simulated crash at {crash_at}")

    def writer(tmp: Path) -> None:
        tmp.write_text("half of the ne")
        if crash_at == "writer":
            boom()

    if crash_at == "fsync":
        monkeypatch.setattr(fileio, "_fsync_file", boom)
    if crash_at == "replace":
        monkeypatch.setattr(fileio.os, "replace", boom)
    with pytest.raises(OSError, match="simulated crash"):
        atomic_write(path, writer)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]


def test_a_writer_that_creates_nothing_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="did not create"):
        atomic_write(tmp_path / "x", lambda tmp: None)
    assert not (tmp_path / "x").exists()


def test_sigkill_mid_write_leaves_the_old_file_and_a_removable_temp(tmp_path: Path) -> None:
    """A real SIGKILL while the new bytes are being written: the target keeps its old bytes."""
    path = tmp_path / "data.bin"
    path.write_bytes(b"old" * 1000)
    started = tmp_path / "started"
    script = textwrap.dedent(
        f"""
        import time
        from pathlib import Path
        from lerobot_normals.fileio import atomic_write

        def slow(tmp):
            with open(tmp, "wb") as f:
                f.write(b"new" * 100)
                f.flush()
                Path({str(started)!r}).touch()
                time.sleep(60)
                f.write(b"new" * 900)

        atomic_write({str(path)!r}, slow)
        """
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env)
    sigkill_when(proc, started.exists, what="the writer", timeout_s=60, poll_s=0.02)
    assert path.read_bytes() == b"old" * 1000
    leftovers = [p for p in tmp_path.iterdir() if TEMP_TAG in p.name]
    assert len(leftovers) == 1 and leftovers[0].read_bytes() == b"new" * 100
    assert remove_temp_files(tmp_path) == leftovers
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.bin", "started"]


def test_replace_dir_publishes_a_whole_directory(tmp_path: Path) -> None:
    src = tmp_path / "out.partial"
    (src / "meta").mkdir(parents=True)
    (src / "meta" / "info.json").write_text("{}")
    (tmp_path / "out").mkdir()  # an empty directory may be replaced
    replace_dir(src, tmp_path / "out")
    assert (tmp_path / "out" / "meta" / "info.json").read_text() == "{}" and not src.exists()
