"""``lerobot-normals annotate --block_frames=N``: blocks that are slices of a data file.

What is checked: the block plan (slices of whole episodes, at most N frames, an over-long episode kept
whole, N validated with exit 2 and nothing written); the output with slices is byte-identical to the
whole-file output (every file of the dataset: data, metadata, stats), for a file cut into several slices,
into one slice per episode, with several cameras' keys and with the normal image keys; a run that crashes
after some slices' records, or while assembling a file, is resumed redoing only what was not recorded; a
slice reads only the row groups of its rows.
"""

from __future__ import annotations

from pathlib import Path

import draccus
import numpy as np
import pytest

from lerobot_normals.datasets import annotate as annotation
from lerobot_normals.datasets.derived import PROGRESS_DIR
from lerobot_normals.scripts import annotate as annotate_mod
from tests.scripts.annotate_data import args, build_dataset, render_views, tree_hashes


@pytest.fixture(scope="module")
def views() -> list:
    return render_views(8)


@pytest.fixture(scope="module")
def one_file_source(tmp_path_factory, views) -> Path:
    """4 episodes of 2 frames in one data file (LeRobot's default file size): one whole-file block."""
    src = build_dataset(tmp_path_factory.mktemp("src") / "ds", views, episodes=4)
    assert len(list((src / "data").glob("*/*.parquet"))) == 1
    return src


@pytest.fixture(scope="module")
def whole_file_output(one_file_source: Path, tmp_path_factory) -> dict[str, str]:
    out = tmp_path_factory.mktemp("whole") / "out"
    assert annotate_mod.main(args(one_file_source, out, "--normal_image_keys=true")) == 0
    return tree_hashes(out)


# ---- the block plan ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("n", "expected"),
    [
        (None, [(0, 11)]),  # the default: the whole file
        (11, [(0, 11)]),  # a file no longer than N is one block
        (100, [(0, 11)]),
        (4, [(0, 3), (3, 5), (5, 10), (10, 11)]),  # episode 2 (5 frames) is longer than N: one slice
        (5, [(0, 5), (5, 10), (10, 11)]),  # episodes 0 and 1 fill a slice exactly
        (1, [(0, 3), (3, 5), (5, 10), (10, 11)]),  # every episode longer than N: one slice each
        (7, [(0, 5), (5, 11)]),
    ],
)
def test_slices_are_whole_episodes_of_at_most_n_frames(n, expected) -> None:
    episodes = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2, 2, 3])
    slices = annotation.episode_slices(episodes, n)
    assert slices == expected
    # consecutive, covering, cut only between episodes, and over N only when one episode is
    assert slices[0][0] == 0 and slices[-1][1] == len(episodes)
    assert all(a[1] == b[0] for a, b in zip(slices, slices[1:], strict=False))
    for a, b in slices:
        assert a == 0 or episodes[a] != episodes[a - 1]
        assert n is None or b - a <= n or len(set(episodes[a:b])) == 1


def test_an_episode_split_in_a_file_cannot_be_sliced() -> None:
    with pytest.raises(ValueError, match="not contiguous"):
        annotation.episode_slices(np.array([0, 0, 1, 0]), 1)
    assert annotation.episode_slices(np.array([0, 0, 1, 0]), None) == [(0, 4)]


def test_the_plan_names_the_slices_of_each_file(one_file_source: Path, tmp_path: Path) -> None:
    def blocks(*extra: str) -> list:
        cfg = draccus.parse(annotate_mod.AnnotateConfig, args=args(one_file_source, tmp_path / "o", *extra))
        return annotation.plan_annotation(cfg).blocks

    rel = Path("data/chunk-000/file-000.parquet")
    assert blocks() == [annotation.Block(rel, 0, 8)]
    assert blocks("--block_frames=8") == [annotation.Block(rel, 0, 8)]
    sliced = blocks("--block_frames=5")
    assert [(b.start, b.stop, b.part, b.parts) for b in sliced] == [(0, 4, 0, 2), (4, 8, 1, 2)]
    assert [b.unit for b in sliced] == [
        f"{rel}/rows-000000000-000000004.parquet",
        f"{rel}/rows-000000004-000000008.parquet",
    ]
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.partial").exists()


