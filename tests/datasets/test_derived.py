"""``lerobot_normals.datasets.derived``: resume redoes only unfinished units, output_root only ever complete,
exact image stats, one PNG codec, one camera lookup."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from lerobot_normals.datasets.derived import (
    PROGRESS_DIR,
    DerivedDataset,
    check_output_root,
    decode_image,
    encode_png,
    image_stats,
    rgb_camera_keys,
    select_cameras,
    stats_by_episode,
)
from lerobot_normals.fileio import TEMP_TAG, temp_path


def _source(root: Path) -> Path:
    """A stand-in for a dataset: the files a fingerprint reads, and three data files."""
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"fps": 10}))
    for i in range(3):
        path = root / "data" / "chunk-000" / f"file-{i:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(f"source {i}".encode())
    (root / "meta" / "tasks.parquet").write_bytes(b"tasks")
    return root


class Job:
    """A derived dataset whose data files are upper-cased copies of the source's; counts the work done."""

    UNITS = [f"data/chunk-000/file-{i:03d}.parquet" for i in range(3)]

    def __init__(self, source: Path, out: Path, settings: dict | None = None) -> None:
        self.ds = DerivedDataset(
            source, out, job="test", settings=settings or {"upper": True}, manifest="meta/test.json"
        )
        self.made: list[str] = []

    def make(self, unit: str, dst: Path, die: str | None = None) -> dict:
        from lerobot_normals.fileio import atomic_write

        self.made.append(unit)
        atomic_write(dst, (self.ds.source / unit).read_bytes().upper())
        if unit == die:
            raise KeyboardInterrupt  # killed after the unit's file, before its record
        return {"size": dst.stat().st_size}

    def run(self, die: str | None = None) -> Path:
        if not self.ds.open(command=["test"]):
            return self.ds.output
        for unit in self.UNITS:
            self.ds.unit(unit, lambda dst, u=unit: self.make(u, dst, die))
        for rel in self.ds.source_files(exclude=self.UNITS):
            self.ds.copy(rel)
        sizes = [self.ds.record(u)["size"] for u in self.UNITS]
        return self.ds.publish({"sizes": sizes})


