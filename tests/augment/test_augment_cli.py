"""`lerobot-normals augment`: an augmented copy, source untouched, other keys byte-identical, kill-safe."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from lerobot_normals.datasets import greenscreen
from lerobot_normals.datasets.derived import PROGRESS_DIR
from lerobot_normals.fileio import TEMP_TAG
from lerobot_normals.scripts.augment import main


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _make_dataset(root: Path, views, *, video: bool, one_file_per_episode: bool = False) -> None:
    from lerobot.datasets import LeRobotDataset

    shape = views[0].rgb.shape
    img = {"dtype": "video" if video else "image", "shape": shape, "names": ["height", "width", "channels"]}
    feats = {
        "observation.images.front": img,
        "observation.images.wrist": dict(img),
        "observation.normal": {"dtype": "image", "shape": shape, "names": ["height", "width", "channels"]},
        "observation.mask.front": {
            "dtype": "image",
            "shape": shape,
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    kwargs = {"data_files_size_in_mb": 1e-6} if one_file_per_episode else {}
    ds = LeRobotDataset.create("local/gs", fps=10, root=root, features=feats, use_videos=video, **kwargs)
    rng = np.random.default_rng(0)
    for ep in range(2):
        for i in range(3):
            v = views[(ep * 3 + i) % len(views)]
            ds.add_frame(
                {
                    "observation.images.front": v.rgb,
                    "observation.images.wrist": v.rgb[::-1].copy(),
                    "observation.normal": rng.integers(0, 256, shape, dtype=np.uint8),
                    "observation.mask.front": np.repeat(v.background[..., None] * 255, 3, -1).astype(
                        np.uint8
                    ),
                    "observation.state": rng.normal(size=2).astype(np.float32),
                    "action": rng.normal(size=2).astype(np.float32),
                    "task": "insert",
                }
            )
        ds.save_episode()
    ds.finalize()


@pytest.fixture(scope="module")
def small_views(sim_views):
    import cv2

    class V:  # 64x64 copies keep the dataset tests fast
        def __init__(self, v):
            self.rgb = cv2.resize(v.rgb, (64, 64), interpolation=cv2.INTER_AREA)
            self.background = (
                cv2.resize(v.background.astype(np.uint8), (64, 64), interpolation=cv2.INTER_NEAREST) > 0
            )

    return [V(v) for v in sim_views]


@pytest.fixture(scope="module")
def image_dataset(tmp_path_factory, small_views):
    root = tmp_path_factory.mktemp("src") / "gs_images"
    _make_dataset(root, small_views, video=False)
    return root


def _load(root: Path):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset("local/gs", root=root)


def test_copy_augments_camera_and_keeps_everything_else(image_dataset, tmp_path):
    before = _tree_digest(image_dataset)
    out = tmp_path / "aug"
    assert main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front", "--seed=0"]) == 0
    assert _tree_digest(image_dataset) == before  # source byte-identical
    assert not (tmp_path / "aug.partial").exists()
    src, dst = _load(image_dataset), _load(out)
    assert len(dst) == len(src) == 6
    changed = 0
    for i in range(len(src)):
        a, b = src[i], dst[i]
        for key in (
            "observation.normal",
            "observation.images.wrist",
            "observation.mask.front",
            "observation.state",
            "action",
        ):
            assert (a[key] == b[key]).all(), key
        changed += int(not (a["observation.images.front"] == b["observation.images.front"]).all())
    assert changed == 6  # p=1: every frame got a new background
    stats = json.loads((out / "meta" / "stats.json").read_text())
    src_stats = json.loads((image_dataset / "meta" / "stats.json").read_text())
    assert stats["observation.normal"] == src_stats["observation.normal"]
    assert stats["observation.images.front"]["mean"] != src_stats["observation.images.front"]["mean"]
    assert np.asarray(stats["observation.images.front"]["mean"]).shape == (3, 1, 1)
    # running again with the same flags is a no-op; different flags into the same folder is refused
    assert main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front", "--seed=0"]) == 0
    with pytest.raises(FileExistsError):
        main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front", "--seed=1"])


def test_given_mask_key_and_bad_flags(image_dataset, tmp_path):
    out = tmp_path / "masked"
    main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front", "--mask_source=given",
          "--mask_key=observation.mask.front", "--spill=false"])  # fmt: skip
    src, dst = _load(image_dataset), _load(out)
    for i in range(len(src)):
        fg = src[i]["observation.mask.front"][0] < 0.5
        assert (src[i]["observation.images.front"][:, fg] == dst[i]["observation.images.front"][:, fg]).all()
    with pytest.raises(ValueError, match="normal/depth/mask"):
        main([f"--root={image_dataset}", f"--output_root={tmp_path / 'x'}", "--camera=observation.normal"])
    with pytest.raises(ValueError, match="has no feature 'observation.images.top'"):
        main([f"--root={image_dataset}", f"--output_root={tmp_path / 'x'}", "--camera=top"])
    with pytest.raises(ValueError, match="must not be the source"):
        main([f"--root={image_dataset}", f"--output_root={image_dataset}"])
    with pytest.raises(FileNotFoundError):
        main([f"--root={tmp_path / 'nope'}", f"--output_root={tmp_path / 'x'}"])


def test_killed_run_resumes_to_identical_output(tmp_path, small_views, monkeypatch):
    source = tmp_path / "two_files"
    _make_dataset(source, small_views, video=False, one_file_per_episode=True)
    assert len(list((source / "data").rglob("*.parquet"))) == 2
    flags = [f"--root={source}", "--camera=front,wrist", "--seed=3", "--p=0.5"]
    ref = tmp_path / "ref"
    main([*flags, f"--output_root={ref}"])

    out = tmp_path / "resumed"
    real = greenscreen._process_parquet
    calls = {"n": 0}

    def dies_on_second_file(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # as if the process were killed mid-run
        return real(*args, **kwargs)

    monkeypatch.setattr(greenscreen, "_process_parquet", dies_on_second_file)
    with pytest.raises(KeyboardInterrupt):
        main([*flags, f"--output_root={out}"])
    assert not out.exists() and (tmp_path / "resumed.partial").is_dir()  # never a half-written output
    with pytest.raises(ValueError, match="different source or with different settings"):
        main([*flags[:-1], "--p=0.9", f"--output_root={out}"])
    monkeypatch.setattr(greenscreen, "_process_parquet", real)
    main([*flags, f"--output_root={out}"])
    assert calls["n"] == 2  # the first file was not redone
    assert _tree_digest(out) == _tree_digest(ref)  # the resumed copy is the uninterrupted one, byte for byte


def test_video_dataset(tmp_path, small_views):
    src = tmp_path / "gs_video"
    _make_dataset(src, small_views, video=True)
    before = _tree_digest(src)
    out = tmp_path / "aug_video"
    main([f"--root={src}", f"--output_root={out}", "--camera=wrist", "--seed=0"])
    assert _tree_digest(src) == before
    after = _tree_digest(out)
    for rel, digest in before.items():
        if "observation.images.wrist" not in rel and not rel.startswith("meta/"):
            assert after[rel] == digest, rel  # the other camera's video and the data are byte-identical
    a, b = _load(src), _load(out)
    assert len(b) == len(a)
    diff = float((a[4]["observation.images.wrist"] - b[4]["observation.images.wrist"]).abs().mean())
    assert diff > 0.05
    assert (a[4]["observation.images.front"] == b[4]["observation.images.front"]).all()
    # per-episode stats of the re-encoded camera: each episode's frames of the shared video file
    import pyarrow.parquet as pq

    rows = pq.read_table(next((out / "meta" / "episodes").rglob("*.parquet"))).to_pylist()
    src_rows = pq.read_table(next((src / "meta" / "episodes").rglob("*.parquet"))).to_pylist()
    key = "stats/observation.images.wrist"
    assert [r[f"{key}/count"] for r in rows] == [[r["length"]] for r in rows] == [[3], [3]]
    assert all(r[f"{key}/mean"] != s[f"{key}/mean"] for r, s in zip(rows, src_rows, strict=True))
    front = "stats/observation.images.front/mean"
    assert [r[front] for r in rows] == [r[front] for r in src_rows]


def test_interrupted_copy_resumes_and_foreign_partial_is_refused(image_dataset, tmp_path, monkeypatch):
    out = tmp_path / "aug"
    partial = tmp_path / "aug.partial"
    (partial / "data").mkdir(parents=True)
    (partial / "data" / "half-copied.parquet").write_bytes(b"junk")
    with pytest.raises(FileExistsError, match="not made by"):
        main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front"])
    # a run killed while copying a file, its temporary file left behind as a SIGKILL leaves it: the rerun
    # removes that file, keeps the finished units and gives the uninterrupted result
    import shutil

    shutil.rmtree(partial)  # what the error asks for
    from lerobot_normals.datasets import derived
    from lerobot_normals.fileio import temp_path

    real_copy = derived.shutil.copyfile

    def killed_copy(src, dst):
        if str(src).endswith("tasks.parquet"):
            raise KeyboardInterrupt
        return real_copy(src, dst)

    monkeypatch.setattr(derived.shutil, "copyfile", killed_copy)
    with pytest.raises(KeyboardInterrupt):
        main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front"])
    monkeypatch.undo()
    temp_path(partial / "meta" / "tasks.parquet").write_bytes(b"half")
    assert (partial / PROGRESS_DIR / "units" / "data").is_dir()  # the augmented data file was recorded
    main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front"])
    assert not partial.exists() and not list(out.rglob(f"*{TEMP_TAG}*")) and not (out / PROGRESS_DIR).exists()
    reference = tmp_path / "reference"
    main([f"--root={image_dataset}", f"--output_root={reference}", "--camera=front"])
    assert _tree_digest(out) == _tree_digest(reference)


def test_augmented_camera_stats_are_exact_per_episode_and_global(image_dataset, tmp_path):
    """meta/episodes and meta/stats.json of the augmented camera describe the augmented frames."""
    import pyarrow.parquet as pq
    from lerobot.datasets.compute_stats import aggregate_stats

    out = tmp_path / "aug"
    main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front", "--seed=2"])
    ds = _load(out)
    key = "observation.images.front"
    episodes = pq.read_table(next((out / "meta" / "episodes").rglob("*.parquet"))).to_pylist()
    per_episode = []
    for row in episodes:
        frames = [ds[i][key] for i in range(row["dataset_from_index"], row["dataset_to_index"])]
        x = (np.stack([f.numpy() for f in frames]) * 255).round() / 255  # (N, 3, H, W) in [0, 1]
        mean = np.asarray(row[f"stats/{key}/mean"]).ravel()
        np.testing.assert_allclose(mean, x.mean(axis=(0, 2, 3)), atol=1e-6)
        np.testing.assert_allclose(
            np.asarray(row[f"stats/{key}/max"]).ravel(), x.max(axis=(0, 2, 3)), atol=1e-6
        )
        assert row[f"stats/{key}/count"] == [len(frames)]
        per_episode.append(
            {key: {s: np.asarray(row[f"stats/{key}/{s}"]) for s in ("min", "max", "mean", "std", "count")}}
        )
    stats = json.loads((out / "meta" / "stats.json").read_text())[key]
    expected = aggregate_stats(per_episode)[key]
    np.testing.assert_allclose(np.asarray(stats["mean"]), expected["mean"])
    np.testing.assert_allclose(np.asarray(stats["std"]), expected["std"])
    # the cameras left alone keep the source's per-episode stats
    src_rows = pq.read_table(next((image_dataset / "meta" / "episodes").rglob("*.parquet"))).to_pylist()
    wrist = "stats/observation.images.wrist/mean"
    assert [r[wrist] for r in episodes] == [r[wrist] for r in src_rows]
    manifest = json.loads((out / greenscreen.MANIFEST).read_text())
    assert manifest["augmented_keys"] == [key] and manifest["augmenter"]["frames_seen"] == 6


def test_the_studio_keyer_is_reachable_from_the_command_line(image_dataset, tmp_path):
    """--chroma=absolute --key_rgb=[0,177,64] is the old fixed-key keyer; a bad mode is refused up front."""
    out = tmp_path / "studio"
    argv = [f"--root={image_dataset}", f"--output_root={out}", "--camera=front"]
    assert main([*argv, "--chroma=absolute", "--key_rgb=[0,177,64]", "--tol_inner=30", "--tol_outer=48"]) == 0
    src, dst = _load(image_dataset), _load(out)
    # the fixture's screen is the sim's exact key green, so the fixed key replaces it in every frame
    assert all(
        not (src[i]["observation.images.front"] == dst[i]["observation.images.front"]).all()
        for i in range(len(src))
    )
    with pytest.raises(ValueError, match="chroma"):
        main(
            [f"--root={image_dataset}", f"--output_root={tmp_path / 'bad'}", "--camera=front", "--chroma=hsv"]
        )
    assert not (tmp_path / "bad").exists() and not (tmp_path / "bad.partial").exists()