def test_a_slice_reads_only_its_row_groups(tmp_path: Path, monkeypatch) -> None:
    """``read_rows``: the rows of a slice, exactly, from the row groups that hold them (LeRobot v3 writes
    one per episode), not the whole column of the file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    sizes = [3, 2, 5, 1]  # row groups, as episodes of 3, 2, 5 and 1 frames
    path = tmp_path / "f.parquet"
    table = pa.table(
        {"index": np.arange(11), "x": np.arange(11) * 10.0, "img": [bytes([i]) * 4 for i in range(11)]}
    )
    with pq.ParquetWriter(path, table.schema) as w:
        for lo, n in zip(np.cumsum([0, *sizes[:-1]]), sizes, strict=True):
            w.write_table(table.slice(int(lo), n))
    assert pq.ParquetFile(path).metadata.num_row_groups == 4
    read: list[list[int]] = []
    real = pq.ParquetFile.read_row_groups
    monkeypatch.setattr(
        pq.ParquetFile,
        "read_row_groups",
        lambda self, groups, **kw: read.append(list(groups)) or real(self, groups, **kw),
    )
    for start in range(12):
        for stop in range(start, 12):
            got = annotation.read_rows(path, ["index", "img"], start, stop)
            assert got.equals(table.select(["index", "img"]).slice(start, stop - start)), (start, stop)
    read.clear()
    annotation.read_rows(path, ["x"], 5, 10)  # episode 2 alone: its row group only
    annotation.read_rows(path, ["x"], 3, 10)  # episodes 1 and 2
    assert read == [[2], [1, 2]]
    with pytest.raises(ValueError, match=r"rows \[5, 12\) are not in its 11 rows"):
        annotation.read_rows(path, ["x"], 5, 12)


@pytest.mark.parametrize("bad", ["0", "-3"])
def test_bad_block_frames_exits_2_and_writes_nothing(
    one_file_source: Path, tmp_path: Path, capsys, bad
) -> None:
    out = tmp_path / "out"
    assert annotate_mod.main(args(one_file_source, out, f"--block_frames={bad}")) == 2
    err = capsys.readouterr().err
    assert "--block_frames must be an integer >= 1" in err and f"got {bad}" in err
    assert "Traceback" not in err
    assert not out.exists() and not (tmp_path / "out.partial").exists()


# ---- the output ------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [3, 4, 1])  # 4 slices of 1 episode, 2 of 2 episodes, 4 (each episode > N)
def test_sliced_output_is_byte_identical_to_whole_files(
    one_file_source: Path, whole_file_output: dict, tmp_path: Path, n: int
) -> None:
    out = tmp_path / "out"
    extra = ("--normal_image_keys=true", f"--block_frames={n}")
    cfg = draccus.parse(annotate_mod.AnnotateConfig, args=args(one_file_source, out, *extra))
    assert not all(b.whole for b in annotation.plan_annotation(cfg).blocks), "the file must be sliced"
    assert annotate_mod.main(args(one_file_source, out, *extra)) == 0
    assert tree_hashes(out) == whole_file_output
    assert not (out / PROGRESS_DIR).exists(), "the parts go with the progress folder"


def test_sliced_video_source_is_byte_identical(tmp_path: Path, views) -> None:
    """A video-backed source (the case slices are for: small parquet rows, few data files)."""
    src = build_dataset(tmp_path / "src", views[:6], episodes=3, rgb_video=True)
    extra = ("--batch_size=2",)
    whole, sliced = tmp_path / "whole", tmp_path / "sliced"
    assert annotate_mod.main(args(src, whole, *extra)) == 0
    assert annotate_mod.main(args(src, sliced, *extra, "--block_frames=2")) == 0
    assert tree_hashes(sliced) == tree_hashes(whole)


# ---- resume ----------------------------------------------------------------------------------------


class _Crash(RuntimeError):
    pass


def test_a_crash_after_some_slices_redoes_only_the_others(
    one_file_source: Path, whole_file_output: dict, tmp_path: Path, monkeypatch
) -> None:
    out = tmp_path / "out"
    extra = ("--normal_image_keys=true", "--block_frames=2")  # 4 slices of one episode
    real = annotation._annotate_slice
    done: list[int] = []

    def crash_on_third(plan, block, dst, *rest):
        if len(done) == 2:
            raise _Crash("killed")
        record = real(plan, block, dst, *rest)
        done.append(block.start)
        return record

    monkeypatch.setattr(annotation, "_annotate_slice", crash_on_third)
    with pytest.raises(_Crash):
        annotate_mod.main(args(one_file_source, out, *extra))
    work = tmp_path / "out.partial"
    parts = sorted(p.name for p in (work / PROGRESS_DIR / "units").rglob("rows-*.json"))
    assert parts == ["rows-000000000-000000002.parquet.json", "rows-000000002-000000004.parquet.json"]
    assert not (work / "data").exists(), "no data file before all its slices are done"

    redone: list[int] = []

    def count(plan, block, dst, *rest):
        redone.append(block.start)
        return real(plan, block, dst, *rest)

    monkeypatch.setattr(annotation, "_annotate_slice", count)
    assert annotate_mod.main(args(one_file_source, out, *extra)) == 0
    assert redone == [4, 6], "only the slices without a record are redone"
    assert tree_hashes(out) == whole_file_output


def test_a_crash_while_assembling_redoes_no_slice(
    one_file_source: Path, whole_file_output: dict, tmp_path: Path, monkeypatch
) -> None:
    out = tmp_path / "out"
    extra = ("--normal_image_keys=true", "--block_frames=4")
    real_write = annotation._write_data_file

    def crash(*a, **k):
        raise _Crash("killed while writing the data file")

    monkeypatch.setattr(annotation, "_write_data_file", crash)
    with pytest.raises(_Crash):
        annotate_mod.main(args(one_file_source, out, *extra))
    monkeypatch.setattr(annotation, "_write_data_file", real_write)

    redone: list[int] = []
    real = annotation._annotate_slice

    def count(plan, block, dst, *rest):
        redone.append(block.start)
        return real(plan, block, dst, *rest)

    monkeypatch.setattr(annotation, "_annotate_slice", count)
    assert annotate_mod.main(args(one_file_source, out, *extra)) == 0
    assert redone == [], "every slice was recorded: only the assembly is redone"
    assert tree_hashes(out) == whole_file_output


def test_a_resume_with_another_n_gives_the_same_output(
    one_file_source: Path, tmp_path: Path, monkeypatch
) -> None:
    """Slices are named by their rows, so a recorded slice of another --block_frames is never mistaken
    for one of this run (--block_frames decides no output byte, so the run may go on with another N)."""
    out = tmp_path / "out"
    real = annotation._annotate_slice
    calls: list[int] = []

    def crash_on_second(plan, block, dst, *rest):
        if calls:
            raise _Crash("killed")
        calls.append(block.start)
        return real(plan, block, dst, *rest)

    monkeypatch.setattr(annotation, "_annotate_slice", crash_on_second)
    with pytest.raises(_Crash):
        annotate_mod.main(args(one_file_source, out, "--block_frames=4"))
    monkeypatch.setattr(annotation, "_annotate_slice", real)
    assert annotate_mod.main(args(one_file_source, out, "--block_frames=2")) == 0
    clean = tmp_path / "clean"
    assert annotate_mod.main(args(one_file_source, clean)) == 0
    assert tree_hashes(out) == tree_hashes(clean)