def _tree(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_resume_redoes_only_unfinished_units_and_equals_an_uninterrupted_run(tmp_path: Path) -> None:
    source = _source(tmp_path / "src")
    before = _tree(source)
    clean = Job(source, tmp_path / "clean").run()

    out = tmp_path / "out"
    first = Job(source, out)
    with pytest.raises(KeyboardInterrupt):
        first.run(die=Job.UNITS[1])  # unit 0 recorded; unit 1's file written, its record not
    assert first.made == Job.UNITS[:2]
    assert not out.exists(), "output_root appears only when complete"
    work = tmp_path / "out.partial"
    assert (work / Job.UNITS[1]).is_file() and (work / PROGRESS_DIR / "job.json").is_file()
    temp_path(work / Job.UNITS[2]).write_bytes(b"half")  # as a SIGKILL mid-write leaves it

    second = Job(source, out)
    assert second.run() == out
    assert second.made == Job.UNITS[1:], "unit 0 was done; unit 1 had no record, so it is redone"
    assert _tree(out) == _tree(clean)
    assert not work.exists() and not (out / PROGRESS_DIR).exists() and not list(out.rglob(f"*{TEMP_TAG}*"))
    assert (out / Job.UNITS[0]).read_bytes() == b"SOURCE 0" and (
        out / "meta/tasks.parquet"
    ).read_bytes() == b"tasks"
    assert _tree(source) == before, "the source is only read"
    manifest = json.loads((out / "meta/test.json").read_text())
    assert manifest["sizes"] == [8, 8, 8] and manifest["fingerprint"] == second.ds.fingerprint

    again = Job(source, out)  # finished with these settings: nothing to do
    assert again.run() == out and again.made == []


def test_other_settings_or_source_are_refused_and_foreign_folders_left_alone(tmp_path: Path) -> None:
    source = _source(tmp_path / "src")
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        Job(source, out).run(die=Job.UNITS[0])
    with pytest.raises(
        ValueError, match=r"different source or with different settings \(started as \['test'\]\)"
    ):
        Job(source, out, settings={"upper": False}).run()
    (source / "data" / "chunk-000" / "file-002.parquet").write_bytes(b"the source changed")
    with pytest.raises(ValueError, match="different source"):
        Job(source, out).run()

    foreign = tmp_path / "foreign"
    (tmp_path / "foreign.partial").mkdir()
    (tmp_path / "foreign.partial" / "x").write_text("not ours")
    with pytest.raises(FileExistsError, match="not made by `lerobot-normals test`"):
        Job(source, foreign).run()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x").write_text("someone's data")
    with pytest.raises(FileExistsError, match="already exists and is not a finished"):
        Job(source, tmp_path / "other").run()
    assert (tmp_path / "other" / "x").read_text() == "someone's data"
    (tmp_path / "empty").mkdir()  # an empty output folder is fine: it is replaced
    assert Job(source, tmp_path / "empty").run() == tmp_path / "empty"
    assert (tmp_path / "empty" / "meta" / "test.json").is_file()


def test_a_kill_between_the_manifest_and_the_rename_is_finished_by_the_next_run(
    tmp_path: Path, monkeypatch
) -> None:
    from lerobot_normals.datasets import derived

    source = _source(tmp_path / "src")
    out = tmp_path / "out"

    def killed(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(derived, "replace_dir", killed)
    job = Job(source, out)
    with pytest.raises(KeyboardInterrupt):
        job.run()
    monkeypatch.undo()
    assert not out.exists() and (tmp_path / "out.partial" / "meta" / "test.json").is_file()
    rerun = Job(source, out)
    assert rerun.run() == out and rerun.made == []
    assert (out / "meta" / "test.json").is_file() and not (tmp_path / "out.partial").exists()


def test_output_may_not_overlap_the_source(tmp_path: Path) -> None:
    source = _source(tmp_path / "src")
    for bad in (source, source / "inside", tmp_path):
        with pytest.raises(ValueError, match="overlaps the source.*must not be the source"):
            check_output_root(source, bad)
    with pytest.raises(ValueError, match="--output_root is required"):
        check_output_root(source, None)
    assert check_output_root(source, tmp_path / "out") == (tmp_path / "out").resolve()


def test_image_stats_are_exact() -> None:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (7, 3, 9, 11), dtype=np.uint8)
    stats = image_stats(frames)
    x = frames.transpose(1, 0, 2, 3).reshape(3, -1) / 255.0
    np.testing.assert_allclose(stats["mean"].ravel(), x.mean(1))
    np.testing.assert_allclose(stats["std"].ravel(), x.std(1))
    np.testing.assert_allclose(stats["min"].ravel(), x.min(1))
    np.testing.assert_allclose(stats["max"].ravel(), x.max(1))
    for name, q in (("q01", 0.01), ("q50", 0.5), ("q99", 0.99)):
        np.testing.assert_allclose(stats[name].ravel(), np.quantile(x, q, axis=1, method="inverted_cdf"))
    assert stats["mean"].shape == (3, 1, 1) and stats["count"].tolist() == [7]
    by_episode = stats_by_episode(frames, np.array([0, 0, 0, 4, 4, 4, 4]))
    assert sorted(by_episode) == ["0", "4"] and by_episode["4"]["count"] == [4]
    np.testing.assert_allclose(np.asarray(by_episode["0"]["mean"]), image_stats(frames[:3])["mean"])


def test_png_codec_round_trips_rgb_gray_and_16_bit() -> None:
    import cv2

    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    assert np.array_equal(decode_image(encode_png(rgb, 0)), rgb)
    assert encode_png(rgb, 6) == encode_png(rgb, 6), "deterministic"
    assert np.array_equal(decode_image(encode_png(rgb, 9), "rgb"), rgb)
    gray = rgb[..., 0]
    assert np.array_equal(decode_image(encode_png(gray)), gray)
    assert decode_image(encode_png(gray), "rgb").shape == (5, 7, 3)
    depth = rng.integers(0, 65535, (5, 7), dtype=np.uint16)
    ok, buf = cv2.imencode(".png", depth)
    assert ok and decode_image(buf.tobytes()).dtype == np.uint16
    assert np.array_equal(decode_image(buf.tobytes()), depth)
    rgba = np.dstack([rgb, np.full((5, 7), 9, np.uint8)])
    ok, buf = cv2.imencode(".png", rgba[..., [2, 1, 0, 3]])
    assert np.array_equal(decode_image(buf.tobytes()), rgb), "alpha dropped, RGB order"
    with pytest.raises(ValueError, match="could not decode an image"):
        decode_image(b"not an image")


FEATURES = {
    "observation.images.front": {"dtype": "video"},
    "observation.images.front_depth": {"dtype": "image", "info": {"is_depth_map": True}},
    "observation.images.front_normal": {"dtype": "image"},
    "observation.images.side": {"dtype": "image"},
    "observation.images.ir": {"dtype": "image", "info": {"is_depth_map": True}},
    "observation.normal": {"dtype": "image"},
    "observation.mask.front": {"dtype": "image"},
    "observation.images.front_mask": {"dtype": "image"},
    "observation.state": {"dtype": "float32"},
}


def test_one_camera_lookup_for_every_job() -> None:
    assert rgb_camera_keys(FEATURES) == ["observation.images.front", "observation.images.side"]
    assert select_cameras(FEATURES, None) == ["observation.images.front", "observation.images.side"]
    assert select_cameras(FEATURES, "side, observation.images.front") == [
        "observation.images.side",
        "observation.images.front",
    ]
    with pytest.raises(
        ValueError,
        match=r"--camera=top: the dataset has no feature 'observation.images.top'.*\['front', 'side'\]",
    ):
        select_cameras(FEATURES, "top")
    with pytest.raises(ValueError, match=r"holds normals as an image.*\('front'\)"):
        select_cameras(FEATURES, "front_normal")
    for name in ("front_depth", "ir", "observation.normal", "observation.mask.front", "front_mask"):
        with pytest.raises(ValueError, match="normal/depth/mask feature, not an RGB camera"):
            select_cameras(FEATURES, name)
    with pytest.raises(ValueError, match="no RGB camera"):
        select_cameras({"observation.state": {"dtype": "float32"}}, None)
